"""Figures saved whole: drawn to a temporary sibling and renamed into place."""

from __future__ import annotations

from dishsurf.io.atomic import atomic_path

__all__ = ["save_figure"]


def save_figure(fig, path, **savefig_kwargs):
    """Save ``fig`` to ``path`` through :func:`dishsurf.io.atomic.atomic_path`.

    A figure that fails to draw (a full disk, an unknown format) leaves an older file of
    that name as it was.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        The image; its extension names the format.
    **savefig_kwargs
        Passed to :meth:`~matplotlib.figure.Figure.savefig` (``dpi=``).

    Returns
    -------
    matplotlib.figure.Figure
        ``fig``.
    """
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **savefig_kwargs)
    return fig
