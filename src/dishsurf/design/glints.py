"""How many glints and occlusions the integrity flags catch, counted against the renderer's truth.

A window-level study (no whole epochs): one camera (f = 10 000 px, 5 um pixels) sees
24 targets of 10 mm at 7-12 m, tilted up to 50 deg, so their images are 8-14 px across;
each is rendered exactly (:func:`~dishsurf.simulate.frames.render_targets`) in a
reference geometry and again displaced by N(0, 2 mm) per axis, the exposure set so the
brightest peaks at 3000 DN over 100 DN of background (the others at 700-3000), with
the noise of ``generic-small``'s cameras (0.5 e-/DN, 5 e- read noise, 20 000 e- full
well) and one exposure per epoch. Every trial cuts one window (36 px, the rule of
:mod:`dishsurf.photogrammetry.epoch` for the largest image) around a target's reference
image in both epochs, draws independent noise, and injects into the epoch's image an
artefact of :mod:`dishsurf.simulate.artefacts` (or none, for the clean trials).

Both windows are centroided (:func:`~dishsurf.photogrammetry.centroid.measure_windows`)
and compared (:func:`~dishsurf.photogrammetry.integrity.compare_to_reference`, its flux
scale the median over the clean trials, as over a camera's mostly clean targets). The
reading is the offset ``epoch - reference`` and its truth the clean images' centroid
difference. A reading is harmful when it carries no flag and is off its truth by more
than 3 sigma (its propagated sigma, both epochs) along the direction in which the
target's normal motion images, a random direction per trial here (the normal
displacement a reading gives is the offset along it); the worst image axis is
counted too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim
from dishsurf.errors import InputError
from dishsurf.photogrammetry.centroid import measure_windows
from dishsurf.photogrammetry.integrity import compare_to_reference
from dishsurf.simulate.artefacts import GLINT_KINDS, KINDS, OCCLUSION_KINDS, render_windows
from dishsurf.simulate.frames import SensorNoise, auto_exposure_scale, render_targets, saturation_dn

__all__ = ["GlintStudy", "KindCounts", "run_glint_study"]

_F_PX = 10_000.0
_PIXEL_M = 5e-6
_SENSOR_PX = (2000, 1500)
_N_TARGETS = 24
_RANGE_M = (7.0, 12.0)
_MAX_TILT_DEG = 50.0
_DIAMETER_M = 0.01
_DISPLACEMENT_M = 2e-3
_WINDOW_PX = 36
_BACKGROUND_DN = 100.0
_NOISE = SensorNoise(gain_e_per_dn=0.5, read_noise_e=5.0, full_well_e=20_000.0)
# Harmful: off its truth by more than this many sigma, unflagged.
HARM_SIGMA = 3.0


@dataclass(frozen=True)
class KindCounts:
    """Counts of one kind of trial (or the clean ones).

    Attributes
    ----------
    n : int
        Trials.
    flagged : int
        Readings with any flag (the centroiding's or the integrity check's).
    by_integrity : int
        Readings the integrity check flagged (GLINT or OCCLUDED).
    harmful : int
        Unflagged readings off their truth by more than 3 sigma along the normal's
        image direction.
    harmful_worst_axis : int
        The same on the worse of the two image axes.
    true_shift_over_3_sigma : int
        Trials whose artefact's true centroid shift (noiseless, renderer) exceeds
        3 sigma along that direction: the ones that must be caught (a disc covered
        whole counts among them; its reading is MISSING).
    """

    n: int
    flagged: int
    by_integrity: int
    harmful: int
    harmful_worst_axis: int
    true_shift_over_3_sigma: int


@dataclass(frozen=True)
class GlintStudy:
    """What the flags caught.

    Attributes
    ----------
    counts : dict
        :class:`KindCounts` per kind: ``"clean"`` and each of
        :data:`~dishsurf.simulate.artefacts.KINDS`.
    clean_rms : dict
        RMS over the clean trials of each integrity statistic in its noise units
        (``flux``, ``trace``, ``shear`` and ``trefoil`` per component, ``peak``) and
        the mean ``chi2`` (6 for unit Gaussians): how the propagated noise matches the
        scatter.
    """

    counts: dict = field(default_factory=dict)
    clean_rms: dict = field(default_factory=dict)

    def group(self, kinds):
        """The counts of several kinds summed."""
        parts = [self.counts[k] for k in kinds]
        return KindCounts(
            *(sum(getattr(p, f) for p in parts) for f in KindCounts.__dataclass_fields__)
        )

    @property
    def glint(self):
        """All glint kinds."""
        return self.group(GLINT_KINDS)

    @property
    def occlusion(self):
        """All occlusion kinds."""
        return self.group(OCCLUSION_KINDS)


def _scene(rng):
    intr = Intrinsics(
        focal_length_m=_F_PX * _PIXEL_M,
        pixel_size_m=_PIXEL_M,
        width_px=_SENSOR_PX[0],
        height_px=_SENSOR_PX[1],
    )
    cam = Camera(intr, pose_from_aim([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], up=(0, -1, 0)), id="S")
    z = rng.uniform(*_RANGE_M, _N_TARGETS)
    margin = _WINDOW_PX
    uv = rng.uniform([margin, margin], [_SENSOR_PX[0] - margin, _SENSOR_PX[1] - margin],
                     (_N_TARGETS, 2))  # fmt: skip
    centre = np.array(_SENSOR_PX) / 2 - 0.5
    xyz = np.column_stack([(uv - centre) / _F_PX * z[:, None], z])
    tilt = np.radians(rng.uniform(0.0, _MAX_TILT_DEG, _N_TARGETS))
    az = rng.uniform(0.0, 2 * np.pi, _N_TARGETS)
    facing = np.column_stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    moved = xyz + rng.normal(0.0, _DISPLACEMENT_M, xyz.shape)
    ref = render_targets(cam, xyz, facing, _DIAMETER_M)
    ep = render_targets(cam, moved, facing, _DIAMETER_M)
    return ref, ep, auto_exposure_scale(ref)


def _counts(mask, flagged, by_integrity, along, worst, true_along):
    return KindCounts(
        int(mask.sum()),
        int((flagged & mask).sum()),
        int((by_integrity & mask).sum()),
        int((mask & ~flagged & (along > HARM_SIGMA)).sum()),
        int((mask & ~flagged & (worst > HARM_SIGMA)).sum()),
        int((mask & (true_along > HARM_SIGMA)).sum()),
    )


def run_glint_study(*, per_kind=250, clean=1000, seed=0, **limits):
    """Inject artefacts into window renders and count what the flags catch.

    Parameters
    ----------
    per_kind : int
        Trials of each kind of :data:`~dishsurf.simulate.artefacts.KINDS`.
    clean : int
        Trials without an artefact.
    seed : int
        Seed of the scene, the artefacts and the noise.
    **limits
        Passed to :func:`~dishsurf.photogrammetry.integrity.compare_to_reference`
        (``chi2_limit``, ``peak_limit_sigma``).

    Returns
    -------
    GlintStudy
    """
    if int(per_kind) < 1 or int(clean) < 1:
        raise InputError(f"per_kind = {per_kind!r}, clean = {clean!r}: expected at least 1 each")
    rng = np.random.default_rng(seed)
    ref_images, ep_images, scale = _scene(rng)
    kinds = [None] * int(clean) + [k for k in KINDS for _ in range(int(per_kind))]
    targets = rng.integers(0, _N_TARGETS, len(kinds))
    trials = list(zip((int(t) for t in targets), kinds, strict=True))
    win = render_windows(
        ref_images, ep_images, trials, exposure_scale_dn_m2=scale, window_px=_WINDOW_PX,
        background_dn=_BACKGROUND_DN, noise=_NOISE, rng=rng,
    )  # fmt: skip
    opts = {
        "saturation_dn": saturation_dn(_NOISE),
        "gain_e_per_dn": _NOISE.gain_e_per_dn,
        "read_noise_e": _NOISE.read_noise_e,
    }
    ref = measure_windows(win.reference, **opts)
    ep = measure_windows(win.epoch, **opts)
    is_clean = np.array([k is None for k in kinds])
    s = float(np.median(ep.flux_dn[is_clean] / ref.flux_dn[is_clean]))
    check = compare_to_reference(ref, ep, flux_scale=s, **limits)

    sig = np.hypot(
        np.column_stack([ref.sigma_u_px, ref.sigma_v_px]),
        np.column_stack([ep.sigma_u_px, ep.sigma_v_px]),
    )
    err = ep.uv_px - ref.uv_px - win.true_offset_px
    phi = rng.uniform(0.0, 2 * np.pi, len(kinds))
    direction = np.column_stack([np.cos(phi), np.sin(phi)])
    sig_along = np.sqrt(((sig * direction) ** 2).sum(axis=1))
    with np.errstate(invalid="ignore"):
        along = np.abs((err * direction).sum(axis=1)) / sig_along
        worst = np.nanmax(np.abs(err) / sig, axis=1, initial=0.0)
    shift = np.array([t.shift_px if t is not None else (0.0, 0.0) for t in win.injections])
    true_along = np.abs(np.nan_to_num((shift * direction).sum(axis=1), nan=np.inf)) / sig_along
    flagged = (np.asarray(ref.flags) | np.asarray(ep.flags) | check.flags) != 0
    by_integrity = check.flags != 0
    kind_of = np.array(["clean" if k is None else k for k in kinds])
    counts = {
        name: _counts(kind_of == name, flagged, by_integrity, along, worst, true_along)
        for name in ("clean", *KINDS)
    }

    def rms(z):
        return float(np.sqrt(np.nanmean(z[is_clean] ** 2)))

    clean_rms = {
        "flux": rms(check.flux_z),
        "trace": rms(check.trace_z),
        "shear": rms(check.shear_z) / np.sqrt(2.0),
        "trefoil": rms(check.trefoil_z) / np.sqrt(2.0),
        "peak": rms(check.peak_z),
        "chi2_mean": float(np.nanmean(check.chi2[is_clean])),
    }
    return GlintStudy(counts, clean_rms)
