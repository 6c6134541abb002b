"""``dishsurf calibrate``: a reference epoch and a survey -> a calibrated description."""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import sys
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from dishsurf.cli.checks import EPOCH_TELESCOPE
from dishsurf.cli.errors import friendly

__all__ = ["calibrate_command"]


def _azimuths(tel, names):
    """``--azimuth-ids``: those targets at their design azimuths."""
    from dishsurf.errors import InputError

    tt = tel.target_table
    index = {k: i for i, k in enumerate(tt.ids)}
    unknown = [k for k in names if k not in index]
    if unknown:
        raise InputError(
            f"--azimuth-ids: {', '.join(unknown[:3])} not targets of {tel.name}, expected "
            "dish target ids (e.g. the rim's)"
        )
    return {k: float(tt.azimuth_rad[index[k]]) for k in names}


@friendly
def calibrate_command(
    reference_dir: Annotated[Path, typer.Argument(help="The reference epoch's folder.")],
    survey_file: Annotated[
        Path, typer.Argument(help="The survey CSV: id,x,y,z,sigma and a '# unit:' line.")
    ],
    out: Annotated[Path, typer.Option("--out", help="The calibrated description to write (TOML).")],
    telescope: EPOCH_TELESCOPE = None,
    calibration_id: Annotated[
        str | None,
        typer.Option("--id", help="The calibration's id (default: telescope name and date)."),
    ] = None,
    date: Annotated[
        str | None,
        typer.Option(help="The survey's date, ISO 8601 (default: the epoch's, else today)."),
    ] = None,
    intrinsics: Annotated[
        bool,
        typer.Option(
            "--intrinsics/--pose-only",
            help="Also fit focal length, principal point and k1, k2 (default: pose only).",
        ),
    ] = False,
    azimuth_ids: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated targets whose design azimuths fix the rotation about the "
            "axis (default: the surveyed targets on the outermost radius)."
        ),
    ] = None,
    scale_ppm: Annotated[
        float, typer.Option(min=0.0, help="The survey instrument's scale 1-sigma, ppm.")
    ] = 10.0,
    pose_uncertainty_deg: Annotated[
        float,
        typer.Option(min=0.0, max=5.0, help="Largest camera pointing error searched, deg."),
    ] = 0.2,
    centre_uncertainty_mm: Annotated[
        float,
        typer.Option(min=0.0, help="Largest camera centre error searched, mm."),
    ] = 10.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
):
    """Calibrate the cameras against a survey: poses (and lenses), blunders named."""
    from dishsurf.errors import InputError
    from dishsurf.io.atomic import check_output_file
    from dishsurf.io.epoch import read_epoch, read_epoch_meta
    from dishsurf.io.survey import read_survey
    from dishsurf.io.telescope_toml import calibrated_dict, write_telescope
    from dishsurf.photogrammetry.survey_calibration import calibrate_from_survey
    from dishsurf.telescope import load_telescope
    from dishsurf.telescope_calibration import CameraCalibration

    check_output_file(out, inputs=[reference_dir, survey_file], option="--out")
    meta = read_epoch_meta(reference_dir)
    tel = load_telescope(telescope or meta["telescope"])
    if tel.targets is None:
        raise InputError(
            f"{tel.name} has no hub cameras and targets, expected a description with both"
        )
    ref = read_epoch(reference_dir, telescope=tel)
    survey = read_survey(survey_file, known_ids=tel.target_table.ids + tel.reference_table.ids)
    when = date or (meta.get("time_utc") or "")[:10] or _dt.date.today().isoformat()
    try:
        when = _dt.date.fromisoformat(when)
    except ValueError:
        raise InputError(f"--date {when!r}: expected an ISO 8601 date, e.g. 2026-12-17") from None
    azimuth = None
    if azimuth_ids:
        azimuth = _azimuths(tel, [k.strip() for k in azimuth_ids.split(",") if k.strip()])

    def progress(done, total):
        if not as_json:
            print(f"\rcameras {done}/{total}", end="", file=sys.stderr, flush=True)

    cal = calibrate_from_survey(
        tel,
        ref.sources,
        survey,
        azimuth=azimuth,
        intrinsics=intrinsics,
        scale_sigma=scale_ppm * 1e-6,
        pose_uncertainty_deg=pose_uncertainty_deg,
        centre_uncertainty_m=centre_uncertainty_mm * 1e-3,
        progress=progress,
    )
    if not as_json:
        print(file=sys.stderr)
    done = cal.calibrated
    if not done:
        raise InputError(
            "no camera could be calibrated: "
            + "; ".join(f"{c.id}: {c.reason}" for c in cal.cameras[:3])
            + ", expected matched surveyed points"
        )
    tt, rt = set(tel.target_table.ids), set(tel.reference_table.ids)
    bad = set(cal.blunder_ids)
    pts = {
        k: (cal.xyz_m[i].tolist(), float(cal.sigma_m[i]))
        for i, k in enumerate(cal.ids)
        if k not in bad
    }
    doc = calibrated_dict(
        tel,
        calibration_id=calibration_id or f"{tel.name}-{when.isoformat()}",
        date=when,
        survey_sha256=hashlib.sha256(Path(survey_file).read_bytes()).hexdigest(),
        cameras=[
            CameraCalibration.from_camera(
                c.fit.camera, pose_covariance=c.fit.opencv_pose_covariance()
            )
            for c in done
        ],
        targets={k: v for k, v in pts.items() if k in tt},
        references={k: v for k, v in pts.items() if k in rt},
        folder=Path(out).resolve().parent,
    )
    write_telescope(doc, out, option="--out")
    report = {
        "telescope": tel.name,
        "out": str(out),
        "datum": {
            "rms_residual_mm": cal.datum.rms_residual_m * 1e3,
            "rejected": list(cal.datum.rejected_ids),
        },
        "blunders": list(cal.blunder_ids),
        "cameras": [c.summary() for c in cal.cameras],
    }
    if as_json:
        print(json.dumps(report, indent=1))
        return
    print(
        f"datum: {cal.datum.rms_residual_m * 1e3:.3f} mm RMS off the paraboloid; "
        f"blunders: {', '.join(cal.blunder_ids) or 'none'}"
    )
    for c in cal.cameras:
        if c.fit is None:
            print(f"{c.id}: not calibrated ({c.reason})")
            continue
        s = c.fit.sigmas
        print(
            f"{c.id}: {c.n_points} points, chi2/dof {c.fit.reduced_chi2:.2f}, rotation "
            f"{np.max(s[:3]) * 1e6:.0f} urad, centre {np.max(s[3:6]) * 1e3:.2f} mm (1 sigma)"
            + (f", blunders {', '.join(c.fit.blunder_ids)}" if c.fit.blunder_ids else "")
        )
    print(f"{len(done)} of {len(cal.cameras)} cameras calibrated; written {out}")
