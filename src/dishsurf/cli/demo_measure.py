"""``dishsurf demo``: the main job end to end on a simulated QTT epoch.

A reference epoch and a deformed one are rendered for the ``qtt`` preset (the gravity
of the simulated true structure, :mod:`dishsurf.simulate.truth`: other shape tables,
seed and a shape error than the model's, at a low elevation against the 45 deg
rigging; in-surface motion, a rigid shift of the dish relative to the hub, centroid
noise and camera drift), measured, and the measurement is compared with the truth
after the same best-fit paraboloid, beside how much of the truth lies outside the
solver's basis.
"""

from __future__ import annotations

import time
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from dishsurf.cli.errors import friendly

__all__ = ["demo_measure"]


@friendly
def demo_measure(
    elevation_deg: Annotated[
        float, typer.Option(help="Elevation of the deformed epoch, deg (0-90).")
    ] = 20.0,
    exposures: Annotated[int, typer.Option(min=1, help="Exposures per epoch, count.")] = 8,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulation, dimensionless.")] = 1,
    out: Annotated[
        str | None, typer.Option(help="Also write the results here (default: print only).")
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace a non-empty --out folder whole.")
    ] = False,
):
    """Simulate a reference and a deformed QTT epoch, measure, and compare with the truth."""
    from dishsurf.io.atomic import check_output_folder
    from dishsurf.pipeline import USABLE_FLAGS, measure_epoch, truth_after_best_fit
    from dishsurf.telescope import load_telescope

    if out is not None:
        # Before the work, not after it: a refusal should not cost the simulation.
        check_output_folder(out, force=force, option="--out")

    console = Console(width=max(Console().width, 100))
    tel = load_telescope("qtt")
    t0 = time.perf_counter()
    console.print(
        f"simulating two qtt epochs ({len(tel.cameras_mounted)} cameras, "
        f"{exposures} exposures, elevation {elevation_deg:g} deg) ..."
    )
    from dishsurf.simulate.scenarios import demo_epochs

    reference, epoch, field = demo_epochs(
        tel, elevation_deg=elevation_deg, exposures=exposures, seed=seed
    )
    t_sim = time.perf_counter() - t0
    m = measure_epoch(tel, reference, epoch)
    tt = tel.target_table
    true_dn = np.einsum("ij,ij->i", field.displacement(tt.xyz_m), tt.normals)
    # Every reading the solve used, each read alone as a normal displacement (most
    # are flagged "not-normal": the 3-D motion this route gets wrong).
    rows = [r for r in m.targets.rows if set(r.flags) <= USABLE_FLAGS and np.isfinite(r.dn_m)]
    true_rows = np.array([true_dn[tt.index(r.id)] for r in rows])
    err_t = np.array([r.dn_m for r in rows]) - true_rows
    truth = truth_after_best_fit(tel, field.displacement)
    err_a = m.deviation_m - truth
    radius = np.hypot(m.actuator_xyz_m[:, 0], m.actuator_xyz_m[:, 1])
    inside = (radius >= tt.radius_m.min() - 1e-6) & (radius <= tt.radius_m.max() + 1e-6)

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v)))) * 1e3

    t = Table(title="truth against measured (mm RMS)")
    for col in ("quantity", "truth", "measured", "error"):
        t.add_column(col, justify="right")
    t.add_row(
        f"target normal motion, each of {len(rows)} readings alone",
        f"{rms(true_rows):.4f}",
        f"{rms([r.dn_m for r in rows]):.4f}",
        f"{rms(err_t):.4f}",
    )
    t.add_row(
        "actuators after best fit, all 2048",
        f"{rms(truth):.4f}",
        f"{rms(m.deviation_m):.4f}",
        f"{rms(err_a):.4f}",
    )
    t.add_row(
        f"  inside the target annulus ({int(inside.sum())})",
        f"{rms(truth[inside]):.4f}",
        f"{rms(m.deviation_m[inside]):.4f}",
        f"{rms(err_a[inside]):.4f}",
    )
    t.add_row(
        f"  outside it ({int((~inside).sum())}, on the 6.0 and 55.0 m rings)",
        f"{rms(truth[~inside]):.4f}",
        f"{rms(m.deviation_m[~inside]):.4f}",
        f"{rms(err_a[~inside]):.4f}",
    )
    console.print(t)
    from dishsurf.simulate.scenarios import demo_outside_basis

    ob = demo_outside_basis(tel, field)
    console.print(
        f"truth outside the model: {ob.outside_rms_m * 1e3:.4f} mm RMS at the actuators "
        f"({100 * ob.fraction:.1f} % of {ob.after_fit_rms_m * 1e3:.3f} mm after the best fit); "
        f"error {rms(err_a):.4f} mm"
    )
    console.print(
        "Per-target normal readings carry the bias of in-surface and rigid motion; "
        "the image-space solve models them."
    )
    s = m.strokes.stroke_mm
    console.print(
        f"strokes: RMS {np.sqrt(np.mean(s**2)):.4f} mm, {s.min():+.3f} to {s.max():+.3f} mm; "
        f"pointing {m.pointing_arcsec[0]:+.2f}, {m.pointing_arcsec[1]:+.2f} arcsec; feed "
        + ", ".join(f"{v * 1e3:+.3f}" for v in m.feed_correction_m)
        + " mm"
    )
    eff = m.efficiency_after
    console.print(
        f"predicted after correction (panel model, measurement noise and the motion prior): "
        f"half-path RMS "
        f"{m.residual_half_path_rms_m * 1e3:.4f} mm; Ruze "
        + ", ".join(
            f"{e:.3f} at {w:g} mm"
            for w, e in zip(eff["wavelength_mm"], eff["efficiency"], strict=True)
        )
    )
    console.print(
        f"times (s): simulate {t_sim:.2f}, "
        + ", ".join(f"{k} {v:.2f}" for k, v in m.timings_s.items())
    )
    if out is not None:
        from dishsurf.cli.measure import write_measurement
        from dishsurf.io.products import measurement_provenance

        provenance = measurement_provenance(tel, reference, epoch, m, options={})
        write_measurement(out, tel, m, provenance=provenance)
        console.print(
            f"wrote {out}/targets.csv, fit.json, actuators.csv, summary.json, measure.png"
        )
