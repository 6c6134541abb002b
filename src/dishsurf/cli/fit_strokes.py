"""``dishsurf fit CLOUD --telescope T --strokes OUT.csv``: a point cloud -> actuator strokes.

The work is :func:`dishsurf.actuators.correction.correct_cloud`; this module checks the
options, writes the stroke table and prints a short summary.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from dishsurf.actuators.corrections import stroke_csv_text
from dishsurf.errors import InputError
from dishsurf.io.atomic import check_output_file, write_text

__all__ = ["strokes_from_cloud"]


def strokes_from_cloud(points_m, *, telescope, out, dish_frame, sigma_mm, robust, source, console):
    """The ``--telescope`` part of ``dishsurf fit``: strokes from the cloud's points.

    Parameters
    ----------
    points_m : (N, 3) ndarray, m
        The cloud's finite points, as read.
    telescope : str or None
        Preset name or telescope file; None when the options were not given.
    out : pathlib.Path or None
        Stroke CSV to write (``--strokes``).
    dish_frame : bool
        The points are already in the dish frame (``--dish-frame``).
    sigma_mm : float or None
        1-sigma normal noise of the points, mm (``--sigma-mm``).
    robust : bool
        Reject outliers in the fit that places the cloud.
    source : pathlib.Path
        The cloud's file (never overwritten).
    console : rich.console.Console
        Where the summary goes.

    Returns
    -------
    CloudCorrection or None
        None when no ``--telescope`` option was given.
    """
    if telescope is None:
        if out is None and not dish_frame and sigma_mm is None:
            return None
        raise InputError("--strokes, --dish-frame and --sigma-mm need --telescope")
    if out is not None:
        check_output_file(out, inputs=[source], option="--strokes")
    if sigma_mm is not None and not sigma_mm > 0:
        raise InputError(f"--sigma-mm must be > 0, got {sigma_mm}")
    from dishsurf.actuators.correction import correct_cloud
    from dishsurf.telescope import load_telescope

    tel = load_telescope(telescope)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = correct_cloud(
            tel,
            points_m,
            dish_frame=dish_frame,
            sigma_m=None if sigma_mm is None else sigma_mm * 1e-3,
            robust=robust,
        )
    for w in caught:
        console.print(f"warning: {w.message}")
    c = result.correction
    s = c.summary()
    placed = (
        "as given (dish frame)"
        if dish_frame
        else f"by the fixed-focal fit, F = {tel.focal_length_m:g} m"
        + (", turned onto the off-axis aperture by its rim" if tel.off_axis else "")
    )
    eff = ", ".join(
        f"{e:.3f} at {w:g} mm"
        for w, e in zip(
            s["efficiency_after"]["wavelength_mm"], s["efficiency_after"]["efficiency"], strict=True
        )
    )
    lines = [
        f"strokes for {tel.name} from {int(result.used.sum())} points placed {placed}:",
        f"  {s['n_actuators']} actuators, stroke RMS {s['stroke_rms_mm']:.4f} mm, "
        f"range {s['stroke_min_mm']:+.4f} to {s['stroke_max_mm']:+.4f} mm; "
        f"{s['n_flagged']} flagged ({s['n_uncovered']} uncovered)",
        f"  surface after best fit {s['rms_after_best_fit_mm']:.4f} mm RMS; panel-model misfit "
        f"{s['misfit_rms_mm']:.4f} mm RMS (the points' noise included)",
        f"  predicted residual {s['residual_half_path_rms_mm']:.4f} mm half-path RMS; Ruze {eff}",
    ]
    if dish_frame:
        p, fc = s["pointing_arcsec"], s["feed_correction_mm"]
        lines.append(
            f"  pointing {p[0]:+.2f}, {p[1]:+.2f} arcsec; feed correction "
            + ", ".join(f"{v:+.3f}" for v in fc)
            + " mm"
        )
    if out is not None:
        header = {"source": f"dishsurf fit {Path(source).name}"}
        write_text(out, stroke_csv_text(c.strokes, header=header), option="--strokes")
        lines.append(f"  written to {out}")
    console.print("\n".join(lines), highlight=False, soft_wrap=True)
    return result
