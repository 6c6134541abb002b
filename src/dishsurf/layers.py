"""The layers of the package, lowest first: who may import whom.

A module imports only from its own layer or from layers below it, and only
:data:`SIMULATE_IMPORTERS` import ``dishsurf.simulate`` (the truth is never the model:
a measurement must be testable apart from the simulator that makes its truth).
``tests/test_layers.py`` reads every import of every module (module level and inside
functions) and fails on one that runs upward, on a forbidden import of the simulator
and on an import cycle. README.md "Layout" shows the same order.

Why this order:

* ``errors``, ``validate``, ``cache`` (a content-addressed JSON cache that imports
  nothing of dishsurf), ``threads``, ``blas_threads`` and this table are used everywhere;
* ``geometry``: the design paraboloid, frames, the panel layout;
* ``camera`` and ``structure`` (3-D displacement fields, Zernike terms, load laws)
  stand on the geometry alone;
* ``telescope`` turns a description file into geometry and cameras (and, later, names
  its structure model), so it sits above both and below everything that is handed a
  telescope;
* the measurement paths, ``pointcloud``, ``photogrammetry`` and ``surface``;
* ``actuators`` turn a surface into strokes;
* ``pipeline`` wires the hub cameras' stages together, and ``holography`` beside it a
  beam map's (to a surface map and on to strokes; never the simulator that makes one);
  ``renewal`` carries the absolute state to a new reference epoch through the pipeline;
* ``io`` reads and writes epochs and products, so it may use what it stores;
* ``simulate`` (the truth) and ``design`` (studies that run the pipeline on it);
* ``plot`` draws what the layers below computed;
* ``cli`` parses, calls and prints; ``service`` (the archive, the inbox and the stroke
  hand-off of an observatory) sits beside it and may use anything below.

Examples
--------
>>> layer_of("dishsurf.surface.modes") > layer_of("dishsurf.structure.loads")
True
>>> layer_of("dishsurf.simulate.loads") == layer_of("dishsurf.design.tables")
True
"""

from __future__ import annotations

__all__ = ["LAYERS", "SIMULATE_IMPORTERS", "layer_of"]

#: Module-name prefixes, one tuple per layer, lowest first. A module belongs to the
#: layer of the longest prefix naming it or a package above it; the bare ``"dishsurf"``
#: names the package's ``__init__`` only, so that a new subpackage must be placed here.
LAYERS = (
    (
        "dishsurf",
        "dishsurf.errors",
        "dishsurf.validate",
        "dishsurf.cache",
        "dishsurf.threads",
        "dishsurf.blas_threads",
        "dishsurf.layers",
        "dishsurf.data",
    ),
    ("dishsurf.geometry",),
    ("dishsurf.camera", "dishsurf.structure"),
    ("dishsurf.telescope", "dishsurf.telescope_calibration"),
    (
        "dishsurf.pointcloud",
        "dishsurf.photogrammetry",
        "dishsurf.surface",
    ),
    ("dishsurf.actuators",),
    ("dishsurf.pipeline", "dishsurf.holography", "dishsurf.renewal"),
    ("dishsurf.io",),
    ("dishsurf.simulate", "dishsurf.design"),
    ("dishsurf.plot",),
    ("dishsurf.cli", "dishsurf.__main__", "dishsurf.service"),
)

#: The only packages that may import ``dishsurf.simulate`` (besides tests and
#: benchmarks, which are not in the package).
SIMULATE_IMPORTERS = ("dishsurf.simulate", "dishsurf.design", "dishsurf.cli")


def layer_of(module, layers=LAYERS):
    """The layer (0 = lowest) of a dotted module name, or None when none names it.

    Parameters
    ----------
    module : str
        Dotted name, e.g. ``"dishsurf.surface.fit"``.
    layers : tuple of tuple of str
        The table to look in (:data:`LAYERS` by default).

    Returns
    -------
    int or None

    Examples
    --------
    >>> layer_of("dishsurf"), layer_of("dishsurf.geometry.frames"), layer_of("dishsurf.new")
    (0, 1, None)
    """
    best, found = -1, None
    for level, prefixes in enumerate(layers):
        for prefix in prefixes:
            # A top-level name (the package itself) names its __init__ only.
            inside = "." in prefix and module.startswith(prefix + ".")
            if (module == prefix or inside) and len(prefix) > best:
                best, found = len(prefix), level
    return found
