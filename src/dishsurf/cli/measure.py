"""``dishsurf measure``: an epoch against its reference -> the stroke table."""

from __future__ import annotations

import math
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from dishsurf.cli.checks import CENTRE_UNCERTAINTY_MM, POSE_UNCERTAINTY_DEG, in_range
from dishsurf.cli.errors import friendly, look_if, misfit_reason

__all__ = ["measure_command", "measure_with_progress", "write_measurement"]

# Share of the whole command done at the end of each step, for the progress bar: on a
# qtt epoch the targets take about half of the time after the imports, the figure
# about a fifth.
_TARGETS_DONE, _SOLVED, _WRITTEN = 0.5, 0.8, 0.85
# measure_epoch reports each stage when it ends, as a fraction of its own work in
# which the targets (handed to it here) count 0.4: the rest is mapped onto
# _TARGETS_DONE.._SOLVED, and the bar shows what comes next.
_EPOCH_TARGETS_SHARE = 0.4
_NEXT_STAGE = {"targets": "solving the surface", "surface": "solving the strokes"}


def measure_with_progress(tel, reference, epoch, report, **options):
    """Measure an epoch, reporting progress: the targets camera by camera, then the solve.

    The targets are read first (:func:`dishsurf.photogrammetry.epoch.target_displacements`,
    one report per camera) and handed to :func:`dishsurf.pipeline.measure_epoch`,
    which reports its stages; its ``timings_s`` then count the targets as before.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    reference, epoch : dishsurf.io.epoch.Epoch
        The two epochs.
    report : callable
        ``report(description, fraction)``, fraction of the whole ``dishsurf measure``
        (0 to ``0.8`` here; :func:`write_measurement` goes on to 1).
    **options
        Passed to ``measure_epoch``.

    Returns
    -------
    EpochMeasurement
    """
    from dishsurf.photogrammetry.epoch import target_displacements
    from dishsurf.pipeline import measure_epoch

    def camera(done, total):
        report(f"measuring targets: camera {done} of {total}", _TARGETS_DONE * done / total)

    def stage(name, fraction):
        done = max(0.0, fraction - _EPOCH_TARGETS_SHARE) / (1.0 - _EPOCH_TARGETS_SHARE)
        report(
            _NEXT_STAGE.get(name, f"{name} done"), _TARGETS_DONE + (_SOLVED - _TARGETS_DONE) * done
        )

    report("measuring targets", 0.0)
    t0 = time.perf_counter()
    reading = ("pose_uncertainty_deg", "centre_uncertainty_m", "turbulence_angle_rad")
    search = {k: options.pop(k) for k in reading if k in options}
    targets = target_displacements(tel, reference, epoch, progress=camera, **search)
    t_targets = time.perf_counter() - t0
    report("solving the surface", _TARGETS_DONE)
    m = measure_epoch(tel, reference, epoch, targets=targets, progress=stage, **options)
    timings = dict(m.timings_s)
    timings["targets_s"] = t_targets
    timings["total_s"] = timings.get("total_s", 0.0) + t_targets
    return replace(m, timings_s=timings)


def write_measurement(out, tel, m, *, provenance, plot=True, progress=None, figure=None):
    """Write the products (:func:`dishsurf.io.products.write_measurement`) and the figure.

    ``progress``, when given, is called as in :func:`measure_with_progress`;
    ``figure``, a :class:`~dishsurf.plot.background.FigureProcess` of
    ``plot_measurement`` started earlier, draws the figure.
    """
    from dishsurf.io.products import write_measurement as write_products

    report = progress or (lambda description, fraction: None)
    steps = {"tables": ("writing the tables", _SOLVED), "figure": ("drawing the figure", _WRITTEN)}
    write_products(
        out,
        tel,
        m,
        provenance=provenance,
        draw_figure=_figure_drawer(tel, m, figure) if plot else None,
        progress=lambda step: report(*steps[step]),
    )


def _figure_drawer(tel, m, figure):
    """``draw(path)``: the measurement figure, in ``figure``'s process when given."""
    from dishsurf.pipeline import USABLE_FLAGS
    from dishsurf.plot.measurement import plot_measurement

    tt = tel.target_table
    # A target is shown as used when the solve used one of its readings (those
    # flagged only "not-normal" or "inconsistent" are used: the image solve models
    # the 3-D motion behind those flags); its colour is its readings' mean normal
    # value, each read alone.
    sums, counts = np.zeros(len(tt)), np.zeros(len(tt))
    for r in m.targets.rows:
        if set(r.flags) <= USABLE_FLAGS and np.isfinite(r.dn_m):
            i = tt.index(r.id)
            sums[i] += r.dn_m * 1e3
            counts[i] += 1
    flagged = counts == 0
    dn = np.where(flagged, np.nan, sums / np.maximum(counts, 1))
    act = m.actuator_xyz_m
    draw = plot_measurement if figure is None else figure.draw
    kwargs = {
        "dish_radius_m": tel.optics.diameter_m / 2,
        "hub_radius_m": tel.optics.hub_radius_m,
        "target_xy_m": tt.xyz_m[:, :2],
        "target_dn_mm": dn,
        "target_flagged": flagged,
        "surface_xy_m": m.sample_xy_m,
        "surface_mm": m.sample_deviation_m * 1e3,
        "actuator_xy_m": act[:, :2],
        "stroke_mm": m.strokes.stroke_mm,
        "actuator_flags": np.array([bool(f) for f in m.strokes.flags]),
        "title": f"{tel.name}: measured surface and strokes",
        "summary_lines": (
            f"RMS {m.rms_actuators_m * 1e3:.3f} mm at actuators after best fit",
            f"pointing {m.pointing_arcsec[0]:+.2f}, {m.pointing_arcsec[1]:+.2f} arcsec",
        ),
    }
    return lambda path: draw(path, **kwargs)


def _zernike_order(text):
    """``--zernike-order``: an integer >= 0 or "cv"."""
    from dishsurf.errors import InputError

    if text.strip().lower() == "cv":
        return "cv"
    try:
        order = int(text)
    except ValueError:
        raise InputError(f"--zernike-order {text!r}: expected an integer >= 0 or 'cv'") from None
    if order < 0:
        raise InputError(f"--zernike-order {text!r}: expected an integer >= 0 or 'cv'")
    return order


def _structure_option(text):
    """``--structure``: None (the telescope's), "none", or an existing path."""
    from dishsurf.errors import InputError

    if text is None or text.strip().lower() == "none":
        return None
    if not text.strip():
        raise InputError("--structure '': expected a dishsurf-structure/1 folder or 'none'")
    path = Path(text)
    if not path.exists():
        raise InputError(
            f"--structure {text}: no such file or folder, expected a dishsurf-structure/1 "
            "folder (dishsurf structure generate writes one) or 'none'"
        )
    return path


def _motion_prior(text):
    """``--motion-prior``: "default", "fit", "none" or the numbers of a MotionPrior."""
    from dishsurf.errors import InputError

    word = text.strip().lower()
    if word in ("default", "fit"):
        return word
    if word == "none":
        return None
    from dishsurf.surface.random_motion import MotionPrior

    expected = (
        "expected 'default', 'fit', 'none' or NORMAL_MM,NORMAL_M,INPLANE_MM,INPLANE_M[,SETTING_MM]"
    )
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--motion-prior {text!r}: {expected}") from None
    if len(values) not in (4, 5):
        raise InputError(f"--motion-prior {text!r}: {expected}")
    names = ("NORMAL_MM", "NORMAL_M", "INPLANE_MM", "INPLANE_M", "SETTING_MM")
    for name, v in zip(names, values, strict=False):
        # In the user's words: the library would name normal_rms_m in metres.
        ok = math.isfinite(v) and (v >= 0 if name == "SETTING_MM" else v > 0)
        if not ok:
            bound = ">= 0" if name == "SETTING_MM" else "> 0"
            raise InputError(f"--motion-prior {text!r}: {name} = {v:g}, expected a finite {bound}")
    setting_mm = values[4] if len(values) == 5 else 0.0
    return MotionPrior(
        values[0] * 1e-3, values[1], values[2] * 1e-3, values[3], setting_rms_m=setting_mm * 1e-3
    )


def _prior_scale(text):
    """``--prior-scale``: None (as given), ``"reml"`` or a positive factor."""
    from dishsurf.errors import InputError

    t = text.strip().lower()
    if t == "given":
        return None
    if t == "reml":
        return "reml"
    try:
        v = float(t)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and v > 0):
        raise InputError(
            f"--prior-scale {text!r}: expected 'given', 'reml' or a positive finite number"
        )
    return v


@friendly
def measure_command(
    reference_dir: Annotated[Path, typer.Argument(help="The reference epoch's folder.")],
    epoch_dir: Annotated[Path, typer.Argument(help="The epoch's folder.")],
    out: Annotated[Path, typer.Option(help="Folder for the results.")],
    telescope: Annotated[
        str | None, typer.Option("--telescope", "-t", help="Preset or file; default: the epoch's.")
    ] = None,
    zernike_order: Annotated[
        str,
        typer.Option(help="Highest Zernike order of the model, or 'cv' (cross-validated)."),
    ] = "6",
    motion_prior: Annotated[
        str,
        typer.Option(
            help="Motion beyond the modes: 'default', 'fit' (from this epoch), 'none', or "
            "NORMAL_MM,NORMAL_M,INPLANE_MM,INPLANE_M[,SETTING_MM] (RMS and correlation "
            "lengths)."
        ),
    ] = "default",
    prior_scale: Annotated[
        str,
        typer.Option(
            help="Factor on the motion prior's covariance: 'given' (as stated, factor 1), "
            "'reml' (estimated from this epoch's offsets with the noise held, "
            "docs/field.md), or a positive number (dimensionless)."
        ),
    ] = "given",
    free_focal: Annotated[
        bool, typer.Option("--free-focal", help="Remove the best-fit focal change too.")
    ] = False,
    structure: Annotated[
        str | None,
        typer.Option(
            help="Structure model (a dishsurf-structure/1 folder) whose load cases the solve "
            "fits, or 'none' (default: the telescope's [structure] file)."
        ),
    ] = None,
    structure_prior: Annotated[
        bool,
        typer.Option(
            "--structure-prior/--no-structure-prior",
            help="Add the structure file's stated shape uncertainty, the part of it the "
            "modes cannot hold (RMS in mm from the file's fraction of each case's RMS, "
            "over its length in m), to the motion prior (default: off).",
        ),
    ] = False,
    pose_uncertainty_deg: POSE_UNCERTAINTY_DEG = 0.2,
    centre_uncertainty_mm: CENTRE_UNCERTAINTY_MM = 10.0,
    turbulence_angle_deg: Annotated[
        float | None,
        typer.Option(
            callback=in_range(unit="deg", low=0.0, high=90.0, low_open=True),
            help="Measure the air's image jitter from the exposures' scatter (3 or more "
            "exposures per epoch) and carry it in the solve as noise correlated between "
            "a camera's sight lines over this angle, deg (3 for the simulated air, "
            "docs/field.md; default: not measured).",
        ),
    ] = None,
    reference_map: Annotated[
        Path | None,
        typer.Option(
            help="Absolute deviations at the reference epoch (CSV, mm, with an optional "
            "sigma_mm column added to the sigmas; default: a perfect surface then)."
        ),
    ] = None,
    actuators_now: Annotated[
        Path | None,
        typer.Option(
            help="Actuator positions now, relative to the reference epoch (CSV, mm; "
            "default: all at their reference positions)."
        ),
    ] = None,
    no_plot: Annotated[bool, typer.Option("--no-plot", help="Skip the figure.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace a non-empty --out folder whole (never an input)."),
    ] = False,
    accept_units: Annotated[
        bool,
        typer.Option(
            "--accept-units",
            help="Take actuator values implausible in mm (or beyond the travel) as given, "
            "with a warning.",
        ),
    ] = False,
    accept_geometry: Annotated[
        bool,
        typer.Option(
            "--accept-geometry",
            help="Read epochs taken with another camera and target geometry than the telescope's.",
        ),
    ] = False,
):
    """Measure an epoch against its reference and write the actuator strokes."""
    from dishsurf.io.atomic import check_output_folder
    from dishsurf.plot.background import FigureProcess

    structure_path = _structure_option(structure)
    inputs = [
        p for p in (reference_dir, epoch_dir, reference_map, actuators_now, structure_path) if p
    ]
    check_output_folder(out, inputs=inputs, force=force, option="--out")
    options = {
        "telescope": telescope,
        "zernike_order": _zernike_order(zernike_order),
        "motion_prior": _motion_prior(motion_prior),
        "prior_scale": _prior_scale(prior_scale),
        "free_focal": free_focal,
        "structure": structure if structure_path is None else structure_path,
        "structure_prior": structure_prior,
        "pose_uncertainty_deg": pose_uncertainty_deg,
        "centre_uncertainty_m": centre_uncertainty_mm * 1e-3,
        "turbulence_angle_rad": (
            None if turbulence_angle_deg is None else math.radians(turbulence_angle_deg)
        ),
        "reference_map": reference_map,
        "actuators_now": actuators_now,
        "as_json": as_json,
        "accept_geometry": accept_geometry,
        "accept_units": accept_units,
    }
    if no_plot:
        _measure(reference_dir, epoch_dir, out, figure=None, **options)
        return
    # Started first: it loads matplotlib on the other core while this one measures
    # (0.15-0.2 s off the command on the 2-core machine).
    with FigureProcess("dishsurf.plot.measurement:plot_measurement") as figure:
        _measure(reference_dir, epoch_dir, out, figure=figure, **options)


def _measure(
    reference_dir,
    epoch_dir,
    out,
    *,
    telescope,
    zernike_order,
    motion_prior,
    prior_scale,
    free_focal,
    structure,
    structure_prior,
    pose_uncertainty_deg,
    centre_uncertainty_m,
    turbulence_angle_rad,
    reference_map,
    actuators_now,
    figure,
    as_json,
    accept_geometry,
    accept_units,
):
    """The body of ``dishsurf measure``; ``figure``: the FigureProcess, None for none."""
    from rich.console import Console

    from dishsurf.cli.progress import CommandProgress
    from dishsurf.io.inputs import read_measurement_inputs
    from dishsurf.io.products import measurement_provenance
    from dishsurf.io.strict_json import json_text

    t0 = time.perf_counter()
    console = Console(stderr=True, soft_wrap=True)
    given = read_measurement_inputs(
        reference_dir,
        epoch_dir,
        telescope=telescope,
        reference_map=reference_map,
        actuators_now=actuators_now,
        accept_geometry=accept_geometry,
        accept_units=accept_units,
    )
    for note in given.notes:
        console.print(f"warning: {note}")
    if reference_map is None:
        console.print(
            "reference map: none given, the surface at the reference epoch is taken as perfect"
        )
    tel = given.telescope
    # A bar on a terminal only: piped or redirected, stderr holds the warnings alone.
    with CommandProgress(console, enabled=sys.stderr.isatty()) as bar:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = measure_with_progress(
                tel,
                given.reference,
                given.epoch,
                bar.update,
                zernike_order=zernike_order,
                motion_prior=motion_prior,
                prior_scale=prior_scale,
                free_focal=free_focal,
                structure=structure,
                structure_prior=structure_prior,
                pose_uncertainty_deg=pose_uncertainty_deg,
                centre_uncertainty_m=centre_uncertainty_m,
                turbulence_angle_rad=turbulence_angle_rad,
                reference_map=given.reference_map_m,
                reference_map_sigma_m=given.reference_map_sigma_m,
                actuators_now_m=given.actuators_now_m,
            )
        provenance = measurement_provenance(
            tel,
            given.reference,
            given.epoch,
            m,
            options={
                "zernike_order": zernike_order,
                "prior_scale": prior_scale,
                "free_focal": free_focal,
                "structure_prior": structure_prior,
                "pose_uncertainty_deg": pose_uncertainty_deg,
                "centre_uncertainty_m": centre_uncertainty_m,
            },
            reference_map=reference_map,
            actuators_now=actuators_now,
        )
        write_measurement(
            out,
            tel,
            m,
            provenance=provenance,
            plot=figure is not None,
            progress=bar.update,
            figure=figure,
        )
    for w in caught:
        console.print(f"warning: {w.message}")
    for note in m.notes:
        console.print(f"note: {note}")
    summary = m.summary()
    summary["timings_s"] = {**summary["timings_s"], "whole_s": time.perf_counter() - t0}
    if as_json:
        print(json_text(summary))
    else:
        _print_summary(Console(), summary, m, out, figure is not None)
    # Done, but look (exit 4, after the output): the misfit before any sigma inflation.
    look_if(misfit_reason(summary["reduced_chi2"], m.solution.dof))


def _print_summary(c, summary, m, out, plotted):
    """The human summary of a measurement, a few lines on ``c``."""
    c.print(
        f"{summary['n_targets_used']} readings used, {summary['n_targets_flagged']} flagged; "
        f"cameras failed: {', '.join(summary['cameras_failed']) or 'none'}"
    )
    c.print(
        f"normal deviation after best fit: {summary['rms_normal_targets_mm']:.4f} mm RMS at "
        f"targets, {summary['rms_normal_actuators_mm']:.4f} mm at actuators"
    )
    mp = summary["motion_prior"]
    st = summary["structure"]
    loads = (
        "no structure model"
        if st is None
        else (
            f"structure {Path(st['path']).parent.name if st['path'] else 'in memory'} "
            f"({', '.join(st['cases_used']) or 'no cases'})"
        )
    )
    c.print(
        f"model: {loads}, Zernike to order {summary['zernike_order']}; "
        + (
            "no motion prior"
            if mp is None
            else f"motion prior {mp['normal_rms_mm']:.3f} mm normal over "
            f"{mp['normal_length_m']:.1f} m, {mp['inplane_rms_mm']:.3f} mm in-surface over "
            f"{mp['inplane_length_m']:.1f} m"
        )
        + (
            ""
            if summary.get("structure_prior") is None
            else f", structure prior {summary['structure_prior']['rms_mm']:.3f} mm "
            "(its part beyond the modes)"
        )
        + f"; reduced chi-square {summary['reduced_chi2']:.2f}"
    )
    c.print(_pointing_line(summary))
    s = m.strokes.stroke_mm
    c.print(
        f"strokes: RMS {np.sqrt(np.mean(s**2)):.4f} mm, {s.min():+.3f} to {s.max():+.3f} mm; "
        f"{sum(bool(f) for f in m.strokes.flags)} actuators flagged"
    )
    c.print(_sigma_line(summary["actuator_sigma"]))
    eff = summary["efficiency_after"]
    c.print(
        "predicted after correction: half-path RMS "
        f"{summary['residual_half_path_rms_mm']:.4f} mm; efficiency "
        + ", ".join(
            f"{e:.3f} at {w:g} mm"
            for w, e in zip(eff["wavelength_mm"], eff["efficiency"], strict=True)
        )
    )
    c.print("timings: " + ", ".join(f"{k} {v:.2f}" for k, v in summary["timings_s"].items()))
    c.print(
        f"wrote {out}/targets.csv, fit.json, actuators.csv, summary.json"
        + ("" if not plotted else ", measure.png")
    )


def _sigma_line(parts):
    """What the actuators' sigma holds: the change's, and the reference map's if given."""
    head = f"actuator sigma: {parts['sigma_rms_mm']:.4f} mm RMS"
    if parts["sigma_reference_map_rms_mm"] is None:
        return head + " (the change since the reference epoch alone)"
    return (
        f"{head} (change {parts['sigma_change_rms_mm']:.4f} mm, reference map "
        f"{parts['sigma_reference_map_rms_mm']:.4f} mm, in quadrature)"
    )


def _pm(value, sigma, digits):
    """``+v +- s``; the sigma left out when unknown."""
    if sigma is None or not np.isfinite(sigma):
        return f"{value:+.{digits}f}"
    return f"{value:+.{digits}f} +- {sigma:.{digits}f}"


def _pointing_line(summary):
    """The pointing, feed and subreflector corrections with their 1-sigma."""
    xel = _pm(summary["pointing_xel_arcsec"], summary["pointing_xel_sigma_arcsec"], 2)
    el = _pm(summary["pointing_el_arcsec"], summary["pointing_el_sigma_arcsec"], 2)
    feed = ", ".join(
        _pm(v, s, 3)
        for v, s in zip(
            summary["feed_correction_mm"], summary["feed_correction_sigma_mm"], strict=True
        )
    )
    line = f"pointing offset xel {xel}, el {el} arcsec; feed correction {feed} mm (x, y, z)"
    sub = summary.get("subreflector_move_mm")
    if sub is not None:
        line += (
            "; subreflector move "
            + ", ".join(
                _pm(v, s, 3)
                for v, s in zip(sub, summary["subreflector_move_sigma_mm"], strict=True)
            )
            + " mm"
        )
    return line
