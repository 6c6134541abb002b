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


def qtt_scene():
    """The qtt preset's readings with its paraboloid and order-6 basis, as a dict.

    Keys ``tel, f, radius, cams, xyz, paraboloid, basis, actuators``.
    """
    from dishsurf.surface.modes import combine, focal_mode, rigid_modes, zernike_normal_modes
    from dishsurf.telescope import load_telescope

    tel = load_telescope("qtt")
    f = tel.focal_length_m
    cams, xyz, _ = qtt_readings(tel)
    paraboloid = combine(rigid_modes(focal_length_m=f), focal_mode(f))
    radius = tel.optics.diameter_m / 2
    basis = combine(paraboloid, zernike_normal_modes(radius, 6, focal_length_m=f))
    return {
        "tel": tel,
        "f": f,
        "radius": radius,
        "cams": cams,
        "xyz": xyz,
        "paraboloid": paraboloid,
        "basis": basis,
        "actuators": tel.layout.actuators.xyz(f),
    }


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
