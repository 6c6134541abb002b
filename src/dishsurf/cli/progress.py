"""Progress of a command's long steps: one transient bar on stderr, on a terminal only.

Off a terminal (piped, redirected, under a test runner) nothing is drawn, so that
logs and ``--json`` output hold only what they held before. The bar is transient:
once the command is done it is erased, and what the command prints stays.
"""

from __future__ import annotations

__all__ = ["CommandProgress"]


class CommandProgress:
    """A progress bar with a changing description, for ``with`` blocks.

    Parameters
    ----------
    console : rich.console.Console
        Where to draw (the stderr console of the command).
    enabled : bool
        Draw at all; callers pass ``sys.stderr.isatty()``.

    Examples
    --------
    >>> from rich.console import Console
    >>> with CommandProgress(Console(), enabled=False) as bar:
    ...     bar.update("reading", 0.5)
    >>> bar.fraction
    0.5
    """

    def __init__(self, console, *, enabled):
        self.console = console
        self.enabled = bool(enabled)
        self.fraction = 0.0
        self._bar = None
        self._task = None

    def __enter__(self):
        if self.enabled:
            from rich.progress import (
                BarColumn,
                Progress,
                SpinnerColumn,
                TaskProgressColumn,
                TextColumn,
                TimeElapsedColumn,
            )

            self._bar = Progress(
                SpinnerColumn(),
                TextColumn("{task.description}"),
                BarColumn(),
                TaskProgressColumn(),
                TimeElapsedColumn(),
                console=self.console,
                transient=True,
            )
            self._bar.__enter__()
            self._task = self._bar.add_task("starting", total=1.0)
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)
            self._bar = None
        return False

    def update(self, description, fraction):
        """Show ``description`` with ``fraction`` (0-1) of the work done.

        The bar never moves back: a fraction below the last one keeps the last.

        Parameters
        ----------
        description : str
            What is being done now.
        fraction : float
            Share of the whole command done, 0-1.
        """
        self.fraction = min(1.0, max(self.fraction, float(fraction)))
        if self._bar is not None:
            self._bar.update(self._task, description=description, completed=self.fraction)
