"""Synthetic truth: simulated dishes, clouds, cameras and beams with known answers.

The truth's home is :mod:`dishsurf.simulate.truth`: the simulated telescope's real
structure (other gravity shape tables, seed and a shape error than the model the
solver fits), the deformation of a scenario, and how much of it lies outside the
solver's basis. :mod:`dishsurf.simulate.scenarios` renders the demo's epochs from it.
"""
