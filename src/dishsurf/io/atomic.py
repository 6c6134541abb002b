"""Outputs as transactions: a file or a folder appears whole, or not at all.

Every product dishsurf writes goes through this module, so that an interrupted,
killed or failing command never leaves half a result beside an old one and never
writes over its own input.

* A **file** is written to a temporary sibling (``.NAME.tmp-<id>SUFFIX``), flushed
  to disk and moved into place with :func:`os.replace`, which POSIX makes atomic:
  a reader sees the old file or the new one.
* A **folder** is written whole as the sibling ``OUT.tmp-<id>`` and swapped in by
  two renames: the old folder to ``OUT.old-<id>``, then the new one to ``OUT``, then
  the old one removed. Interrupted anywhere, the folder ends in one of three states:
  the complete old ``OUT``, the complete new ``OUT``, or no ``OUT`` and the complete
  old one as ``OUT.old-<id>``, which the next command that names ``OUT``
  (:func:`recover`) moves back and reports in one line.
* Each folder has a **completion marker**: a file named by its format (an epoch's
  ``epoch.json``, a measurement's ``summary.json``) that the writer refuses to commit
  without and that its reader checks (:func:`require_complete`). The marker is written
  last, so a folder filled by anything else (a camera system writing an inbox) is
  complete only once its marker is there.

Fault injection, for the tests: with ``DISHSURF_FAULT_AT=k`` in the environment the
``k``-th file operation of this module (1-based: a file written, a rename, a
removal) fails; ``DISHSURF_FAULT=interrupt`` (default) raises
:class:`KeyboardInterrupt` there, as Ctrl-C would, and ``DISHSURF_FAULT=kill``
sends the process SIGKILL, as a power cut or the OOM killer would. A file write
that fails writes half its bytes first.

Examples
--------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = write_text(d / "a.txt", "whole\\n")
>>> (d / "a.txt").read_text()
'whole\\n'
>>> with FolderWriter(d / "out", marker="summary.json") as w:
...     _ = w.write_text("table.csv", "x\\n1\\n")
...     _ = w.write_text("summary.json", "{}\\n")
>>> sorted(p.name for p in (d / "out").iterdir())
['summary.json', 'table.csv']
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import uuid
from glob import escape as glob_escape
from pathlib import Path

from dishsurf.errors import InputError
from dishsurf.io.strict_json import json_text

__all__ = [
    "FAULT_AT_ENV",
    "FAULT_KIND_ENV",
    "FolderWriter",
    "atomic_path",
    "check_output_file",
    "check_output_folder",
    "recover",
    "require_complete",
    "write_bytes",
    "write_json",
    "write_text",
]

FAULT_AT_ENV = "DISHSURF_FAULT_AT"
FAULT_KIND_ENV = "DISHSURF_FAULT"

_TMP = ".tmp-"
_OLD = ".old-"
# Operations of this module so far in this process, for fault injection.
_operations = 0
# Staging and old folders of this process's writers at work (not leftovers).
_active = set()


def _operation():
    """Count one file operation; fail here if the environment asks for it.

    Returns
    -------
    bool
        True when this operation is the one to fail and the caller should fail it
        (after doing half of its work, where that means something); False otherwise.
    """
    global _operations
    _operations += 1
    at = os.environ.get(FAULT_AT_ENV)
    return at is not None and at.strip().isdigit() and _operations == int(at)


def _fail():
    """Fail as the environment asks: SIGKILL or a KeyboardInterrupt."""
    if os.environ.get(FAULT_KIND_ENV, "interrupt").strip().lower() == "kill":
        sys.stdout.flush()
        sys.stderr.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    raise KeyboardInterrupt(f"fault injected at file operation {_operations}")


def _step():
    """A file operation that fails whole when injected (a rename, a removal)."""
    if _operation():
        _fail()


def _unique():
    # The pid tells a later run whether the writer of a leftover is still alive.
    return f"{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _fsync_dir(path):
    """Flush a folder's entries (the renames into it) to disk; best effort."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _temporary_sibling(path):
    """``.NAME.tmp-<id>SUFFIX`` beside ``path``: hidden, same folder, same suffix.

    The suffix stays last so that writers which choose a format by extension
    (matplotlib, tifffile) write the format of the final name.
    """
    path = Path(path)
    return path.with_name(f".{path.stem}{_TMP}{_unique()}{path.suffix}")


def _remove_stale_temporaries(path):
    """Remove temporary siblings of ``path`` left by writers that no longer run."""
    path = Path(path)
    prefix, suffix = f".{path.stem}{_TMP}", path.suffix
    for p in path.parent.glob(f"{glob_escape(prefix)}*{glob_escape(suffix)}"):
        if not _writer_alive(p):
            with contextlib.suppress(OSError):
                p.unlink()


def _write_file(path, data):
    """Write ``data`` (bytes) to ``path`` and flush it to disk; half of it on a fault."""
    fail = _operation()
    with open(path, "wb") as fh:
        if fail:
            fh.write(data[: len(data) // 2])
            fh.flush()
            _fail()
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _check_parent(path, option):
    parent = Path(path).parent
    if not parent.is_dir():
        where = f"{option} {path}" if option else str(path)
        raise InputError(f"{where}: the folder {parent} does not exist; create it first")


@contextlib.contextmanager
def atomic_path(path, *, option=None):
    """Yield a temporary sibling path to write; move it onto ``path`` on success.

    For writers that take a file name (``savefig``, ``tifffile.imwrite``,
    ``np.save`` with a name ending in ``.npy``). On an exception the temporary file
    is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or Path
        The final name.
    option : str, optional
        The option that named ``path`` (``"--residuals"``), for messages.

    Yields
    ------
    Path
        Where to write.
    """
    path = Path(path)
    _check_parent(path, option)
    _remove_stale_temporaries(path)
    tmp = _temporary_sibling(path)
    fail = _operation()
    try:
        if fail:
            tmp.write_bytes(b"")
            _fail()
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"nothing was written to {tmp}")
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        _step()
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def write_bytes(path, data, *, option=None):
    """Write ``data`` to ``path`` atomically (temporary sibling, then :func:`os.replace`).

    Parameters
    ----------
    path : str or Path
        The file.
    data : bytes
        Its whole content.
    option : str, optional
        The option that named ``path``, for messages.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    _check_parent(path, option)
    _remove_stale_temporaries(path)
    tmp = _temporary_sibling(path)
    try:
        _write_file(tmp, bytes(data))
        _step()
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    return path


def write_text(path, text, *, option=None):
    """Write UTF-8 ``text`` to ``path`` atomically; see :func:`write_bytes`."""
    return write_bytes(path, text.encode("utf-8"), option=option)


def write_json(path, doc, *, indent=1, option=None):
    """Write ``doc`` as strict JSON (non-finite numbers as ``null``) atomically."""
    return write_text(path, json_text(doc, indent=indent) + "\n", option=option)


# -- folders -------------------------------------------------------------------------


def _leftovers(out, kind):
    """Siblings ``OUT.tmp-*`` or ``OUT.old-*`` of ``out``, oldest name first."""
    out = Path(out)
    if not out.parent.is_dir():
        return []
    prefix = out.name + kind
    return sorted(p for p in out.parent.iterdir() if p.name.startswith(prefix))


def _writer_alive(leftover):
    """Whether the process that named ``leftover`` (``...-<pid>-<hex>``) still runs."""
    try:
        pid = int(leftover.name.rsplit("-", 2)[-2])
    except (ValueError, IndexError):
        return False
    if pid == os.getpid():
        return Path(leftover) in _active
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover(out, *, marker=None, report=None):
    """Bring ``out`` back to a complete state after an interrupted swap.

    If ``out`` is missing and an ``OUT.old-<id>`` sibling (the old folder, moved
    aside by a swap that did not finish) exists, it is moved back. Leftovers of
    finished or dead writers (``OUT.old-*`` beside a present ``OUT``, ``OUT.tmp-*``
    of a process that no longer runs) are removed.

    Parameters
    ----------
    out : str or Path
        The folder.
    marker : str, optional
        Its completion marker: an ``OUT.old-*`` without it is not restored.
    report : callable, optional
        ``report(line)``, told what was restored; default: a line on stderr.

    Returns
    -------
    Path or None
        The sibling restored from, if any.
    """
    out = Path(out)
    report = report or (lambda line: print(line, file=sys.stderr))
    restored = None
    olds = [p for p in _leftovers(out, _OLD) if not _writer_alive(p)]
    if not out.exists():
        for old in reversed(olds):
            if old.is_dir() and (marker is None or (old / marker).is_file()):
                os.rename(old, out)
                restored = old
                report(f"restored {out} from {old.name}, left by an interrupted run")
                olds.remove(old)
                break
    if out.exists():
        for old in olds:
            shutil.rmtree(old, ignore_errors=True)
    for tmp in _leftovers(out, _TMP):
        if not _writer_alive(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
    return restored


def require_complete(folder, marker, *, what="folder"):
    """Refuse a folder without its completion marker.

    Parameters
    ----------
    folder : str or Path
        The folder to read.
    marker : str
        The file its writer writes last.
    what : str
        What the folder holds ("epoch", "measurement"), for the message.

    Raises
    ------
    InputError
        The folder does not exist, or its marker is missing (a partial folder).
    """
    folder = Path(folder)
    if not folder.is_dir():
        olds = _leftovers(folder, _OLD)
        hint = f" (an interrupted run left {olds[-1].name}; run the command again)" if olds else ""
        raise InputError(f"{folder}: no such {what} folder{hint}")
    if not (folder / marker).is_file():
        raise InputError(f"{folder}: not a complete {what} (no {marker}); it was not written whole")


def _resolved(path):
    return Path(path).expanduser().resolve()


def _is_within(path, folder):
    return path == folder or folder in path.parents


def check_output_file(path, *, inputs=(), option="--out"):
    """Refuse an output file that is, or lies inside, one of the inputs.

    Parameters
    ----------
    path : str or Path
        The output file the user named.
    inputs : iterable of str or Path
        Input files and folders of the command.
    option : str
        The option that named ``path``, for messages.

    Raises
    ------
    InputError
        ``path`` equals an input file, lies inside an input folder, is a folder,
        or its folder does not exist.
    """
    target = _resolved(path)
    for inp in inputs:
        src = _resolved(inp)
        if target == src:
            raise InputError(f"{option} {path}: that is the input {inp}; name another file")
        if src.is_dir() and _is_within(target, src):
            raise InputError(
                f"{option} {path}: inside the input folder {inp}; write outside your inputs"
            )
    if target.is_dir():
        raise InputError(f"{option} {path}: is a folder; expected a file name")
    _check_parent(path, option)


def check_output_folder(out, *, inputs=(), force=False, option="--out"):
    """Refuse an output folder that would replace an input or a user's files.

    Parameters
    ----------
    out : str or Path
        The folder the user named.
    inputs : iterable of str or Path
        Input files and folders of the command: ``out`` may not be one, lie inside
        one, or hold one (replacing it would delete the input), even with ``force``.
    force : bool
        Whether a non-empty ``out`` may be replaced.
    option : str
        The option that named ``out``, for messages.

    Raises
    ------
    InputError
        One of the cases above, or ``out`` is a file.
    """
    target = _resolved(out)
    for inp in inputs:
        src = _resolved(inp)
        if _is_within(target, src) or _is_within(src, target):
            how = "is" if target == src else ("lies inside" if _is_within(target, src) else "holds")
            raise InputError(
                f"{option} {out}: {how} the input {inp}; write the results somewhere else"
            )
    if target.exists() and not target.is_dir():
        raise InputError(f"{option} {out}: is a file; expected a folder")
    if target.is_dir() and any(target.iterdir()) and not force:
        raise InputError(
            f"{option} {out}: exists and is not empty; pass --force to replace it whole"
        )


class FolderWriter:
    """Write a folder whole, then swap it in for ``out``.

    Use as a context manager: files are written into a staging sibling through
    :meth:`path` or the ``write_*`` methods; on a clean exit the marker must have
    been written, and the staging folder replaces ``out`` (see the module notes); on
    an exception the staging folder is removed and ``out`` is untouched.

    Parameters
    ----------
    out : str or Path
        The folder to produce; missing parent folders are made.
    marker : str
        The completion marker, the file to write last.
    option : str, optional
        The option that named ``out``, for messages.
    """

    def __init__(self, out, *, marker, option=None):
        self.out = Path(out)
        self.marker = marker
        self.option = option
        self.staging = None
        self._names = []

    def __enter__(self):
        if self.out.parent.exists() and not self.out.parent.is_dir():
            _check_parent(self.out, self.option)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        recover(self.out, marker=self.marker)
        self.staging = self.out.with_name(self.out.name + _TMP + _unique())
        _active.add(self.staging)
        _step()
        self.staging.mkdir()
        return self

    def path(self, name):
        """The staging path of ``name`` for a writer that takes a file name.

        The file must be written before the marker.
        """
        self._check_name(name)
        if _operation():
            (self.staging / name).write_bytes(b"")
            _fail()
        self._names.append(name)
        return self.staging / name

    def write_bytes(self, name, data):
        """Write the file ``name`` of the folder."""
        self._check_name(name)
        _write_file(self.staging / name, bytes(data))
        self._names.append(name)
        return self.staging / name

    def write_text(self, name, text):
        """Write the UTF-8 text file ``name`` of the folder."""
        return self.write_bytes(name, text.encode("utf-8"))

    def write_json(self, name, doc, *, indent=1):
        """Write ``doc`` as strict JSON (non-finite numbers as ``null``)."""
        return self.write_text(name, json_text(doc, indent=indent) + "\n")

    def _check_name(self, name):
        if self.staging is None:
            raise RuntimeError("FolderWriter is used outside its `with` block")
        if name != Path(name).name or name in ("", ".", ".."):
            raise InputError(f"{name!r} cannot name a file of a folder")
        if self.marker in self._names:
            raise RuntimeError(f"{name} written after the completion marker {self.marker}")

    def __exit__(self, exc_type, exc, tb):
        try:
            return self._finish(exc_type)
        finally:
            _active.discard(self.staging)

    def _finish(self, exc_type):
        if exc_type is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            return False
        if not (self.staging / self.marker).is_file():
            shutil.rmtree(self.staging, ignore_errors=True)
            raise RuntimeError(f"{self.out}: the completion marker {self.marker} was not written")
        _fsync_dir(self.staging)
        try:
            self._swap()
        except BaseException:
            shutil.rmtree(self.staging, ignore_errors=True)
            raise
        return False

    def _swap(self):
        out, parent = self.out, self.out.parent
        if not out.exists():
            _step()
            os.rename(self.staging, out)
            _fsync_dir(parent)
            return
        old = out.with_name(out.name + _OLD + _unique())
        _active.add(old)
        try:
            self._exchange(old)
        finally:
            _active.discard(old)

    def _exchange(self, old):
        out, parent = self.out, self.out.parent
        _step()
        os.rename(out, old)
        try:
            _step()
            os.rename(self.staging, out)
        except BaseException:
            # Not swapped: put the old folder back, so that this process leaves the
            # old state (a kill here leaves OUT.old-*, which recover() restores).
            os.rename(old, out)
            raise
        _fsync_dir(parent)
        _step()
        shutil.rmtree(old, ignore_errors=True)
