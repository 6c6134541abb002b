"""``dishsurf design``: the measurement-system design tools of seeds/000."""

from __future__ import annotations

import json
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from dishsurf.cli.checks import ELEVATION_DEG, in_range
from dishsurf.cli.errors import friendly, look_if
from dishsurf.design import paper
from dishsurf.design.coverage import coverage as coverage_of
from dishsurf.design.observability import observability
from dishsurf.design.tables import design_tables
from dishsurf.surface.metrics import ruze_efficiency
from dishsurf.telescope import load_telescope

__all__ = ["app"]

app = typer.Typer(
    help="Design tools: sensitivity tables, coverage, target count, Ruze.", no_args_is_help=True
)

TelescopeOpt = Annotated[str, typer.Option("--telescope", "-t", help="Preset name or TOML file.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]


_POSITIVE_MM = in_range(unit="mm", low=0.0, low_open=True)


def _wide_console():
    return Console(width=max(Console().width, 130))


@app.command("tables")
@friendly
def tables(
    telescope: TelescopeOpt = "qtt-paper",
    paper_compatible: Annotated[
        bool,
        typer.Option("--paper-compatible", help="The paper's normal (slope x/8F) and f_min rule."),
    ] = False,
    dl_mm: Annotated[
        float,
        typer.Option(callback=_POSITIVE_MM, help="Camera accuracy dL for Table 1, mm."),
    ] = 0.05,
    ds_mm: Annotated[
        float,
        typer.Option(callback=_POSITIVE_MM, help="Normal accuracy dS for Table 2, mm."),
    ] = 0.05,
    as_json: JsonOpt = False,
):
    """Tables 1-3 of seeds/000: normal sensitivity, camera accuracy, focal lengths."""
    tel = load_telescope(telescope)
    rows, cams = design_tables(tel, paper_compatible=paper_compatible)
    if as_json:
        print(
            json.dumps(
                {
                    "telescope": tel.name,
                    "paper_compatible": paper_compatible,
                    "targets": [
                        {
                            "id": r.id,
                            "radius_m": r.radius_m,
                            "camera": r.camera,
                            "alpha_deg": np.degrees(r.alpha_rad),
                            "beta_deg": np.degrees(r.beta_rad),
                            "depth_m": r.depth_m,
                            "off_plane_deg": np.degrees(r.off_plane_rad),
                            "dS_per_dL": r.ds_per_dl,
                            "dS_per_dL_eq13": r.ds_per_dl_eq13,
                        }
                        for r in rows
                    ],
                    "cameras": [
                        {
                            "id": c.id,
                            "f_mm": c.focal_length_m * 1e3,
                            "f_min_mm": c.min_focal_length_m * 1e3,
                            "dL_nearest_mm": c.dl_nearest_m * 1e3,
                            "dL_farthest_mm": c.dl_farthest_m * 1e3,
                        }
                        for c in cams
                    ],
                }
            )
        )
        return
    console = _wide_console()
    plane = [r for r in rows if r.in_plane and r.camera.startswith("U01")]
    show_paper = paper_compatible and tel.name == "qtt-paper"
    normal = "the paper's normal (slope x/8F)" if paper_compatible else "the true normal"
    t1 = Table(
        title=f"Table 1: normal motion read as dL = {dl_mm} mm, targets in unit 1's plane, {normal}"
    )
    for col in (
        "target",
        "r (m)",
        "camera",
        "alpha (deg)",
        "beta (deg)",
        "Z_c (m)",
        "dS eq.13 (mm)",
        "dS exact (mm)",
    ) + (("paper alpha", "paper dS"),)[0] * show_paper:
        t1.add_column(col, justify="right")
    for r in plane:
        extra = ()
        key = f"T{r.id.split('T')[-1].lstrip('0')}"
        if show_paper and key in paper.TABLE_1:
            extra = (f"{paper.TABLE_1[key][1]:.3f}", f"{paper.TABLE_1[key][2]:.5f}")
        t1.add_row(
            r.id,
            f"{r.radius_m:.3f}",
            r.camera,
            f"{np.degrees(r.alpha_rad):.3f}",
            f"{np.degrees(r.beta_rad):.3f}",
            f"{r.depth_m:.3f}",
            f"{dl_mm * r.ds_per_dl_eq13:.5f}",
            f"{dl_mm * r.ds_per_dl:.5f}",
            *extra,
        )
    console.print(t1)
    off = [r for r in rows if not r.in_plane]
    if off:
        gap = np.array([r.ds_per_dl_eq13 / r.ds_per_dl - 1 for r in off])
        worst = off[int(np.argmax(np.abs(gap)))]
        console.print(
            f"Off the cameras' planes ({len(off)} target-camera pairs), eq. 13 differs from exact "
            f"projection by up to {gap[np.argmax(np.abs(gap))] * 100:+.1f} % ({worst.id} from "
            f"{worst.camera}, {np.degrees(worst.off_plane_rad):+.2f} deg off the plane); "
            "--json lists every pair."
        )
    t2 = Table(title=f"Table 2: camera accuracy dL needed for dS = {ds_mm} mm")
    for col in ("target", "camera", "dL eq.13 (mm)", "dL exact (mm)") + ("paper dL",) * show_paper:
        t2.add_column(col, justify="right")
    for r in plane:
        key = f"T{r.id.split('T')[-1].lstrip('0')}"
        extra = (f"{paper.TABLE_2[key]:.4f}",) if show_paper and key in paper.TABLE_2 else ()
        t2.add_row(
            r.id, r.camera, f"{ds_mm / r.ds_per_dl_eq13:.4f}", f"{ds_mm / r.ds_per_dl:.4f}", *extra
        )
    console.print(t2)
    t3 = Table(
        title="Table 3: lenses (dL = Z_c dl / f at the nearest and farthest target in the plane)"
    )
    for col in (
        "camera",
        "radii (m)",
        "f (mm)",
        "f_min eq.14 (mm)",
        "dL farthest (mm)",
        "dL nearest (mm)",
    ) + ("paper f_min", "paper farthest", "paper nearest") * show_paper:
        t3.add_column(col, justify="right")
    for c in cams:
        if not c.id.startswith("U01"):
            continue
        extra = ()
        if show_paper and c.id[3:] in paper.TABLE_3:
            p = paper.TABLE_3[c.id[3:]]
            extra = (f"{p[5]:.1f}", f"{p[3]:.4f}", f"{p[4]:.4f}")
        t3.add_row(
            c.id,
            f"{c.radius_range_m[0]:g}-{c.radius_range_m[1]:g}",
            f"{c.focal_length_m * 1e3:g}",
            f"{c.min_focal_length_m * 1e3:.1f}",
            f"{c.dl_farthest_m * 1e3:.4f}",
            f"{c.dl_nearest_m * 1e3:.4f}",
            *extra,
        )
    console.print(t3)


@app.command("coverage")
@friendly
def coverage(
    telescope: TelescopeOpt = "qtt",
    plot: Annotated[
        str | None,
        typer.Option(help="Draw footprints and targets to this image (default: no figure)."),
    ] = None,
    strict: Annotated[
        bool,
        typer.Option("--strict", help="Exit 4 (done, but look) when the design fails a check."),
    ] = False,
    inplane_prior_mm: Annotated[
        float | None,
        typer.Option(
            callback=in_range(unit="mm", low=0.0),
            help="RMS of the in-surface motion between epochs the prior allows (its "
            "magnitude: each of radial and azimuthal gets it / sqrt 2), mm; 0 holds it "
            "at zero (default: the telescope's [motion_prior] inplane_rms_mm).",
        ),
    ] = None,
    as_json: JsonOpt = False,
):
    """Where every target lands, at what incidence, the per-epoch error that buys, and
    how much of it survives in-surface motion (one view cannot tell it from normal)."""
    tel = load_telescope(telescope)
    cov = coverage_of(tel)
    tt = tel.target_table
    m = tel.measurement
    checks = _checks(tel, cov)
    prior_m = None if inplane_prior_mm is None else inplane_prior_mm * 1e-3 / np.sqrt(2.0)
    obs = observability(tel, cov=cov, inplane_prior_rms_m=prior_m)
    if plot is not None:
        from dishsurf.plot.coverage import plot_coverage

        plot_coverage(plot, tel, cov, obs=obs)
    if as_json:
        print(
            json.dumps(
                {
                    "telescope": tel.name,
                    "cameras": [
                        {
                            "id": c.id,
                            "n_targets": len(c.targets),
                            "n_on_sensor": int(c.on_sensor.sum()),
                            "fov_deg": np.degrees(c.fov_rad).tolist(),
                            "fov_needed_deg": np.degrees(c.fov_needed_rad).tolist(),
                            "off_sensor": [tt.ids[i] for i in c.targets[~c.on_sensor]],
                            "max_incidence_deg": float(np.degrees(c.incidence_rad.max()))
                            if len(c.targets)
                            else None,
                            "min_spacing_px": float(c.spacing_px.min())
                            if c.spacing_px.size
                            else None,
                            "max_image_px": float(c.image_major_px.max())
                            if len(c.targets)
                            else None,
                            "worst_sigma_normal_mm": float(c.sigma_normal_m.max() * 1e3)
                            if len(c.targets)
                            else None,
                            **_camera_observability(c, obs),
                        }
                        for c in cov.cameras
                    ],
                    "n_targets": len(tt),
                    "n_unseen": len(cov.unseen),
                    "unseen": [tt.ids[i] for i in cov.unseen],
                    "n_seen_by_two_or_more": int(np.count_nonzero(cov.n_valid_cameras >= 2)),
                    "predicted_rms_normal_mm": _finite_or_none(cov.predicted_rms_normal_m * 1e3),
                    "predicted_rms_seen_mm": _finite_or_none(cov.predicted_rms_seen_m * 1e3),
                    "budget_rms_normal_mm": m.normal_rms_budget_mm,
                    "epoch_time_s": cov.epoch_time_s,
                    "checks": {k: v for k, (v, _) in checks.items()},
                    "observability": _observability_json(tel, obs),
                }
            )
        )
    else:
        _print_coverage(tel, cov, checks, obs)
    failed = [f"{name.replace('_', ' ')} ({text})" for name, (ok, text) in checks.items() if not ok]
    if strict and failed:
        look_if(f"the design fails {len(failed)} of {len(checks)} checks: " + "; ".join(failed))


def _finite_or_none(v):
    return float(v) if np.isfinite(v) else None


def _mm_or_none(v):
    """A sigma in mm for JSON: None when no view pair determines it (inf)."""
    return _finite_or_none(v * 1e3)


def _camera_observability(c, obs):
    """Worst free and prior normal sigma and largest parallax over a camera's valid targets."""
    seen = c.targets[c.valid]
    if not seen.size:
        return {"worst_sigma_normal_free_mm": None, "worst_sigma_normal_prior_mm": None}
    return {
        "worst_sigma_normal_free_mm": _mm_or_none(obs.sigma_normal_free_m[seen].max()),
        "worst_sigma_normal_prior_mm": _mm_or_none(obs.sigma_normal_prior_m[seen].max()),
        "max_parallax_deg": float(np.degrees(obs.parallax_rad[seen].max())),
    }


def _observability_json(tel, obs):
    tt = tel.target_table
    radius = np.hypot(tt.xyz_m[:, 0], tt.xyz_m[:, 1])
    return {
        "inplane_prior_rms_per_component_mm": obs.inplane_prior_rms_m * 1e3,
        "goal_sigma_normal_mm": obs.goal_m * 1e3,
        "rms_normal_free_mm": _mm_or_none(obs.rms_normal_free_m),
        "rms_normal_prior_mm": _mm_or_none(obs.rms_normal_prior_m),
        "rms_normal_fixed_mm": _mm_or_none(obs.rms_normal_fixed_m),
        "fraction_with_parallax": obs.fraction_with_parallax,
        "fraction_free_within_goal": obs.fraction_free_within_goal,
        "targets": [
            {
                "id": tt.ids[k],
                "radius_m": float(radius[k]),
                "n_views": int(obs.n_views[k]),
                "parallax_deg": float(np.degrees(obs.parallax_rad[k])),
                "sigma_normal_free_mm": _mm_or_none(obs.sigma_normal_free_m[k]),
                "sigma_normal_prior_mm": _mm_or_none(obs.sigma_normal_prior_m[k]),
                "sigma_normal_fixed_mm": _mm_or_none(obs.sigma_normal_fixed_m[k]),
                "sigma_radial_free_mm": _mm_or_none(obs.sigma_radial_free_m[k]),
                "sigma_azimuthal_free_mm": _mm_or_none(obs.sigma_azimuthal_free_m[k]),
            }
            for k in range(len(tt))
        ],
    }


def _mm_text(v):
    return f"{v * 1e3:.4f}" if np.isfinite(v) else "inf"


def _checks(tel, cov):
    """The feasibility checks of a design, each (passed, explanation)."""
    m = tel.measurement
    max_inc = max(
        (
            float(np.degrees(c.incidence_rad[c.on_sensor].max()))
            for c in cov.cameras
            if c.on_sensor.any()
        ),
        default=0.0,
    )
    off = sum(int((~c.on_sensor).sum()) for c in cov.cameras)
    rms = cov.predicted_rms_normal_m * 1e3
    return {
        "every_target_on_a_sensor": (
            off == 0 and len(cov.unseen) == 0,
            f"{off} assigned targets off their sensor or in its "
            f"{m.edge_margin_px:g} px margin; {len(cov.unseen)} seen by no camera",
        ),
        "incidence_within_max": (
            max_inc <= m.max_incidence_deg,
            f"largest incidence {max_inc:.1f} deg (max {m.max_incidence_deg:g})",
        ),
        "predicted_rms_within_budget": (
            bool(rms <= m.normal_rms_budget_mm),
            f"predicted per-epoch normal error {rms:.4f} mm RMS "
            f"(budget {m.normal_rms_budget_mm:g} mm)",
        ),
        "epoch_within_time": (
            cov.epoch_time_s <= m.epoch_budget_s,
            f"exposures take {cov.epoch_time_s:g} s (budget {m.epoch_budget_s:g} s)",
        ),
    }


def _print_coverage(tel, cov, checks, obs):
    # Wider than the other tables: thirteen columns.
    console = Console(width=max(Console().width, 175))
    tt = tel.target_table
    t = Table(title=f"{tel.name}: coverage, unit 1 (every unit is the same)")
    for col in (
        "camera",
        "targets",
        "on sensor",
        "FOV needed (deg)",
        "FOV (deg)",
        "max incidence (deg)",
        "image (px)",
        "min spacing (px)",
        "sigma worst (mm)",
        "prior (mm)",
        "free (mm)",
        "parallax (deg)",
        "off sensor",
    ):
        t.add_column(col, justify="right")
    for c in cov.cameras:
        if not c.id.startswith("U01") or not len(c.targets):
            continue
        off = [tt.ids[i] for i in c.targets[~c.on_sensor]]
        t.add_row(
            c.id,
            str(len(c.targets)),
            str(int(c.on_sensor.sum())),
            "{:.1f} x {:.1f}".format(*np.degrees(c.fov_needed_rad)),
            "{:.1f} x {:.1f}".format(*np.degrees(c.fov_rad)),
            f"{np.degrees(c.incidence_rad.max()):.1f}",
            f"{c.image_major_px.min():.0f}-{c.image_major_px.max():.0f}",
            f"{c.spacing_px.min():.0f}" if c.spacing_px.size else "-",
            f"{c.sigma_normal_m.max() * 1e3:.4f}",
            *_observability_cells(c, obs),
            " ".join(off[:6]) + (" ..." if len(off) > 6 else ""),
        )
    console.print(t)
    n2 = int(np.count_nonzero(cov.n_valid_cameras >= 2))
    console.print(
        f"targets: {len(tt)}; seen validly by no camera {len(cov.unseen)}, by two or more {n2}"
    )
    console.print(
        f"predicted per-epoch normal error: {cov.predicted_rms_normal_m * 1e3:.4f} mm RMS over all "
        f"targets ({cov.predicted_rms_seen_m * 1e3:.4f} mm over those seen)"
    )
    console.print(
        f"with in-surface motion: {_mm_text(obs.rms_normal_prior_m)} mm RMS under a prior of "
        f"{obs.inplane_prior_rms_m * 1e3:.4f} mm RMS per in-surface component ('prior', worst "
        f"per camera), {_mm_text(obs.rms_normal_free_m)} mm with it free ('free')"
    )
    console.print(
        f"parallax: {obs.fraction_with_parallax * 100:.0f} % of targets seen from two "
        f"directions; {obs.fraction_free_within_goal * 100:.0f} % within "
        f"{obs.goal_m * 1e3:g} mm with in-surface motion free"
    )
    for name, (ok, text) in checks.items():
        console.print(f"{'PASS' if ok else 'FAIL'}  {name.replace('_', ' ')}: {text}")


def _observability_cells(c, obs):
    """Worst prior and free normal sigma, largest parallax, over a camera's valid targets."""
    seen = c.targets[c.valid]
    if not seen.size:
        return ("-", "-", "-")
    return (
        _mm_text(obs.sigma_normal_prior_m[seen].max()),
        _mm_text(obs.sigma_normal_free_m[seen].max()),
        f"{np.degrees(obs.parallax_rad[seen].max()):.1f}",
    )


@app.command("ruze")
@friendly
def ruze(
    wavelength_mm: Annotated[
        list[float] | None,
        typer.Option(
            callback=_POSITIVE_MM,
            help="Wavelength, mm; repeat for more (default: 3, 7 and 13 mm).",
        ),
    ] = None,
    efficiency: Annotated[
        float,
        typer.Option(
            callback=in_range(
                unit="dimensionless", low=0.0, high=1.0, low_open=True, high_open=True
            ),
            help="Aperture efficiency the surface must keep, dimensionless (between 0 and 1).",
        ),
    ] = 0.5,
    as_json: JsonOpt = False,
):
    """Ruze's law (seeds/000 eq. 1): efficiency at lambda/20, /16, /10 and the RMS needed."""
    from dishsurf.errors import InputError

    waves = wavelength_mm or [3.0, 7.0, 13.0]
    if not 0 < efficiency < 1:
        raise InputError(f"--efficiency must be between 0 and 1, got {efficiency}")
    if any(w <= 0 for w in waves):
        raise InputError("--wavelength-mm values must be positive")
    fractions = (20, 16, 15, 10)
    table = {f"lambda/{k}": float(ruze_efficiency(1.0 / k, 1.0)) for k in fractions}
    needed = [w * np.sqrt(-np.log(efficiency)) / (4 * np.pi) for w in waves]
    if as_json:
        print(
            json.dumps(
                {
                    "efficiency_at_fraction": table,
                    "efficiency": efficiency,
                    "wavelength_mm": waves,
                    "rms_needed_mm": needed,
                }
            )
        )
        return
    console = Console()
    for k, v in table.items():
        console.print(f"RMS = {k:10s} -> efficiency {v * 100:.1f} %")
    for w, s in zip(waves, needed, strict=True):
        console.print(
            f"{efficiency * 100:g} % at {w:g} mm needs a half-path RMS of {s:.4f} mm "
            f"(lambda/{w / s:.1f})"
        )


@app.command("target-count")
@friendly
def target_count(
    telescope: TelescopeOpt = "qtt-paper",
    trials: Annotated[
        int, typer.Option(min=1, help="Monte Carlo trials per target count, count.")
    ] = 1000,
    noise_mm: Annotated[
        float,
        typer.Option(callback=_POSITIVE_MM, help="Normal noise of each target, 1 sigma, mm."),
    ] = 0.05,
    method: Annotated[str, typer.Option(help="zpoly (the paper's six terms) or rigid.")] = "zpoly",
    per_unit: Annotated[bool, typer.Option("--per-unit", help="A separate fit per unit.")] = False,
    counts: Annotated[
        list[int] | None,
        typer.Option(
            "--count",
            min=1,
            help="Target count to try, count; repeat for more (default: 32, 48, ... 960).",
        ),
    ] = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the noise, dimensionless.")] = 0,
    plot: Annotated[
        str | None, typer.Option(help="Draw RMS against count to this image (default: no figure).")
    ] = None,
    as_json: JsonOpt = False,
):
    """Fig. 3 of seeds/000: fitted-surface error at the panel corners against target count."""
    from dishsurf.design.target_count import DEFAULT_COUNTS, check_ring_layout, target_count_study

    tel = load_telescope(telescope)
    check_ring_layout(tel.layout)  # before tel.units, which a table layout may lack

    def study_of(method, per_unit):
        return target_count_study(
            tel.layout,
            tel.focal_length_m,
            counts=tuple(counts or DEFAULT_COUNTS),
            trials=trials,
            noise_m=noise_mm * 1e-3,
            method=method,
            per_unit=per_unit,
            n_units=tel.units.count,
            unit_offset_rad=np.radians(tel.units.azimuth_offset_deg),
            rng=np.random.default_rng(seed),
        )

    study = study_of(method, per_unit)
    if plot is not None:
        from dishsurf.plot.target_count import plot_target_count

        # The other variants beside the asked one, so the figure answers the question.
        variants = (("zpoly", False), ("zpoly", True), ("rigid", False))
        others = [study_of(m, p) for m, p in variants if (m, p) != (method, per_unit)]
        plot_target_count(plot, [study, *others])
    mm = [_finite_or_none(v * 1e3) for v in study.rms_corners_m]
    if as_json:
        print(
            json.dumps(
                {
                    "telescope": tel.name,
                    "method": method,
                    "per_unit": per_unit,
                    "trials": trials,
                    "noise_mm": noise_mm,
                    "counts": list(study.counts),
                    "rms_corners_mm": mm,
                    "rms_actuators_mm": [_finite_or_none(v * 1e3) for v in study.rms_actuators_m],
                    "rms_corners_axial_mm": [
                        _finite_or_none(v * 1e3) for v in study.rms_corners_axial_m
                    ],
                }
            )
        )
        return
    console = Console()
    t = Table(title=f"{tel.name}: {study.label}, {trials} trials, {noise_mm} mm normal noise")
    for col in (
        "targets",
        "RMS at panel corners (mm)",
        "5-95 % of trials (mm)",
        "RMS at actuators (mm)",
        "corners along z (mm)",
    ):
        t.add_column(col, justify="right")
    for k, n in enumerate(study.counts):
        lo, hi = study.band_corners_m[k] * 1e3
        t.add_row(
            str(n),
            _fmt(study.rms_corners_m[k] * 1e3),
            f"{_fmt(lo)}-{_fmt(hi)}",
            _fmt(study.rms_actuators_m[k] * 1e3),
            _fmt(study.rms_corners_axial_m[k] * 1e3),
        )
    console.print(t)
    console.print(
        "The paper (seeds/000 Fig. 3) claims the error falls below 0.1 mm above 320 targets."
    )


def _fmt(v):
    return f"{v:.4f}" if np.isfinite(v) else "n/a"


def _csv_ints(text, option):
    from dishsurf.errors import InputError

    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(
            f"{option} must be whole numbers separated by commas, got {text!r}"
        ) from None


def _stderr_progress():
    """A rich progress bar on stderr, shown only on a terminal (nothing in pipes or tests)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    err = Console(stderr=True)
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=err,
        disable=not err.is_terminal,
        transient=True,
    )


@app.command("pipeline-count")
@friendly
def pipeline_count(
    telescope: TelescopeOpt = "qtt",
    counts: Annotated[
        str | None,
        typer.Option(
            help="Target counts, comma-separated, count (default: 1/16, 1/8, ... all of them)."
        ),
    ] = None,
    rule: Annotated[
        str, typer.Option(help="How a count is spread: rings, lines, or rings,lines.")
    ] = "rings",
    trials: Annotated[int, typer.Option(help="Target subsets per count and draw, count.")] = 3,
    draws: Annotated[int, typer.Option(help="Simulated truths (epoch pairs), count.")] = 1,
    exposures: Annotated[int, typer.Option(help="Exposures per camera and epoch, count.")] = 4,
    elevation_deg: Annotated[
        float,
        typer.Option(
            callback=ELEVATION_DEG,
            help="Elevation of the deformed epoch, deg (0-90): gravity is simulated there, "
            "against the reference at the rigging elevation.",
        ),
    ] = 20.0,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulation, dimensionless.")] = 0,
    plot: Annotated[
        str | None,
        typer.Option(help="Draw error against count to this image (default: no figure)."),
    ] = None,
    as_json: JsonOpt = False,
):
    """Error at the actuators against target count, through the whole pipeline (Fig. 3)."""
    from dishsurf.design.pipeline_count import (
        check_counts,
        design_level_study,
        pipeline_count_study,
        simulate_draws,
    )
    from dishsurf.validate import positive_int

    tel = load_telescope(telescope)
    from dishsurf.errors import InputError

    rules = tuple(r.strip() for r in rule.split(","))
    if not rules or any(r not in ("rings", "lines") for r in rules):
        raise InputError(f"--rule {rule!r}: expected rings, lines or rings,lines")
    # Every check before the simulation, which takes seconds per draw.
    asked = None if counts is None else _csv_ints(counts, "--counts")
    try:
        asked = {r: check_counts(tel, asked, rule=r) for r in rules}
    except InputError as exc:
        raise InputError(f"--counts {counts}: {exc}") from None
    trials = positive_int(trials, "--trials")
    draws = positive_int(draws, "--draws")
    exposures = positive_int(exposures, "--exposures")
    runs = sum(len(c) for c in asked.values()) * draws * trials
    with _stderr_progress() as bar:
        task = bar.add_task(f"simulating {draws} epoch pair(s)", total=draws)
        made = simulate_draws(
            tel,
            draws=draws,
            exposures=exposures,
            elevation_deg=elevation_deg,
            seed=seed,
            progress=lambda done, total: bar.update(task, completed=done),
        )
        task = bar.add_task("measuring subsets", total=runs)
        studies = []
        for r in rules:
            offset = bar.tasks[-1].completed
            studies.append(
                pipeline_count_study(
                    tel,
                    counts=asked[r],
                    trials=trials,
                    draws=made,
                    rule=r,
                    exposures=exposures,
                    elevation_deg=elevation_deg,
                    seed=seed,
                    progress=lambda done, total, o=offset: bar.update(task, completed=o + done),
                )
            )
    design = design_level_study(tel, studies[0])
    if plot is not None:
        from dishsurf.plot.pipeline_count import plot_pipeline_count

        plot_pipeline_count(plot, studies, design=design)
    if as_json:
        print(
            json.dumps(
                {
                    "telescope": tel.name,
                    "studies": [s.to_json() for s in studies],
                    "design_level": None
                    if design is None
                    else {
                        "counts": list(design.counts),
                        "noise_mm": design.noise_m * 1e3,
                        "method": design.method,
                        "trials": design.trials,
                        "rms_actuators_mm": [
                            _finite_or_none(v * 1e3) for v in design.rms_actuators_m
                        ],
                    },
                }
            )
        )
        return
    _print_pipeline_count(studies, design)


def _print_pipeline_count(studies, design):
    console = _wide_console()
    for s in studies:
        t = Table(
            title=f"{s.telescope}: error at the actuators, rule {s.rule!r}, {s.exposures} "
            f"exposures, {s.draws} draw(s) x {s.trials} subset(s), median (min-max) in mm"
        )
        for col in (
            "targets",
            f"all {s.n_inside + s.n_outside}",
            "min-max",
            f"inside ({s.n_inside})",
            f"outside ({s.n_outside})",
            "sigma RMS",
            "sigma median",
            "cameras",
            "degenerate/failed",
        ):
            t.add_column(col, justify="right")
        med = {f: s.median(f) for f in ("error_m", "error_inside_m", "error_outside_m")}
        sig, sig_med, spread = s.median("sigma_rms_m"), s.median("sigma_median_m"), s.spread()
        for k, n in enumerate(s.counts):
            t.add_row(
                str(n),
                _fmt(med["error_m"][k] * 1e3),
                f"{_fmt(spread[k, 0] * 1e3)}-{_fmt(spread[k, 1] * 1e3)}",
                _fmt(med["error_inside_m"][k] * 1e3),
                f"{_fmt(med['error_outside_m'][k] * 1e3)}",
                _fmt(sig[k] * 1e3),
                _fmt(sig_med[k] * 1e3),
                f"{s.n_cameras[k].min()}-{s.n_cameras[k].max()}",
                f"{int(s.degenerate[k].sum())}/{int(s.failed[k].sum())}",
            )
        console.print(t)
    s = studies[0]
    console.print(
        "truth after the best-fit paraboloid: "
        + ", ".join(f"{v * 1e3:.4f}" for v in s.truth_rms_m)
        + f" mm RMS at the actuators; per-reading normal sigma {s.reading_sigma_rms_m * 1e3:.4f} "
        "mm RMS"
    )
    if s.outside_rms_m is not None and len(s.outside_rms_m):
        console.print(
            "truth outside the model: "
            + ", ".join(
                f"{v * 1e3:.4f} mm ({100 * fr:.1f} %)"
                for v, fr in zip(s.outside_rms_m, s.outside_fraction, strict=True)
            )
            + " RMS at the actuators (share of the truth after the best fit), beside the "
            "errors above"
        )
    if design is not None:
        console.print(
            "design level (zpoly, that noise only): "
            + ", ".join(
                f"{n} -> {_fmt(v * 1e3)}"
                for n, v in zip(design.counts, design.rms_actuators_m, strict=True)
            )
            + " mm"
        )
    console.print("goal: 0.03 mm RMS at the actuators")
