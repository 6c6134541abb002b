"""The structure of the dish: the physics the measurement model and the simulator share.

* :mod:`~dishsurf.structure.patterns`: scalar patterns on the aperture (constant,
  smooth random) and the fixed aperture sample random patterns are normalised on;
* :mod:`~dishsurf.structure.zernike`: Zernike polynomials, unit RMS on the disc;
* :mod:`~dishsurf.structure.fields`: 3-D displacement fields (normal, in-surface,
  rigid, focal change, sums and scalings) and their normal and in-surface parts;
* :mod:`~dishsurf.structure.description`: fields to JSON-ready dicts and back;
* :mod:`~dishsurf.structure.loads`: the load laws (gravity against elevation,
  temperature, wind) and the unit gravity modes a solver fits;
* :mod:`~dishsurf.structure.model`: the structure model as data: a telescope's own
  (finite-element) response to unit loads at surface nodes, interpolated over the
  surface, and generated from the load laws above;
* :mod:`~dishsurf.structure.model_files`: its ``dishsurf-structure/1`` files, read,
  checked and written.

A measurement takes its modes from here (:mod:`dishsurf.surface.modes`); the truth it is
tested against is drawn in :mod:`dishsurf.simulate` from other seeds and shapes.
"""

__all__ = []
