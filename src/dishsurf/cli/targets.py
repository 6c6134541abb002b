"""``dishsurf targets``: an epoch against its reference -> every target's displacement."""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from dishsurf.cli.checks import CENTRE_UNCERTAINTY_MM, EPOCH_TELESCOPE, POSE_UNCERTAINTY_DEG
from dishsurf.cli.errors import friendly, look_if

__all__ = ["targets_command"]


def _json_number(v, scale=1.0):
    v = float(v) * scale
    return v if np.isfinite(v) else None


def _summary(result):
    return {
        "targets": [
            {
                "id": r.id,
                "camera": r.camera,
                "du_px": _json_number(r.offset_px[0]),
                "dv_px": _json_number(r.offset_px[1]),
                "dn_mm": _json_number(r.dn_m, 1e3),
                "sigma_mm": _json_number(r.sigma_m, 1e3),
                "perp_px": _json_number(r.perp_px),
                "flags": list(r.flags),
            }
            for r in result.rows
        ],
        "cameras": [
            {
                "id": c.id,
                "ok": c.ok,
                "reason": c.reason,
                "drift_rot_arcsec": [_json_number(v) for v in c.drift_rot_arcsec],
                "drift_scale_ppm": _json_number(c.drift_scale_ppm),
                "n_references": c.n_references,
                "pose_error_deg": _json_number(c.pose_error_deg),
                "unmatched": [{"id": i, "reason": why} for i, why in c.unmatched],
                "translation_fitted": c.translation_fitted,
                "drift_translation_um": [_json_number(v) for v in c.drift_translation_um],
                # Not fitted: what a shift of the assumed bound can leave in a reading.
                "assumed_shift_um": _json_number(c.assumed_shift_m, 1e6),
                "shift_error_mm": _json_number(c.shift_error_m, 1e3),
            }
            for c in result.cameras
        ],
        "three_d": {
            k: {
                "displacement_mm": [_json_number(v, 1e3) for v in s.displacement_m],
                "dn_mm": _json_number(s.dn_m, 1e3),
                "sigma_dn_mm": _json_number(s.sigma_dn_m, 1e3),
            }
            for k, s in result.three_d.items()
        },
        # The refraction correction applied from the recorded gradients (None: none).
        "air": dict(result.weather) or None,
        "timings_s": result.timings_s,
    }


@friendly
def targets_command(
    reference_dir: Annotated[Path, typer.Argument(help="The reference epoch's folder.")],
    epoch_dir: Annotated[Path, typer.Argument(help="The epoch's folder.")],
    telescope: EPOCH_TELESCOPE = None,
    method: Annotated[
        str, typer.Option(help="exact (least squares, true normal) or paper.")
    ] = "exact",
    paper_compatible: Annotated[
        bool, typer.Option("--paper-compatible", help="Paper method with the paper's normal.")
    ] = False,
    no_drift: Annotated[
        bool, typer.Option("--no-drift", help="Do not remove camera drift.")
    ] = False,
    per_exposure: Annotated[
        bool,
        typer.Option(
            "--per-exposure",
            help="Centroid every exposure and average the good ones (slower; drops bad ones).",
        ),
    ] = False,
    pose_uncertainty_deg: POSE_UNCERTAINTY_DEG = 0.2,
    centre_uncertainty_mm: CENTRE_UNCERTAINTY_MM = 10.0,
    out: Annotated[
        Path | None, typer.Option(help="Write the readings to this CSV (default: none).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    accept_geometry: Annotated[
        bool,
        typer.Option(
            "--accept-geometry",
            help="Read epochs taken with another camera and target geometry than the telescope's.",
        ),
    ] = False,
):
    """Measure every target of an epoch against the reference epoch."""
    from dishsurf.errors import InputError
    from dishsurf.io.atomic import check_output_file
    from dishsurf.io.epoch import read_epoch, read_epoch_meta
    from dishsurf.photogrammetry.epoch import target_displacements
    from dishsurf.telescope import load_telescope

    if method not in ("exact", "paper"):
        raise InputError(f"--method must be 'exact' or 'paper', got {method!r}")
    if out is not None:
        check_output_file(out, inputs=[reference_dir, epoch_dir], option="--out")
    t0 = time.perf_counter()
    tel = load_telescope(telescope or read_epoch_meta(epoch_dir)["telescope"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reference = read_epoch(reference_dir, telescope=tel, accept_geometry=accept_geometry)
        epoch = read_epoch(epoch_dir, telescope=tel, accept_geometry=accept_geometry)
        t1 = time.perf_counter()
        result = target_displacements(
            tel,
            reference,
            epoch,
            method=method,
            paper_compatible=paper_compatible,
            drift=not no_drift,
            average_exposures=not per_exposure,
            pose_uncertainty_deg=pose_uncertainty_deg,
            centre_uncertainty_m=centre_uncertainty_mm * 1e-3,
        )
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    timings = {"read_s": t1 - t0, **result.timings_s, "total_s": time.perf_counter() - t0}
    if out is not None:
        from dishsurf.io.products import write_targets_csv

        write_targets_csv(out, result, option="--out")
    if as_json:
        data = _summary(result)
        data["timings_s"] = timings
        print(json.dumps(data))
    else:
        _print(result, timings)
    # Done, but look (exit 4): nothing measured.
    if not any(r.ok for r in result.rows):
        failed = [c for c in result.cameras if not c.ok]
        first = f" (first: {failed[0].reason})" if failed else ""
        look_if(
            f"nothing measured: no usable reading, {len(failed)} of {len(result.cameras)} "
            f"cameras failed{first}"
        )


def _print(result, timings):
    console = Console()
    good = [r for r in result.rows if r.ok]
    flagged = [r for r in result.rows if not r.ok]
    dn = np.array([r.dn_m for r in good]) * 1e3
    failed = [c for c in result.cameras if not c.ok]
    console.print(
        f"{len(result.rows)} readings of {len(result.by_target())} targets by "
        f"{len(result.cameras) - len(failed)} cameras; {len(flagged)} flagged; "
        f"{len(failed)} cameras failed"
    )
    if dn.size:
        sig = np.array([r.sigma_m for r in good]) * 1e3
        console.print(
            f"normal displacement: RMS {np.sqrt(np.mean(dn**2)):.4f} mm, range "
            f"{dn.min():+.4f} to {dn.max():+.4f} mm; median sigma {np.median(sig):.4f} mm"
        )
    for c in failed:
        console.print(f"camera {c.id} failed: {c.reason}")
    w = result.weather
    if "refraction_offset_rms_px" in w:
        console.print(
            "refraction corrected from the recorded temperature gradients: offsets moved by "
            f"{w['refraction_offset_rms_px']:.3g} px RMS, "
            f"{w['refraction_sigma_rms_px']:.3g} px RMS added to their sigmas"
        )
    for c in result.cameras:
        if c.unmatched:
            lost = ", ".join(f"{i} ({why.lower()})" for i, why in c.unmatched)
            console.print(f"camera {c.id}: not found in the reference epoch: {lost}")
    if flagged:
        t = Table(title="flagged readings (not used)")
        for col in ("target", "camera", "dn (mm)", "perp (px)", "flags"):
            t.add_column(col)
        for r in flagged[:40]:
            t.add_row(
                r.id, r.camera, f"{r.dn_m * 1e3:+.4f}", f"{r.perp_px:+.3f}", ", ".join(r.flags)
            )
        console.print(t)
    console.print("timings: " + ", ".join(f"{k} {v:.3f}" for k, v in timings.items()))
