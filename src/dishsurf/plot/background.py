"""Draw a figure in a second process started early, so that loading matplotlib overlaps.

A command that ends with a figure pays for importing matplotlib (~0.3 s) and then for
drawing. :class:`FigureProcess` starts a Python process at the beginning of the
command that imports matplotlib and the plotting function while the command computes
(on the machine's other core) and then waits for the arguments; the figure is the
same, drawn by the same function. If that process fails in any way, the figure is
drawn here instead, so the worst case is the time it would have cost anyway.

The arguments go through a pipe as a pickle; both ends are this package.
"""

from __future__ import annotations

import functools
import importlib
import pickle
import subprocess
import sys

__all__ = ["FigureProcess"]

# Seconds to wait for the figure before drawing it here instead.
_TIMEOUT_S = 120.0


def _resolve(target):
    """The function named ``"package.module:name"`` (``name`` may be dotted)."""
    module, _, name = target.partition(":")
    return functools.reduce(getattr, name.split("."), importlib.import_module(module))


class FigureProcess:
    """A process that will draw one figure with ``target(*args, **kwargs)``.

    Parameters
    ----------
    target : str
        ``"package.module:function"``, e.g.
        ``"dishsurf.plot.measurement:plot_measurement"``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as d, FigureProcess("pathlib:Path.touch") as fig:
    ...     fig.draw(pathlib.Path(d) / "f")  # touch(path), drawn in the other process
    ...     (pathlib.Path(d) / "f").exists()
    True
    """

    def __init__(self, target):
        self.target = target
        self._proc = None
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "dishsurf.plot.background", target],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
        except OSError:
            self._proc = None  # drawn here, later

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def draw(self, *args, **kwargs):
        """Draw the figure: in the other process if it is alive, else here.

        Returns
        -------
        object
            What the target returns when drawn here; None when drawn there.
        """
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                # Its stderr is read and dropped: if it failed, the figure is drawn here.
                proc.communicate(pickle.dumps((args, kwargs)), timeout=_TIMEOUT_S)
                if proc.returncode == 0:
                    return None
            except (OSError, subprocess.TimeoutExpired):
                _stop(proc)
        # The other process could not draw it (or never started): draw it here, where
        # a real error (a bad argument, a full disk) is raised as it would have been.
        return _resolve(self.target)(*args, **kwargs)

    def close(self):
        """Stop the process if it was not used."""
        proc, self._proc = self._proc, None
        if proc is not None:
            _stop(proc)


def _stop(proc):
    """Kill a figure process and close its pipes (left open, they leak descriptors)."""
    proc.kill()
    proc.wait()
    for stream in (proc.stdin, proc.stderr):
        try:
            stream.close()
        except OSError:  # a pipe to a killed process may refuse the last flush
            pass


def _main(target):
    """The other process: import everything, wait for the arguments, draw."""
    # What the figure costs to import is paid while the parent computes.
    import matplotlib.figure
    import matplotlib.tri  # noqa: F401

    func = _resolve(target)
    args, kwargs = pickle.loads(sys.stdin.buffer.read())
    func(*args, **kwargs)


if __name__ == "__main__":
    _main(sys.argv[1])
