"""How the command line reports failures: one line on stderr, no traceback, an exit code.

Two layers. :func:`friendly` wraps each command and turns dishsurf's own exceptions
into ``error: ...`` (or ``look: ...``) and their exit code. :func:`run_command`, under
the console script, turns everything else into one line too: usage errors, Ctrl-C,
and any other exception, which is a bug: its line names where it happened and the
file being read, and a report with the traceback, the arguments and the versions is
written under the system temporary folder.

Exit codes (the README's table):

====  ==========================================================================
code  meaning
====  ==========================================================================
0     done
2     bad input: a file, a value or an option (:class:`~dishsurf.errors.InputError`,
      an output that cannot be written, a usage error such as an unknown option)
3     failed: an estimate that failed or cannot be trusted
      (:class:`~dishsurf.errors.FitError`)
4     done, but look: every output is written, and the ``look:`` line says why the
      result deserves a look before it is used (:class:`~dishsurf.errors.Look`)
70    internal error: a bug; one line and the path of a report
130   interrupted (Ctrl-C)
141   the reader of the output went away (``dishsurf ... | head``); nothing printed
====  ==========================================================================
"""

from __future__ import annotations

import datetime
import functools
import math
import os
import platform
import re
import sys
import tempfile
import traceback
import warnings
from pathlib import Path

import typer

# typer is pinned (pyproject.toml) and carries its own copy of click: its usage
# errors are these classes.
from typer._click import exceptions as click_exceptions

from dishsurf.errors import FitError, InputError, Look

__all__ = [
    "EXIT_FIT",
    "EXIT_INPUT",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
    "EXIT_LOOK",
    "EXIT_OK",
    "EXIT_PIPE",
    "friendly",
    "look_if",
    "misfit_reason",
    "one_line",
    "report_internal_error",
    "run_command",
]

EXIT_OK = 0
EXIT_INPUT = 2  # the user's input or options (also click's usage errors)
EXIT_FIT = 3  # an estimate that failed or cannot be trusted
EXIT_LOOK = 4  # done, outputs written, but the result deserves a look
EXIT_INTERNAL = 70  # a bug (EX_SOFTWARE of sysexits.h)
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what shells report for Ctrl-C
EXIT_PIPE = 141  # 128 + SIGPIPE

# Packages whose versions go into a report.
_REPORTED_PACKAGES = (
    "dishsurf",
    "numpy",
    "scipy",
    "typer",
    "rich",
    "matplotlib",
    "opencv-python-headless",
    "pydantic",
    "tifffile",
)
# What an exception of these types usually means was expected of the input.
_EXPECTED = {UnicodeDecodeError: "expected UTF-8 text"}
_PACKAGE_DIR = Path(__file__).resolve().parents[1]


def one_line(text):
    """``text`` with every line break and run of blanks made one space.

    Examples
    --------
    >>> one_line("no such option: -h\\n  Possible options: --help")
    'no such option: -h Possible options: --help'
    """
    return re.sub(r"\s*\n\s*", " ", str(text)).strip()


def _print_error(text):
    print(f"error: {one_line(text)}", file=sys.stderr)


def friendly(command):
    """Turn dishsurf's exceptions raised by a command into one line and an exit code.

    :class:`~dishsurf.errors.InputError` and unwritable outputs (``OSError``) exit 2,
    :class:`~dishsurf.errors.FitError` 3, each after ``error: <message>``;
    :class:`~dishsurf.errors.Look` exits 4 after ``look: <reasons>``. Any other
    exception goes on to :func:`run_command`.
    """

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except InputError as exc:
            _print_error(exc)
            raise typer.Exit(EXIT_INPUT) from None
        except FitError as exc:
            _print_error(exc)
            raise typer.Exit(EXIT_FIT) from None
        except Look as exc:
            print(f"look: {one_line(exc)}", file=sys.stderr)
            raise typer.Exit(EXIT_LOOK) from None
        except BrokenPipeError:
            raise  # not the user's file: run_command ends it quietly
        except OSError as exc:
            # Writing an output file can fail too (no such folder, no permission).
            what = exc.strerror or str(exc)
            _print_error(what if exc.filename is None else f"{exc.filename}: {what}")
            raise typer.Exit(EXIT_INPUT) from None

    return wrapper


def look_if(*reasons):
    """Raise :class:`~dishsurf.errors.Look` with the reasons that are not None.

    For the end of a command, once every output is written.

    Parameters
    ----------
    *reasons : str or None
        One line each; None for a check that passed.

    Examples
    --------
    >>> look_if(None, None)
    >>> look_if(None, "nothing measured")
    Traceback (most recent call last):
    ...
    dishsurf.errors.Look: nothing measured
    """
    given = [r for r in reasons if r is not None]
    if given:
        raise Look(*given)


def misfit_reason(reduced_chi2, dof, *, level=0.999):
    """Why a solve's misfit deserves a look, or None when it does not.

    The misfit deserves a look when the chi-square, ``reduced_chi2 * dof``, lies
    beyond the ``level`` quantile of the chi-square distribution with ``dof`` degrees
    of freedom: at ``level = 0.999`` a correct model with correct sigmas passes it
    once in a thousand measurements. ``reduced_chi2`` must be the one computed from
    the stated sigmas, before any inflation by the misfit. Without degrees of
    freedom, or with a chi-square that is not finite, the readings do not test the
    model: that deserves a look too.

    Parameters
    ----------
    reduced_chi2 : float
        Chi-square over its degrees of freedom, dimensionless.
    dof : int
        Degrees of freedom, count.
    level : float, optional
        Quantile, dimensionless (0.999).

    Returns
    -------
    str or None
        One line naming the reduced chi-square, the threshold and the degrees of
        freedom.

    Examples
    --------
    >>> misfit_reason(1.05, 640) is None
    True
    >>> misfit_reason(1362.0, 640)[:72]
    'reduced chi-square 1362 is above 1.18, the 99.9 % quantile for 640 degre'
    """
    from scipy.special import chdtri

    if not (dof > 0 and math.isfinite(reduced_chi2)):
        return (
            f"reduced chi-square {reduced_chi2:g} with {dof} degrees of freedom: the readings "
            "do not test the model"
        )
    # chdtri(k, p): the x whose upper tail P(chi2_k > x) is p.
    threshold = float(chdtri(dof, 1.0 - level)) / dof
    if reduced_chi2 <= threshold:
        return None
    return (
        f"reduced chi-square {reduced_chi2:.4g} is above {threshold:.3g}, the "
        f"{level * 100:g} % quantile for {dof} degrees of freedom: the model does not hold "
        f"the readings (sigmas were inflated {math.sqrt(reduced_chi2):.3g} times)"
    )


def _versions():
    from importlib import metadata

    out = {}
    for name in _REPORTED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _where(exc):
    """``dishsurf/io/x.py:44 in f`` of the innermost frame in dishsurf, or None."""
    frames = traceback.extract_tb(exc.__traceback__)
    for fr in reversed(frames):
        path = Path(fr.filename).resolve()
        if path.is_relative_to(_PACKAGE_DIR):
            rel = path.relative_to(_PACKAGE_DIR.parent).as_posix()
            return f"{rel}:{fr.lineno} in {fr.name}"
    return None


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def _file_in_play(exc, args):
    """``reading X`` or ``writing X``: the path on the command line the failing code was
    working on, or None.

    The frames of the traceback are searched, innermost first, for local variables
    holding paths given on the command line; the first frame holding any decides.
    Only an unambiguous answer is given: the one path there, or the one file among
    them (a reference map beside two epoch folders); else None.
    """
    given = {}
    for a in args:
        value = a.split("=", 1)[-1] if a.startswith("--") else a
        try:
            p = Path(value)
            if p.exists():
                given[p.resolve()] = f"reading {value}"
            elif (p.suffix or "/" in value) and not _is_number(value):
                given[p.resolve()] = f"writing {value}"  # an output, not there yet
        except (OSError, ValueError):
            continue
    if not given:
        return None
    tb, frames = exc.__traceback__, []
    while tb is not None:
        frames.append(tb.tb_frame)
        tb = tb.tb_next
    for frame in reversed(frames):
        found = set()
        for v in frame.f_locals.values():
            if isinstance(v, str | os.PathLike):
                try:
                    p = Path(v).resolve()
                except (OSError, ValueError, TypeError):
                    continue
                if p in given:
                    found.add(p)
        if not found:
            continue
        files = [p for p in found if p.is_file()]
        if len(found) == 1 or len(files) == 1:
            return given[(files or list(found))[0]]
        return None
    return None


def report_internal_error(exc, args, *, prog_name="dishsurf"):
    """Write the report of an unexpected exception and return its one-line summary.

    Parameters
    ----------
    exc : BaseException
        The exception, with its traceback.
    args : sequence of str
        The command line's arguments (without the program name).
    prog_name : str, optional
        The program's name, for the report.

    Returns
    -------
    line : str
        ``internal error [while reading|writing FILE]: Type: message (...) at
        file:line; report: PATH``,
        one line.
    path : pathlib.Path or None
        The report (in :func:`tempfile.gettempdir`), None when it could not be
        written.
    """
    where = _where(exc)
    file = _file_in_play(exc, args)
    expected = next((v for t, v in _EXPECTED.items() if isinstance(exc, t)), None)
    now = datetime.datetime.now(datetime.UTC)
    text = [
        f"{prog_name} internal error report",
        f"time_utc: {now.isoformat(timespec='seconds')}",
        f"argv: {[prog_name, *args]!r}",
        f"cwd: {os.getcwd()}",
        f"python: {sys.version.split()[0]} ({sys.executable})",
        f"platform: {platform.platform()}",
        *(f"{k}: {v}" for k, v in _versions().items()),
        *(
            f"env {k}={v}"
            for k, v in sorted(os.environ.items())
            if k.startswith(("DISHSURF_", "OPENBLAS_", "OMP_", "MKL_"))
        ),
        "",
        "".join(traceback.format_exception(exc)),
    ]
    path = None
    try:
        fd, name = tempfile.mkstemp(
            prefix=f"{prog_name}-report-{now:%Y%m%dT%H%M%SZ}-", suffix=".txt"
        )
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write("\n".join(text))
        path = Path(name)
    except OSError as write_error:
        tail = f"; no report: {write_error}"
    else:
        tail = f"; report: {path}"
    line = "internal error"
    if file is not None:
        line += f" while {file}"
    line += f": {type(exc).__name__}: {one_line(exc) or '(no message)'}"
    if expected is not None:
        line += f" ({expected})"
    if where is not None:
        line += f" at {where}"
    return line + tail, path


def run_command(command, args, *, prog_name="dishsurf"):
    """Run a click command as the console script does, and return its exit code.

    Usage errors print ``error: <message>; see '<command> --help'`` (exit 2), Ctrl-C
    ``interrupted`` (exit 130), a closed output pipe nothing (exit 141) and any other
    exception ``error: internal error ...; report: PATH`` (exit 70). Always one line.

    Parameters
    ----------
    command : click.Command
        The command line, ``typer.main.get_command(app)``.
    args : sequence of str
        Its arguments (without the program name).
    prog_name : str, optional
        The program's name in messages.

    Returns
    -------
    int
        The exit code.
    """
    args = [str(a) for a in args]
    with warnings.catch_warnings():
        # A warning no command caught is one line too (not Python's two, with source).
        warnings.showwarning = _show_warning
        return _run(command, args, prog_name)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {one_line(message)}", file=sys.stderr if file is None else file)


def _run(command, args, prog_name):
    try:
        with command.make_context(prog_name, args) as ctx:
            command.invoke(ctx)
        return EXIT_OK
    except typer.Exit as exc:
        return exc.exit_code
    except click_exceptions.NoArgsIsHelpError as exc:
        exc.show()  # the help, as click shows it
        return exc.exit_code
    except click_exceptions.UsageError as exc:
        hint = "" if exc.ctx is None else f"; see '{exc.ctx.command_path} --help'"
        _print_error(f"{exc.format_message()}{hint}")
        return EXIT_INPUT
    except click_exceptions.ClickException as exc:
        _print_error(exc.format_message())
        return exc.exit_code
    except (KeyboardInterrupt, typer.Abort):
        # On a terminal the cursor is after the "^C" it echoed: a line of its own.
        lead = "\n" if sys.stderr.isatty() else ""
        print(f"{lead}interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # Whoever read the output has gone; flushing at exit would fail again.
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return EXIT_PIPE
    except Exception as exc:
        line, _ = report_internal_error(exc, args, prog_name=prog_name)
        _print_error(line)
        return EXIT_INTERNAL
