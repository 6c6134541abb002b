"""Ready-made simulated epochs: the demo's deformation, camera drift, a rendered pair.

One place for the scenario that ``dishsurf demo``, the full-pipeline target-count
study and the benchmarks render, so that their figures are of the same case.
"""

from __future__ import annotations

import numpy as np

from dishsurf.camera.drift import ARCSEC, CameraDrift

__all__ = [
    "demo_epochs",
    "demo_outside_basis",
    "demo_truth",
    "random_drift",
    "random_mount_shift",
    "render_pair",
]


def demo_truth(tel, *, elevation_deg, rng, inplane_rms_m=0.05e-3, structure=None):
    """The demo's 3-D deformation of a telescope's dish: a truth outside the model.

    :func:`dishsurf.simulate.truth.scenario_truth` of the true structure
    (:func:`dishsurf.simulate.truth.true_structure` ``(tel)``: other gravity shape
    tables and seed than the model's, 30 % shape error) at ``elevation_deg`` against
    the rigging elevation, smooth random in-surface motion (correlation length 20 m)
    and a rigid shift of the dish relative to the hub (1 mm axial, 0.3 mm lateral,
    2 arcsec). How much of it the solver's basis cannot hold is
    :func:`dishsurf.simulate.truth.outside_basis`; until this truth, the demo drew
    the model's own gravity modes with jittered amplitudes, fitted to 1e-9 mm.

    Parameters
    ----------
    tel : Telescope
        The description.
    elevation_deg : float, deg
        Elevation of the deformed epoch.
    rng : numpy.random.Generator
        Source of the random in-surface field.
    inplane_rms_m : float, m
        RMS of the in-surface motion (0 leaves it out).
    structure : TrueStructure, optional
        The true structure; :func:`~dishsurf.simulate.truth.true_structure` ``(tel)``.

    Returns
    -------
    SumField
    """
    from dishsurf.simulate.truth import scenario_truth

    return scenario_truth(
        tel,
        elevation_deg=elevation_deg,
        rng=rng,
        structure=structure,
        inplane_rms_m=inplane_rms_m,
    )


def demo_outside_basis(tel, field):
    """How much of a demo truth lies outside the solver's default basis, at the actuators.

    Parameters
    ----------
    tel : Telescope
        The description.
    field : DeformationField
        The truth (:func:`demo_truth`).

    Returns
    -------
    dishsurf.simulate.truth.OutsideBasis
    """
    from dishsurf.pipeline import measurement_basis
    from dishsurf.simulate.truth import outside_basis

    f = tel.focal_length_m
    return outside_basis(field, measurement_basis(tel), tel.layout.actuators.xyz(f), f)


def random_drift(tel, rng, *, rotation_arcsec=1.0, scale=10e-6):
    """A drift of every mounted camera: rotations and a scale change drawn normal.

    Parameters
    ----------
    tel : Telescope
        The description.
    rng : numpy.random.Generator
        Source of the drifts.
    rotation_arcsec : float, arcsec
        1-sigma of each of the three rotations.
    scale : float
        1-sigma of the scale change.

    Returns
    -------
    dict
        Mounted camera id -> :class:`~dishsurf.camera.drift.CameraDrift`.
    """
    return {
        mc.id: CameraDrift(
            tuple(rng.normal(0, rotation_arcsec, 3) * ARCSEC), float(rng.normal(0, scale))
        )
        for mc in tel.cameras_mounted
    }


def random_mount_shift(tel, rng, shift_m):
    """A shift of every mounted camera's centre: ``shift_m`` long, in a random direction.

    Parameters
    ----------
    tel : Telescope
        The description.
    rng : numpy.random.Generator
        Source of the directions (uniform on the sphere).
    shift_m : float, m
        Length of every camera's shift (e.g. 2 um/K times the hub's temperature change).

    Returns
    -------
    dict
        Mounted camera id -> (3,) shift, dish frame, m (as
        :func:`~dishsurf.simulate.readings.simulate_targets` takes ``mount_translation_m``).
    """
    v = rng.normal(size=(len(tel.cameras_mounted), 3))
    v *= float(shift_m) / np.linalg.norm(v, axis=1)[:, None]
    return {mc.id: v[k] for k, mc in enumerate(tel.cameras_mounted)}


def render_pair(tel, field, *, exposures, rng, drift=None):
    """Render a reference epoch and one with the targets moved by ``field``.

    Parameters
    ----------
    tel : Telescope
        The description.
    field : DeformationField
        The deformation of the second epoch.
    exposures : int
        Exposures per epoch.
    rng : numpy.random.Generator
        Source of the noise.
    drift : dict, optional
        Camera drifts of the second epoch (:func:`random_drift`).

    Returns
    -------
    tuple
        The two :class:`~dishsurf.simulate.frames.EpochRender` results.
    """
    from dishsurf.simulate.frames import render_epoch

    ref = render_epoch(tel, exposures=exposures, rng=rng)
    ep = render_epoch(
        tel,
        displacement_m=field.displacement(tel.target_table.xyz_m),
        drift=drift,
        plan=ref.plan,
        exposures=exposures,
        rng=rng,
    )
    return ref, ep


def demo_epochs(tel, *, elevation_deg, exposures, seed, structure=None):
    """The demo's reference and deformed epochs, in memory, and the true field.

    Parameters
    ----------
    tel : Telescope
        The description.
    elevation_deg : float, deg
        Elevation of the deformed epoch (recorded in both epochs' metadata).
    exposures : int
        Exposures per epoch.
    seed : int or sequence of int
        Seed of everything drawn but the true structure.
    structure : TrueStructure, optional
        The true structure (:func:`demo_truth`'s default when None).

    Returns
    -------
    tuple
        ``(reference, epoch, field)``: two :class:`~dishsurf.io.epoch.Epoch` and the
        :func:`demo_truth` field.
    """
    from dishsurf.io.epoch import epoch_in_memory

    rng = np.random.default_rng(seed)
    field = demo_truth(tel, elevation_deg=elevation_deg, rng=rng, structure=structure)
    drift = random_drift(tel, rng)
    ref, ep = render_pair(tel, field, exposures=exposures, rng=rng, drift=drift)
    meta = {"elevation_deg": float(elevation_deg)}
    return (
        epoch_in_memory(tel.name, ref.frames, meta=meta),
        epoch_in_memory(tel.name, ep.frames, meta=meta),
        field,
    )
