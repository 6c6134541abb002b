"""Synthetic image offsets of the qtt preset's readings, shared by the surface tests."""

import numpy as np


def qtt_readings(tel):
    """Every (camera, target) reading of a telescope: cameras, positions, target indices."""
    table = tel.target_table
    cams, xyz, target = [], [], []
    for mounted in tel.cameras_mounted:
        for t in mounted.targets:
            cams.append(mounted.camera)
            xyz.append(table.xyz_m[t])
            target.append(t)
    return tuple(cams), np.array(xyz), np.array(target)


def image_offsets(cams, xyz, field, *, rng=None, sigma_px=0.01):
    """Nonlinear offsets ``project(P + d) - project(P)`` of every reading, (K, 2) px.

    Gaussian noise of ``sigma_px`` is added when ``rng`` is given.
    """
    d = field.displacement(xyz)
    out = np.empty((len(xyz), 2))
    groups = {}
    for i, c in enumerate(cams):
        groups.setdefault(id(c), (c, []))[1].append(i)
    for cam, rows in groups.values():
        out[rows] = cam.project(xyz[rows] + d[rows]) - cam.project(xyz[rows])
    if rng is not None:
        out = out + rng.normal(0.0, sigma_px, out.shape)
    return out
