"""``dishsurf demo fit``: the rigid-body paper's simulated case, fitted every way.

seeds/003 s3.1: a paraboloid of F = 8.75 m, rotated 30 deg about x then 45 deg about
y, vertex moved to (1, 2, 3) m, errors up to 0.5 mm. The paper gives neither the
number of points nor the aperture; this uses 1000 points over D = 25 m.
"""

from __future__ import annotations

import warnings
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from dishsurf.cli.errors import friendly
from dishsurf.errors import DishsurfWarning
from dishsurf.geometry.frames import DishPose
from dishsurf.simulate.points import paraboloid_cloud
from dishsurf.surface.fit import fit_paraboloid

__all__ = ["MIN_POINTS", "PAPER_TABLE_1", "PAPER_TABLE_2", "demo_fit"]

# seeds/003 Table 1 (free focal length) and Table 2 (fixed), in the paper's own
# (passive) convention: (rms, F, dx, dy, dz, alpha, beta), m and rad.
PAPER_SET = (0.000268, 8.75, 1.0, 2.0, 3.0, 0.523599, 0.785398)
PAPER_TABLE_1 = {
    "quadric": (0.000265, 8.750017, 2.828143, -1.025891, -2.224702, 0.523554, 0.785384),
    "rigid": (0.000265, 8.750016, 1.000136, 2.000733, 2.999485, 0.523554, 0.785384),
}
PAPER_TABLE_2 = {"fixed-focal": (0.000265, 8.75, 1.000128, 2.000709, 2.999490, 0.523556, 0.785384)}
# The quadric has 10 coefficients (9 free): a few more points than that for every method.
MIN_POINTS = 20
ROWS = ("RMS (m)", "F (m)", "dx (m)", "dy (m)", "dz (m)", "alpha (rad)", "beta (rad)")


def _values(fit, *, paper_convention, rotated_frame=False):
    """(rms, F, T, alpha, beta) of a fit, angles in either convention."""
    t = fit.extra["translation_rotated_frame_m"] if rotated_frame else fit.vertex_m
    sign = -1.0 if paper_convention else 1.0
    return (
        fit.rms_normal_m,
        fit.focal_length_m,
        *t,
        sign * fit.rotation_x_rad,
        sign * fit.rotation_y_rad,
    )


def _sigmas(fit):
    return (np.nan, fit.focal_length_sigma_m, *fit.vertex_sigma_m, *fit.rotation_sigma_rad)


def _table(title, columns):
    t = Table(title=title)
    t.add_column("parameter")
    for name, _ in columns:
        t.add_column(name, justify="right")
    for i, row in enumerate(ROWS):
        t.add_row(row, *(("" if np.isnan(v[i]) else f"{v[i]:.6f}") for _, v in columns))
    return t


def _sigma_row(fit, truth):
    dev = np.asarray(_values(fit, paper_convention=False)) - truth
    sigma = np.asarray(_sigmas(fit))
    # A fixed parameter has sigma 0: no normalised deviation to show.
    ratio = np.divide(dev, sigma, out=np.full_like(dev, np.nan), where=sigma > 0)
    ratio[0] = np.nan
    return ratio


@friendly
def demo_fit(
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of the simulated errors, dimensionless.")
    ] = 2010,
    n_points: Annotated[
        int,
        typer.Option(
            "--points",
            min=MIN_POINTS,
            help=f"Simulated points, count (at least {MIN_POINTS}: every method must be "
            "overdetermined).",
        ),
    ] = 1000,
):
    """Simulate the rigid-body paper's case and fit it with every method."""
    # Wide enough for the side-by-side tables even when not on a terminal.
    console = Console(width=max(Console().width, 150))
    pose = DishPose(np.radians(-30.0), np.radians(-45.0), np.array([1.0, 2.0, 3.0]))
    cloud = paraboloid_cloud(
        n_points, 8.75, 25.0, pose=pose, error_m=0.5e-3, rng=np.random.default_rng(seed)
    )
    pts = cloud.points_m
    fits = {
        "rigid": fit_paraboloid(pts),
        "quadric": fit_paraboloid(pts, method="quadric"),
        "fixed-focal": fit_paraboloid(pts, method="fixed-focal", focal_length=8.75),
        "rigid, algebraic residual": fit_paraboloid(pts, residual="algebraic"),
        "linear": _quietly(fit_paraboloid, pts, method="linear", focal_length=8.75, strict=False),
        "zpoly": fit_paraboloid(pts, method="zpoly"),
    }
    set_rms = float(np.sqrt(np.mean(cloud.normal_errors_m**2)))
    ours_set = (set_rms, 8.75, 1.0, 2.0, 3.0, -np.radians(30.0), -np.radians(45.0))
    paper_set = (set_rms, *PAPER_SET[1:])
    console.print(
        f"Simulated: {n_points} points over D = 25 m of F = 8.75 m, normal errors uniform in "
        f"±0.5 mm (RMS {set_rms * 1e3:.3f} mm; the paper's set RMS is 0.268 mm), "
        "rotated 30° about x then 45° about y, vertex at (1, 2, 3) m.\n"
    )
    q, r, ff = fits["quadric"], fits["rigid"], fits["fixed-focal"]
    console.print(
        _table(
            "Table 1, free focal length, in the paper's (passive) convention: alpha, beta > 0",
            [
                ("set", paper_set),
                ("paper eigenvalue", PAPER_TABLE_1["quadric"]),
                (
                    "ours quadric (rotated frame)",
                    _values(q, paper_convention=True, rotated_frame=True),
                ),
                ("ours quadric", _values(q, paper_convention=True)),
                ("paper rigid", PAPER_TABLE_1["rigid"]),
                ("ours rigid", _values(r, paper_convention=True)),
                ("ours rigid 1σ", _sigmas(r)),
            ],
        )
    )
    console.print(
        _table(
            "Table 1, dishsurf convention (active R_y R_x): alpha, beta < 0",
            [
                ("set", ours_set),
                ("ours quadric", _values(q, paper_convention=False)),
                ("ours rigid", _values(r, paper_convention=False)),
                ("(ours rigid - set)/σ", _sigma_row(r, ours_set)),
            ],
        )
    )
    console.print(
        _table(
            "Table 2, fixed focal length F = 8.75 m",
            [
                ("set (paper conv.)", paper_set),
                ("paper rigid", PAPER_TABLE_2["fixed-focal"]),
                ("ours (paper conv.)", _values(ff, paper_convention=True)),
                ("ours (dishsurf conv.)", _values(ff, paper_convention=False)),
                ("ours 1σ", _sigmas(ff)),
                ("(ours - set)/σ", _sigma_row(ff, ours_set)),
            ],
        )
    )
    _other_methods(console, fits, ours_set)
    c = r.covariance
    corr = c[0, 3] / np.sqrt(c[0, 0] * c[3, 3])
    console.print(
        f"\nNear-null mode: tilting the dish about its centre of curvature (2F = 17.5 m above "
        f"the vertex) barely moves a dish of f/D = 0.35, so rotation_x and vertex_y correlate "
        f"at {corr:+.3f} and the condition number of the rigid fit is {r.condition_number:.3g}. "
        "The paper's quadric translation is R^T T, the vertex in the rotated frame; its "
        "signs of y and z are those of the opposite axis direction (a half turn about x)."
    )


def _quietly(func, *args, **kwargs):
    """Call without warnings: the demo shows the failure in its table instead."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DishsurfWarning)
        return func(*args, **kwargs)


def _other_methods(console, fits, truth):
    t = Table(title="Every method against the set values (dishsurf convention)")
    for col in (
        "method",
        "F (m)",
        "|vertex error| (mm)",
        "axis error (arcsec)",
        "RMS normal (mm)",
        "valid",
    ):
        t.add_column(col, justify="right")
    true_axis = DishPose(truth[5], truth[6], np.zeros(3)).axis
    for name, fit in fits.items():
        verr = np.linalg.norm(fit.vertex_m - np.asarray(truth[2:5])) * 1e3
        aerr = np.degrees(np.arccos(np.clip(fit.axis @ true_axis, -1, 1))) * 3600
        t.add_row(
            name,
            f"{fit.focal_length_m:.6f}",
            f"{verr:.3f}",
            f"{aerr:.2f}",
            f"{fit.rms_normal_m * 1e3:.4f}",
            str(fit.converged),
        )
    console.print(t)
    console.print(
        "linear: one solve about the design paraboloid in the measurement frame, valid only "
        "for small motions (seeds/003 s1.1): here its first-order model is off by "
        f"{fits['linear'].extra['linearisation_error_m']:.3g} m, so it fails as the paper says "
        "(dishsurf fit refuses it). zpoly keeps "
        "its axis along the measurement z, so it cannot describe a tilted dish."
    )
