"""Simulated epoch pairs for the photogrammetry tests (rendered once per module)."""

import numpy as np

from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.design.sensitivity import sensitivity
from dishsurf.io.epoch import epoch_in_memory
from dishsurf.simulate.frames import render_epoch


def as_epoch(tel, render):
    """An in-memory Epoch of a render (the file round trip is tested elsewhere)."""
    return epoch_in_memory(tel.name, render.frames)


def epoch_pair(tel, field, *, seed, exposures=None, drift_arcsec=0.0, drift_ppm=0.0, **kw):
    """Reference and displaced epoch of a telescope, and the truth."""
    rng = np.random.default_rng(seed)
    tt = tel.target_table
    ref = render_epoch(tel, exposures=exposures, rng=rng, **kw)
    disp = field.displacement(tt.xyz_m) if field is not None else np.zeros_like(tt.xyz_m)
    drift = {}
    if drift_arcsec or drift_ppm:
        for mc in tel.cameras_mounted:
            rot = rng.normal(0.0, drift_arcsec, 3) * ARCSEC
            drift[mc.id] = CameraDrift(tuple(rot), float(rng.normal(0.0, 1.0) * drift_ppm * 1e-6))
    ep = render_epoch(
        tel, displacement_m=disp, drift=drift, plan=ref.plan, exposures=exposures, rng=rng, **kw
    )
    truth = {
        "displacement_m": disp,
        "normal_m": np.einsum("ij,ij->i", disp, tt.normals),
        "drift": drift,
        "reference": ref,
        "epoch": ep,
    }
    return as_epoch(tel, ref), as_epoch(tel, ep), truth


def predicted_sigma_m(tel, result, *, exposures=None):
    """The description's prediction per reading: centroid noise x sensitivity x sqrt 2."""
    out = []
    tt = tel.target_table
    for r in result.rows:
        mc = tel.camera(r.camera)
        i = tt.index(r.id)
        s = sensitivity(mc.camera, tt.xyz_m[[i]], tel.focal_length_m)
        n = exposures or mc.spec.exposures
        out.append(s.sigma_normal_m(tel.measurement.centroid_precision_px, exposures=n)[0])
    return np.sqrt(2.0) * np.array(out)
