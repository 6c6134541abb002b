"""``dishsurf scan``: laser-scanner clouds against each other."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from dishsurf.cli.checks import in_range
from dishsurf.cli.errors import friendly, look_if, misfit_reason
from dishsurf.errors import InputError

__all__ = ["app", "difference_document"]

#: ``--json`` of both commands.
_AS_JSON = Annotated[
    bool, typer.Option("--json", help="Print one JSON object instead of the summary.")
]

app = typer.Typer(
    help="Laser-scanner clouds: stations registered into one frame, a scan against a "
    "reference scan."
)


def difference_document(result):
    """The JSON summary of a :class:`~dishsurf.surface.scan_difference.ScanDifference`."""
    z = result.zernike
    lo, hi = z.chi_square_range(0.99)

    def cloud(fit):
        return {
            "n_points": fit.n_points,
            "n_rejected": fit.n_rejected,
            "focal_length_m": fit.focal_length_m,
            "focal_length_sigma_mm": fit.focal_length_sigma_m * 1e3,
            "rms_normal_mm": fit.rms_normal_m * 1e3,
        }

    return {
        "format": "dishsurf-scan-difference/1",
        "cell_m": result.grid.cell_m,
        "n_cells": result.n_cells,
        "aperture_centre_m": result.aperture_centre_m.tolist(),
        "aperture_radius_m": result.aperture_radius_m,
        "azimuth_from_aperture": result.azimuth_from_aperture,
        "rms_difference_mm": float(np.sqrt(np.nanmean(result.difference_m**2)) * 1e3),
        "rms_residual_mm": float(np.sqrt(np.nanmean(z.residual_m**2)) * 1e3),
        "focal_change_mm": result.focal_change_m * 1e3,
        "focal_change_sigma_mm": result.focal_change_sigma_m * 1e3,
        "chi_square": z.chi_square,
        "dof": z.dof,
        "chi_square_99pct_range": [lo, hi],
        "zernike": [
            {"n": n, "m": m, "coefficient_mm": c * 1e3, "sigma_mm": s * 1e3}
            for (n, m), c, s in zip(z.terms, z.coefficients_m, z.sigmas_m, strict=True)
        ],
        "reference": cloud(result.reference_fit),
        "scan": cloud(result.scan_fit),
    }


def _cells_csv(result):
    centres = result.grid.centres()
    rows = ["x_m,y_m,difference_mm,sigma_mm,n_reference,n_scan,model_mm,residual_mm"]
    z = result.zernike
    for k in np.flatnonzero(np.isfinite(result.difference_m.ravel())):
        rows.append(
            f"{centres[k, 0]:.3f},{centres[k, 1]:.3f},{result.difference_m.flat[k] * 1e3:.5f},"
            f"{result.sigma_m.flat[k] * 1e3:.5f},{result.count_reference.flat[k]},"
            f"{result.count_scan.flat[k]},{z.model_m[k] * 1e3:.5f},{z.residual_m[k] * 1e3:.5f}"
        )
    return "\n".join(rows) + "\n"


def _plot(path, result):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from dishsurf.plot.save import save_figure

    g = result.grid
    extent = (g.x0_m, g.x0_m + g.nx * g.cell_m, g.y0_m, g.y0_m + g.ny * g.cell_m)
    maps = (result.difference_m, result.zernike.residual_m.reshape(g.ny, g.nx))
    scale = np.nanmax(np.abs(maps[0])) * 1e3 or 1.0
    fig = Figure(figsize=(10, 4.5))
    for k, (m, title) in enumerate(
        zip(maps, ("scan - reference", "less Zernike terms"), strict=True)
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        im = ax.imshow(
            m * 1e3, origin="lower", extent=extent, cmap="RdBu_r", vmin=-scale, vmax=scale
        )
        ax.set(title=title, xlabel="x (m)", ylabel="y (m)", aspect="equal")
        fig.colorbar(im, ax=ax, label="normal difference (mm)")
    save_figure(fig, path, dpi=100)


@app.command("diff")
@friendly
def diff_command(
    reference: Annotated[Path, typer.Argument(help="Reference scan (CSV/TXT, .npy, .ptx), m.")],
    scan: Annotated[Path, typer.Argument(help="Scan to compare with it, same formats, m.")],
    cell_m: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="m", low=0.0, low_open=True),
            help="Side of the square cells, m (default 5).",
        ),
    ] = 5.0,
    zernike_order: Annotated[
        int,
        typer.Option(
            min=0, max=12, help="Highest radial order of the Zernike terms, count (default 4)."
        ),
    ] = 4,
    probe_offset_mm: Annotated[
        float,
        typer.Option(
            help="How far both clouds' points sit in front of the surface along the normal "
            "(probe ball radius plus target thickness), mm (default 0).",
        ),
    ] = 0.0,
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of the robust fits' draws, dimensionless (default 0).")
    ] = 0,
    as_json: _AS_JSON = False,
    plot: Annotated[
        Path | None,
        typer.Option(help="Draw the difference and residual maps to this PNG (default: none)."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Write cells.csv and scan_difference.json to this folder (default: none)."
        ),
    ] = None,
):
    """Grid a scan's normal difference from a reference scan and fit Zernike terms to it."""
    from dishsurf.io.atomic import FolderWriter, check_output_file, check_output_folder
    from dishsurf.pointcloud import drop_nonfinite, read_points
    from dishsurf.surface.scan_difference import scan_difference

    if plot is not None:
        check_output_file(plot, inputs=[reference, scan], option="--plot")
    if out is not None:
        check_output_folder(out, inputs=[reference, scan], force=True, option="--out")
    clouds = []
    for path in (reference, scan):
        pts, _ = drop_nonfinite(read_points(path).points_m, refuse=False, source=str(path))
        clouds.append(pts)
    offset = probe_offset_mm * 1e-3
    result = scan_difference(
        *clouds,
        cell_m=cell_m,
        zernike_order=zernike_order,
        reference_offset_m=offset,
        scan_offset_m=offset,
        seed=seed,
    )
    doc = difference_document(result)
    if out is not None:
        from dishsurf.io.strict_json import json_text

        with FolderWriter(out, marker="scan_difference.json", option="--out") as w:
            w.write_text("cells.csv", _cells_csv(result))
            w.write_text("scan_difference.json", json_text(doc))
    if plot is not None:
        _plot(plot, result)
    if as_json:
        print(json.dumps(doc))
    else:
        print(
            f"{doc['n_cells']} cells of {cell_m:g} m: difference RMS "
            f"{doc['rms_difference_mm']:.4f} mm, {doc['rms_residual_mm']:.4f} mm less "
            f"{len(doc['zernike'])} Zernike terms; chi-square {doc['chi_square']:.1f} for "
            f"{doc['dof']} dof (99 % range {doc['chi_square_99pct_range'][0]:.1f}-"
            f"{doc['chi_square_99pct_range'][1]:.1f}); focal change "
            f"{doc['focal_change_mm']:+.3f} +- {doc['focal_change_sigma_mm']:.3f} mm"
        )
        for t in doc["zernike"]:
            print(
                f"  Z({t['n']},{t['m']:+d})  {t['coefficient_mm']:+.4f} +- {t['sigma_mm']:.4f} mm"
            )
    look_if(misfit_reason(result.zernike.reduced_chi_square, result.zernike.dof))


def _registration_text(doc, out, n_points):
    lo, hi = doc["chi_square_99pct_range"]
    lines = [
        f"wrote {out}: {n_points} points from {len(doc['stations'])} stations in station 1's "
        f"frame; {doc['n_tie_targets']} tie targets, chi-square {doc['chi_square']:.1f} for "
        f"{doc['dof']} dof (99 % range {lo:.1f}-{hi:.1f})"
    ]
    for s in doc["stations"][1:]:
        lines.append(
            f"  station {s['station'] + 1}: {s['n_targets']} targets, residual RMS "
            f"{s['rms_residual_mm']:.3f} mm; translation sigma "
            + "/".join(f"{v:.3f}" for v in s["translation_sigma_mm"])
            + " mm, rotation sigma "
            + "/".join(f"{v:.2f}" for v in s["rotation_sigma_arcsec"])
            + " arcsec"
        )
    for b in doc["blunders"]:
        both = " (seen by two stations only: either may be wrong)" if b["ambiguous"] else ""
        lines.append(
            f"  blunder: target {b['id']} from station {b['station'] + 1}, "
            f"{b['normalised_residual']:.1f} sigma, left out{both}"
        )
    return "\n".join(lines)


def _registered_fit(reg, local, merged):
    """The robust fit of a registered cloud, with the registration's share of its sigma."""
    from dishsurf.errors import FitError
    from dishsurf.surface.fit import fit_paraboloid
    from dishsurf.surface.registration_errors import registration_effect
    from dishsurf.surface.shape_judgement import judge_paraboloid

    fit = fit_paraboloid(merged, robust=True)
    judgement = judge_paraboloid(fit, merged)
    if not judgement.is_paraboloid:
        raise FitError(f"the registered cloud is not a paraboloid: {judgement.reason}")
    effect = registration_effect(reg, local, fit)
    return {
        "focal_length_m": fit.focal_length_m,
        "focal_length_sigma_mm": fit.focal_length_sigma_m * 1e3,
        "registration_focal_sigma_mm": effect.focal_length_sigma_m * 1e3,
        "rms_normal_mm": fit.rms_normal_m * 1e3,
        "n_rejected": fit.n_rejected,
    }


@app.command("register")
@friendly
def register_command(
    cloud: Annotated[
        list[Path],
        typer.Option(
            "--cloud",
            help="A station's cloud in its own frame (CSV/TXT, .npy, .ptx), m; repeat per "
            "station, the first is the common frame (required, two or more).",
        ),
    ],
    targets: Annotated[
        list[Path],
        typer.Option(
            "--targets",
            help="That station's target centres, a survey file ('# unit: m' or mm; "
            "id,x,y,z,sigma) in its frame; one per --cloud, same order (required).",
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="Registered cloud to write (CSV, header x,y,z, m; required)."
        ),
    ],
    fit: Annotated[
        bool,
        typer.Option(
            "--fit",
            help="Also fit the registered cloud robustly and give the registration's share "
            "of its focal length's sigma (default: off).",
        ),
    ] = False,
    as_json: _AS_JSON = False,
):
    """Register scanner stations into the first one's frame by common targets."""
    from dishsurf.io.atomic import atomic_path, check_output_file
    from dishsurf.io.survey import read_survey
    from dishsurf.pointcloud import read_points
    from dishsurf.pointcloud.registration import (
        MIN_COMMON_TARGETS,
        StationTargets,
        register_stations,
    )

    if len(cloud) != len(targets):
        raise InputError(
            f"{len(cloud)} --cloud and {len(targets)} --targets; expected one target file per cloud"
        )
    check_output_file(out, inputs=[*cloud, *targets], option="--out")
    stations = []
    for path in targets:
        s = read_survey(path, known_ids=None, min_points=MIN_COMMON_TARGETS)
        stations.append(StationTargets(s.ids, s.xyz_m, s.sigma_m))
    reg = register_stations(stations)
    local = [read_points(p).points_m for p in cloud]
    merged = np.vstack([reg.transform(k, pts) for k, pts in enumerate(local)])
    with atomic_path(out, option="--out") as tmp:
        np.savetxt(tmp, merged, fmt="%.6f", delimiter=",", header="x,y,z", comments="")
    doc = reg.summary()
    if fit:
        doc["fit"] = _registered_fit(reg, local, merged)
    text = _registration_text(doc, out, len(merged))
    if fit:
        f = doc["fit"]
        text += (
            f"\nrobust fit: F = {f['focal_length_m']:.6f} m +- {f['focal_length_sigma_mm']:.3f} "
            f"mm (points) +- {f['registration_focal_sigma_mm']:.3f} mm (registration), "
            f"{f['rms_normal_mm']:.3f} mm RMS, {f['n_rejected']} rejected"
        )
    print(json.dumps(doc) if as_json else text)
    look_if(misfit_reason(reg.chi_square / max(reg.dof, 1), reg.dof))
