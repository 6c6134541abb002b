"""``dishsurf simulate``: synthetic measurement data with known truth."""

from __future__ import annotations

import math
import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from dishsurf.camera.drift import ARCSEC, CameraDrift
from dishsurf.cli.checks import ELEVATION_DEG, in_range
from dishsurf.cli.errors import friendly
from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals
from dishsurf.io.atomic import check_output_folder
from dishsurf.io.epoch import geometry_digest, read_epoch, write_epoch
from dishsurf.telescope import PRESETS, load_telescope

__all__ = ["app", "random_drift", "truth_document"]

app = typer.Typer(help="Simulate measurement data with known truth.", no_args_is_help=True)

# Frames are held in memory until written: refuse epochs that would not fit.
_MAX_FRAME_BYTES = 4 * 2**30


def random_drift(camera_ids, *, rotation_arcsec, scale_ppm, rng):
    """One random drift per camera.

    Each rotation-vector component (camera x, y, z) is ``N(0, rotation_arcsec)`` and
    the scale change is ``scale_ppm * N(0, 1)`` ppm, drawn camera by camera in order.

    Parameters
    ----------
    camera_ids : sequence of str
        The cameras, in order.
    rotation_arcsec : float
        RMS of each rotation component, arcsec.
    scale_ppm : float
        RMS of the scale change, ppm.
    rng : numpy.random.Generator
        Source of the draws.

    Returns
    -------
    dict
        Camera id -> :class:`~dishsurf.camera.drift.CameraDrift`.
    """
    for name, v in (("--drift-rot-arcsec", rotation_arcsec), ("--drift-scale-ppm", scale_ppm)):
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{name} = {v!r}: expected a number >= 0")
    out = {}
    for cam in camera_ids:
        rot = rng.standard_normal(3) * rotation_arcsec * ARCSEC
        scale = float(rng.standard_normal()) * scale_ppm * 1e-6
        out[cam] = CameraDrift(tuple(float(x) for x in rot), scale)
    return out


def _points_truth(xyz, disp, n):
    dn = np.einsum("ij,ij->i", n, disp)
    return {
        "position_m": xyz,
        "displacement_m": disp,
        "displacement_mm": disp * 1e3,
        "normal_displacement_m": dn,
        "normal_displacement_mm": dn * 1e3,
    }


def _true_gravity(tel, elevation_deg, reference_elevation_deg, seed, shape_error):
    """The true structure's gravity change between two elevations, or None."""
    from dishsurf.simulate.truth import true_structure

    structure = true_structure(tel, seed=seed, shape_error=shape_error)
    return structure.gravity_change(elevation_deg, reference_elevation_deg)


def truth_document(tel, *, field, specs, drift, render, reference, gravity=None):
    """The ``truth.json`` of a simulated epoch.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The telescope.
    field : DeformationField
        The deformation since the reference.
    specs : list of str
        The deformation specs as given.
    drift : dict
        Camera id -> CameraDrift (cameras without one did not drift).
    render : dishsurf.simulate.frames.EpochRender
        The rendered epoch.
    reference : bool
        Whether this is a reference epoch.
    gravity : dict, optional
        The true structure's gravity in ``field`` (elevations, seed, shape error).

    Returns
    -------
    dict
        Displacements of targets and actuator points (3-D and along the design
        normal, m and mm), per-camera drift and exposure scale, per-image truth.
    """
    from dishsurf.simulate.deformation import describe

    f = tel.focal_length_m
    tt = tel.target_table
    acts = tel.layout.actuators
    a_xyz = acts.xyz(f)
    a_n = normals(a_xyz[:, 0], a_xyz[:, 1], f)
    drifts = {}
    for mc in tel.cameras_mounted:
        d = drift.get(mc.id, CameraDrift())
        drifts[mc.id] = {
            "rotation_rad": list(d.rotation_rad),
            "rotation_arcsec": d.rotation_arcsec,
            "scale": d.scale,
            "scale_ppm": d.scale_ppm,
        }
    return {
        "format": "dishsurf-truth/1",
        "telescope": tel.name,
        "reference": reference,
        "note": (
            "displacements are since the reference epoch, dish frame; normal components "
            "along the design surface normal, positive toward the focus side"
        ),
        "deformation": {
            "specs": list(specs),
            "gravity": gravity,
            # The true structure's gravity is described by its seed and shape error
            # (above); the rest of the field by its parts.
            "description": describe(field.fields[1] if gravity else field),
        },
        "targets": {
            "ids": list(tt.ids),
            **_points_truth(tt.xyz_m, field.displacement(tt.xyz_m), tt.normals),
        },
        "actuators": {
            "boundary": acts.boundary,
            **_points_truth(a_xyz, field.displacement(a_xyz), a_n),
        },
        "reference_targets": {
            "ids": list(tel.reference_table.ids),
            "position_m": tel.reference_table.xyz_m.tolist(),
            "displacement_mm": [[0.0, 0.0, 0.0] for _ in tel.reference_table.ids],
        },
        "drift": drifts,
        "exposure_scale_dn_m2": {k: p.exposure_scale_dn_m2 for k, p in render.plan.items()},
        "images": [t.as_dict() for t in render.images],
    }


def _frame_bytes(tel, plan_roi, roi, exposures):
    from dishsurf.simulate import frames as sim

    total = 0
    for mc in tel.cameras_mounted:
        w, h = mc.spec.sensor_px
        kind = plan_roi.get(mc.id)
        full = (
            (not kind)
            if kind is not None
            else not (roi if roi is not None else sim.use_roi_by_default(w, h))
        )
        if full:
            total += 2 * w * h * (mc.spec.exposures if exposures is None else exposures)
    return total


@app.command("epoch")
@friendly
def epoch(
    telescope: Annotated[
        str,
        typer.Option("--telescope", "-t", help=f"A preset ({', '.join(PRESETS)}) or a TOML file."),
    ],
    elevation_deg: Annotated[
        float,
        typer.Option(
            callback=ELEVATION_DEG,
            help="Elevation of the epoch, deg (0-90): the dish sags by the true structure's "
            "gravity between the reference epoch's elevation (--reference-dir's, else the "
            "rigging elevation) and this one, plus --deformation.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Epoch directory to write.")],
    reference: Annotated[
        bool, typer.Option("--reference", help="The reference epoch: no deformation, no drift.")
    ] = False,
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of the deformation, drift and noise, dimensionless.")
    ] = 0,
    deformation: Annotated[
        list[str] | None,
        typer.Option(
            "--deformation",
            help="Deformation since the reference, e.g. normal:rms_mm=0.3,corr_m=15 or "
            "rigid:dz_mm=1 (units in the key names); repeat to add (default: none).",
        ),
    ] = None,
    drift_rot_arcsec: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="arcsec", low=0.0),
            help="Camera drift: RMS of each rotation component, arcsec.",
        ),
    ] = 0.0,
    drift_scale_ppm: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="ppm", low=0.0),
            help="Camera drift: RMS of the scale change (P x N(0, 1)), ppm.",
        ),
    ] = 0.0,
    exposures: Annotated[
        int | None,
        typer.Option(min=1, help="Exposures per camera, count (default: the camera's)."),
    ] = None,
    roi: Annotated[
        bool | None,
        typer.Option(
            "--roi/--full-frames",
            help="ROI readout or full frames (default: full frames up to 4 Mpx sensors).",
        ),
    ] = None,
    reference_dir: Annotated[
        Path | None,
        typer.Option(
            help="Reference epoch whose ROI origins and exposure scales to reuse "
            "(default: none, from the geometry)."
        ),
    ] = None,
    gravity: Annotated[
        bool,
        typer.Option(
            "--gravity/--no-gravity",
            help="Deform by the true structure's gravity at --elevation-deg (default) or not.",
        ),
    ] = True,
    truth_seed: Annotated[
        int,
        typer.Option(
            min=1,
            help="Seed of the true structure (its gravity's random parts and shape errors; "
            "the preset models are seed 0, so the truth never is), dimensionless.",
        ),
    ] = 1,
    shape_error: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="", low=0.0, high=1.0),
            help="Shape error of the true structure per load case, as a fraction of the "
            "case's RMS, dimensionless.",
        ),
    ] = 0.3,
    temperature_c: Annotated[
        float | None,
        typer.Option(
            callback=in_range(unit="deg C", low=-90.0, high=60.0),
            help="Air temperature to record in epoch.json, deg C (default: not recorded).",
        ),
    ] = None,
    vertical_gradient_k_per_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="K/m", low=-50.0, high=50.0),
            help="Temperature gradient along the local vertical that refracts the sight "
            "lines of this epoch, K/m (default 0: none).",
        ),
    ] = 0.0,
    radial_gradient_k_per_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="K/m", low=-50.0, high=50.0),
            help="Temperature gradient away from the dish axis that refracts the sight "
            "lines of this epoch, K/m (default 0: none).",
        ),
    ] = 0.0,
    gradient_error_k_per_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="K/m", low=0.0, high=50.0),
            help="1-sigma error of the gradient sensors per component, K/m (default 0): "
            "epoch.json records each gradient plus a N(0, this) draw of --seed, and this "
            "sigma; the true gradients go to truth.json.",
        ),
    ] = 0.0,
    turbulence_px: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="px", low=0.0, high=50.0),
            help="The air's image jitter, 1-sigma per image axis of one exposure, px "
            "(default 0: still air): an AR(1) series over the exposures (0.5 s apart, "
            "correlation time 1 s) correlated between a camera's sight lines over 3 deg "
            "(docs/field.md).",
        ),
    ] = 0.0,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace a non-empty --out folder whole (never an input)."),
    ] = False,
):
    """Render one epoch of every camera's frames, with its truth, into a directory."""
    check_output_folder(
        out, inputs=[] if reference_dir is None else [reference_dir], force=force, option="--out"
    )
    tel = load_telescope(telescope)
    if not (math.isfinite(elevation_deg) and 0.0 <= elevation_deg <= 90.0):
        raise InputError(f"--elevation-deg {elevation_deg}: expected 0 to 90")
    specs = [s for s in (deformation or []) if s.strip().lower() != "none"]
    if reference and (specs or drift_rot_arcsec or drift_scale_ppm or reference_dir):
        raise InputError(
            "a reference epoch is the undeformed dish seen by undrifted cameras: drop "
            "--deformation, --drift-* and --reference-dir, or --reference"
        )
    # The renderer (and scipy.stats under it) is imported by the command that needs
    # it, not by every `dishsurf` command.
    from dishsurf.simulate import frames as sim
    from dishsurf.simulate.deformation import SumField, parse_deformation

    # A fourth stream for the sensors' error leaves the first three as they were.
    deform_ss, drift_ss, noise_ss, air_ss = np.random.SeedSequence(seed).spawn(4)
    field = parse_deformation(
        specs,
        focal_length_m=tel.focal_length_m,
        radius_m=tel.optics.diameter_m / 2.0,
        rng=np.random.default_rng(deform_ss),
    )
    ids = [mc.id for mc in tel.cameras_mounted]
    drift = {}
    if drift_rot_arcsec or drift_scale_ppm:
        drift = random_drift(
            ids,
            rotation_arcsec=drift_rot_arcsec,
            scale_ppm=drift_scale_ppm,
            rng=np.random.default_rng(drift_ss),
        )

    plan = {}
    reference_elevation_deg = tel.frame.rigging_elevation_deg
    if reference_dir is not None:
        ref = read_epoch(reference_dir, telescope=tel)
        if ref.meta.get("elevation_deg") is not None:
            reference_elevation_deg = float(ref.meta["elevation_deg"])
        if not ref.reference:
            raise InputError(f"{reference_dir}: not a reference epoch (epoch.json reference false)")
        plan = sim.plan_from_epoch(ref)
        for why in ref.failed.values():
            print(f"note: reference {why}; its readout comes from the geometry", file=sys.stderr)
        if roi is not None:
            clash = [c for c, p in plan.items() if p.roi != roi]
            if clash:
                kind = "full frames" if roi is False else "ROIs"
                raise InputError(
                    f"the reference does not read camera {clash[0]} as {kind}: drop "
                    "--roi/--full-frames to follow the reference"
                )
    sag = None
    if gravity and not reference:
        sag = _true_gravity(tel, elevation_deg, reference_elevation_deg, truth_seed, shape_error)
        if reference_dir is None:
            print(
                f"note: no --reference-dir: the reference epoch is taken at the rigging "
                f"elevation, {reference_elevation_deg:g} deg",
                file=sys.stderr,
            )
    if sag is not None:
        field = SumField((sag, field))
    need = _frame_bytes(tel, {c: p.roi for c, p in plan.items()}, roi, exposures)
    if need > _MAX_FRAME_BYTES:
        raise InputError(f"full frames of this epoch would take {need / 2**30:.0f} GiB: use --roi")

    air = _air(
        tel,
        elevation_deg,
        (vertical_gradient_k_per_m, radial_gradient_k_per_m),
        gradient_error_k_per_m,
        np.random.default_rng(air_ss),
        turbulence_px=turbulence_px,
    )
    render = sim.render_epoch(
        tel,
        displacement_m=field.displacement(tel.target_table.xyz_m),
        drift=drift,
        plan=plan,
        roi=roi,
        exposures=exposures,
        air=air,
        rng=np.random.default_rng(noise_ss),
    )
    n_exp = {
        f.shape[0] if isinstance(f, np.ndarray) else f.n_exposures for f in render.frames.values()
    }
    meta = {
        "elevation_deg": elevation_deg,
        "temperature_c": temperature_c,
        "reference": reference,
        "exposures": n_exp.pop() if len(n_exp) == 1 else None,
        "seed": seed,
        "simulated": True,
        "deformation": specs,
        "gravity": None
        if sag is None
        else {
            "reference_elevation_deg": reference_elevation_deg,
            "truth_seed": truth_seed,
            "shape_error": shape_error,
        },
        "drift_rot_arcsec": drift_rot_arcsec,
        "drift_scale_ppm": drift_scale_ppm,
        "reference_dir": None if reference_dir is None else str(reference_dir),
        "peak_dn": sim.DEFAULT_PEAK_DN,
        "background_dn": sim.DEFAULT_BACKGROUND_DN,
        "psf_sigma_px": sim.DEFAULT_PSF_SIGMA_PX,
        # The gradients as the sensors read them (what the measurement corrects by).
        **render.weather,
    }
    if meta["exposures"] is None:
        raise InputError("cameras with different exposure counts: give --exposures")
    truth = truth_document(
        tel,
        field=field,
        specs=specs,
        drift=drift,
        render=render,
        reference=reference,
        gravity=meta["gravity"],
    )
    if air is not None:
        truth["air"] = {
            "vertical_gradient_k_per_m": air.now.vertical_gradient_k_per_m,
            "radial_gradient_k_per_m": air.now.radial_gradient_k_per_m,
            "up": list(air.now.up),
            "turbulence_px": air.now.turbulence_px,
        }
    camera_meta = {
        cam: {"exposure_scale_dn_m2": p.exposure_scale_dn_m2} for cam, p in render.plan.items()
    }
    write_epoch(
        out,
        telescope_name=tel.name,
        meta=meta,
        frames=render.frames,
        truth=truth,
        camera_meta=camera_meta,
        geometry_digest=geometry_digest(tel),
    )
    n_roi = sum(1 for p in render.plan.values() if p.roi)
    seen = sum(1 for t in render.images if t.on_sensor and t.peak_dn > 0)
    print(
        f"wrote {out}: {len(render.frames)} cameras ({n_roi} as ROIs), {meta['exposures']} "
        f"exposures each, {seen} of {len(render.images)} target images on the sensors"
    )


def _air(tel, elevation_deg, gradients_k_per_m, error_k_per_m, rng, *, turbulence_px=0.0):
    """The air an epoch is drawn in and as its sensors record it.

    The vertical gradient lies along the local vertical at ``elevation_deg``
    (:func:`~dishsurf.photogrammetry.refraction.local_up`), where the measurement
    takes it; the recorded gradients are the true ones plus ``N(0, error_k_per_m)``.
    Without gradients the air is isothermal, not absent: the pressure's fall with
    height bends the sight lines at every elevation (recorded as 0 K/m, so that the
    measurement corrects the change between two epochs' elevations). ``turbulence_px``
    jitters the true air's images (the measurement estimates it from the exposures).
    """
    from dishsurf.simulate.atmosphere import Air, Weather, local_up

    up = local_up(elevation_deg, x_axis_raises_elevation=tel.frame.x_axis_raises_elevation)
    vertical, radial = (float(g) for g in gradients_k_per_m)
    e = rng.normal(0.0, error_k_per_m, 2) if error_k_per_m else np.zeros(2)
    true = Weather(
        vertical_gradient_k_per_m=vertical,
        radial_gradient_k_per_m=radial,
        up=up,
        turbulence_px=float(turbulence_px),
    )
    recorded = Weather(
        vertical_gradient_k_per_m=vertical + float(e[0]),
        radial_gradient_k_per_m=radial + float(e[1]),
        up=up,
    )
    return Air(now=true, recorded_now=recorded, gradient_sigma_k_per_m=float(error_k_per_m))


class StationKind(StrEnum):
    feed_arm = "feed-arm"
    rim = "rim"
    ground = "ground"


@app.command("scan")
@friendly
def scan(
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help="Point cloud to write (CSV, header x,y,z, m); the truth goes "
            "beside it as <stem>.truth.json.",
        ),
    ],
    station: Annotated[
        list[StationKind] | None,
        typer.Option(
            "--station",
            help="Scanner station: feed-arm (near the focus), rim (on a mast at the rim) or "
            "ground (in front of the dish); repeat for several, registered into the first's "
            "frame (default: one feed-arm station).",
        ),
    ] = None,
    focal_length_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="m", low=0.0, low_open=True),
            help="Focal length of the parent paraboloid, m.",
        ),
    ] = 60.0,
    offset_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="m", low=0.0),
            help="Aperture centre's distance from the parent axis, m (0: on axis).",
        ),
    ] = 54.0,
    diameter_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="m", low=0.0, low_open=True), help="Aperture diameter, m."
        ),
    ] = 100.0,
    points: Annotated[
        int, typer.Option(min=100, help="Surface points in all, about, count.")
    ] = 56_000,
    range_noise_mm: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="mm", low=0.0),
            help="Range noise at zero range, mm; it grows with range (see --noise-range-m) "
            "and as 1 / sqrt(cos incidence).",
        ),
    ] = 1.0,
    noise_range_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="m", low=0.0, low_open=True),
            help="Range over which the range noise doubles, m.",
        ),
    ] = 100.0,
    range_scale_ppm: Annotated[
        float, typer.Option(help="Range scale error of every return, ppm.")
    ] = 0.0,
    range_offset_mm: Annotated[float, typer.Option(help="Range offset of every return, mm.")] = 0.0,
    panel_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="m", low=0.0, low_open=True),
            help="Panel size, m: beams straddling a panel gap or the rim may return mixed pixels.",
        ),
    ] = 2.5,
    structure_fraction: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="", low=0.0, high=1.0, high_open=True),
            help="Returns of other structures (clusters 5-70 m off the surface) per "
            "surface point, dimensionless.",
        ),
    ] = 0.02,
    shadows: Annotated[
        int,
        typer.Option(min=0, help="Occluders casting shadows per station, count."),
    ] = 3,
    targets: Annotated[
        int,
        typer.Option(
            min=0,
            help="Sphere targets on the section, count: with 4 or more, each station's cloud "
            "and target centres are also written in its own frame, as <stem>.station<k>.csv "
            "and <stem>.station<k>.targets.csv, for `dishsurf scan register` (default 0: "
            "none).",
        ),
    ] = 0,
    target_sigma_mm: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="mm", low=0.0, low_open=True),
            help="Target-centre noise at zero range, mm; it doubles at 100 m.",
        ),
    ] = 0.3,
    seed: Annotated[int, typer.Option(min=0, help="Seed of every draw, dimensionless.")] = 0,
):
    """Simulate a laser-scanner cloud of a paraboloid section, with its truth beside it."""
    from dishsurf.io.atomic import check_output_file
    from dishsurf.simulate.scan import scan_cloud, write_scan

    check_output_file(out, option="--out")
    cloud = scan_cloud(
        focal_length_m=focal_length_m,
        offset_m=offset_m,
        diameter_m=diameter_m,
        stations=[s.value for s in station] if station else ("feed-arm",),
        n_points=points,
        range_noise_m=range_noise_mm * 1e-3,
        noise_range_m=noise_range_m,
        range_scale=range_scale_ppm * 1e-6,
        range_offset_m=range_offset_mm * 1e-3,
        panel_m=panel_m,
        structure_fraction=structure_fraction,
        n_shadows=shadows,
        seed=seed,
    )
    if 0 < targets < 4:
        raise InputError(f"--targets {targets}: expected 0 (none) or at least 4")
    truth = write_scan(cloud, out)
    if targets:
        from dishsurf.simulate.scan import station_scans, write_station_scans

        _, scans = station_scans(
            cloud, n_targets=targets, target_sigma_m=target_sigma_mm * 1e-3, seed=seed + 1
        )
        for cloud_path, targets_path in write_station_scans(scans, out):
            print(f"wrote {cloud_path} and {targets_path} (that station's own frame)")
    kinds = np.bincount(cloud.kind, minlength=3)
    print(
        f"wrote {out}: {len(cloud.points_m)} points from {len(cloud.stations)} station(s) "
        f"({kinds[0]} surface, {kinds[1]} mixed pixels, {kinds[2]} other structures; "
        f"{int(cloud.outlier.sum())} outliers); truth in {truth}"
    )
