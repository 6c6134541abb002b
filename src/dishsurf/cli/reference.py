"""``dishsurf reference``: reference epochs; ``renew`` ties a new one to the old."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Annotated

import typer

from dishsurf.cli.checks import (
    CENTRE_UNCERTAINTY_MM,
    EPOCH_TELESCOPE,
    POSE_UNCERTAINTY_DEG,
    in_range,
)
from dishsurf.cli.errors import friendly
from dishsurf.cli.measure import _zernike_order
from dishsurf.errors import InputError

__all__ = ["app", "renew_command"]

app = typer.Typer(help="Reference epochs: renew one, the absolute state carried.")


def _check_map_epoch(path, meta, old):
    """Refuse a map that names another epoch than the old reference (a renewed map)."""
    named, actual = meta.get("reference_content_id"), old.meta.get("content_id")
    if named and actual and named != actual:
        raise InputError(
            f"{path}: the map describes epoch {named[:12]}, the old reference is "
            f"{actual[:12]}; expected the map of the old reference epoch"
        )


@app.command("renew")
@friendly
def renew_command(
    old_reference: Annotated[Path, typer.Argument(help="The old reference epoch's folder.")],
    new_reference: Annotated[Path, typer.Argument(help="The new reference epoch's folder.")],
    out: Annotated[
        Path,
        typer.Option(help="The new reference map to write (CSV; its lineage beside it)."),
    ],
    telescope: EPOCH_TELESCOPE = None,
    reference_map: Annotated[
        Path | None,
        typer.Option(
            help="Absolute deviations at the old reference epoch (CSV, mm, with sigma_mm "
            "when known; default: a perfect surface then, known exactly)."
        ),
    ] = None,
    replaced_target: Annotated[
        list[str] | None,
        typer.Option(
            help="A target replaced or cleaned between the two epochs; repeat for more "
            "(default: none given; others are detected)."
        ),
    ] = None,
    serviced_camera: Annotated[
        list[str] | None,
        typer.Option(
            help="A camera serviced between the two epochs; repeat for more (default: "
            "none given; others are detected)."
        ),
    ] = None,
    max_elevation_difference_deg: Annotated[
        float,
        typer.Option(
            callback=in_range(unit="deg", low=0.0, high=90.0),
            help="Largest elevation difference of the two epochs accepted for a tie, deg.",
        ),
    ] = 1.0,
    zernike_order: Annotated[
        str,
        typer.Option(
            help="Highest Zernike order of the tie's solve, or 'cv' (cross-validated); "
            "as the later measurements take it."
        ),
    ] = "6",
    pose_uncertainty_deg: POSE_UNCERTAINTY_DEG = 0.2,
    centre_uncertainty_mm: CENTRE_UNCERTAINTY_MM = 10.0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the lineage record.")] = False,
):
    """Tie a new reference epoch to the old one and write its absolute reference map."""
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.io.actuator_maps import read_actuator_values
    from dishsurf.io.atomic import check_output_file
    from dishsurf.io.epoch import read_epoch, read_epoch_meta
    from dishsurf.io.products import file_record
    from dishsurf.io.reference_map import (
        lineage_path,
        read_map_sigma,
        renewal_record,
        write_lineage,
        write_reference_map,
    )
    from dishsurf.io.strict_json import json_text
    from dishsurf.photogrammetry.epoch import check_pair, target_displacements
    from dishsurf.renewal import check_changed, check_tie, renew_reference
    from dishsurf.telescope import load_telescope

    inputs = [p for p in (old_reference, new_reference, reference_map) if p]
    check_output_file(out, inputs=inputs, option="--out")
    check_output_file(lineage_path(out), inputs=inputs, option="--out")
    order = _zernike_order(zernike_order)
    tel = load_telescope(telescope or read_epoch_meta(new_reference)["telescope"])
    check_changed(tel, replaced=replaced_target or (), serviced=serviced_camera or ())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = read_epoch(old_reference, telescope=tel)
        new = read_epoch(new_reference, telescope=tel)
        check_pair(tel, old, new)
        tie = check_tie(old.meta, new.meta, max_elevation_deg=max_elevation_difference_deg)
        ids = actuator_ids(tel.layout)
        old_map = old_sigma = None
        if reference_map is not None:
            old_map, map_meta = read_actuator_values(reference_map, ids, column="deviation_mm")
            _check_map_epoch(reference_map, map_meta, old)
            old_sigma = read_map_sigma(reference_map, ids)
        targets = target_displacements(
            tel,
            old,
            new,
            pose_uncertainty_deg=pose_uncertainty_deg,
            centre_uncertainty_m=centre_uncertainty_mm * 1e-3,
        )
        renewal = renew_reference(
            tel,
            targets,
            old_map_m=old_map,
            old_sigma_m=old_sigma,
            replaced=replaced_target or (),
            serviced=serviced_camera or (),
            zernike_order=order,
        )
    record = renewal_record(
        tel,
        old,
        new,
        renewal,
        tie=tie,
        old_map=file_record(reference_map),
        options={"zernike_order": order, "pose_uncertainty_deg": pose_uncertainty_deg,
                 "centre_uncertainty_m": centre_uncertainty_mm * 1e-3},
    )  # fmt: skip
    record["map"] = str(out)
    write_lineage(out, record, option="--out")
    write_reference_map(
        out,
        ids,
        renewal.deviation_m,
        renewal.sigma_m,
        meta={
            "elevation_deg": new.meta.get("elevation_deg"),
            "time_utc": new.meta.get("time_utc"),
            "source": "dishsurf reference renew",
            "reference_content_id": new.meta.get("content_id"),
            "renewed_from": old.meta.get("content_id"),
        },
        option="--out",
    )
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    if reference_map is None:
        print("reference map: none given, the old reference is taken as perfect", file=sys.stderr)
    elif old_sigma is None:
        print(
            f"note: {reference_map} has no sigma_mm column: its sigma taken as 0", file=sys.stderr
        )
    if as_json:
        print(json_text(record))
    else:
        _print_summary(record, out)


def _print_summary(record, out):
    """A few lines: what was left out, the tie's figures, what was written."""
    t = record["tie"]
    gone = ", ".join(f"{r['id']} ({r['reason']})" for r in t["replaced_targets"]) or "none"
    cams = ", ".join(f"{r['id']} ({r['reason']})" for r in t["serviced_cameras"]) or "none"
    print(f"replaced targets: {gone}")
    print(f"serviced cameras: {cams}")
    print(
        f"tie: {t['n_readings_used']} readings used, {t['n_readings_left_out']} left out; "
        f"{t['elevation_difference_deg']:g} deg apart; reduced chi-square "
        f"{t['tie_reduced_chi2']:.2f}; change {t['change_before_best_fit_rms_mm']:.4f} mm "
        "RMS before the best fit"
    )
    print(
        f"sigma: {t['sigma_rms_mm']:.4f} mm RMS (old map {t['old_sigma_rms_mm']:.4f}, "
        f"tie {t['tie_sigma_rms_mm']:.4f})"
    )
    print(f"wrote {out} and {Path(record['map']).stem}.renewal.json beside it")
