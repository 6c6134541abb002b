"""Write the panel and actuator tables of the ``offaxis-100`` preset.

The aperture is the circle of radius 50 m centred 54 m from the parent's axis
(along +x) on a paraboloid of F = 60 m. The panels lie in 44 hoops about the
parent's axis, of equal radial width (2.25 m) from r = 4.5 to 103.5 m (inside the
circle's nearest and farthest points, 4 and 104 m, so that the first and last hoops
hold panels). Hoop ``i`` is cut by an azimuth grid of step ``DELTA_DEG * 2**z_i``,
``z_i = round(log2(ZONE_RADIUS_M / r_i))`` at its mid radius ``r_i`` (its *zone*): the
grid doubles toward the vertex and halves beyond r = 81.6 m, so the panels are 1.2 to
2.4 m wide instead of the 0.15-3.1 m of one grid. Every grid is symmetric about the
dish's plane of symmetry (azimuth 0, through the parent's axis and the aperture's
centre): a zone of even ``z`` has a panel centred on that plane, one of odd ``z`` a
panel edge (a rib) in it. So the grids of two zones nest where the inner zone's panel
is centred (its edges fall on every other edge of the outer, finer grid: the corners
are shared, and the finer grid's corners in the middle of the coarser panels' edges
carry actuators of the finer panels only) and do not nest where the inner zone has
the rib (no corner on that boundary is shared: each zone has its own actuators
there). A cell is a panel when its four corners lie in the circle; one actuator sits
at every corner. ``DELTA_DEG`` and ``ZONE_RADIUS_M`` (any value in 57.3-58.0 m gives
the same zones) are chosen so that this rule gives the public counts, 2004 panels and
2209 actuators; the real hoops' grids are not known here (assumed).

Run from the repository root::

    python scripts/make_offaxis_tables.py

It rewrites ``src/dishsurf/data/telescopes/offaxis-100-{panels,actuators}.csv``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

FOCAL_LENGTH_M = 60.0
CENTRE_M = 54.0
RADIUS_M = 50.0
HOOPS = 44
DELTA_DEG = 1.7033
ZONE_RADIUS_M = 57.7
R_LO_M, R_HI_M = 4.5, 103.5
OUT = Path(__file__).resolve().parents[1] / "src" / "dishsurf" / "data" / "telescopes"
HEADER = (
    "# offaxis-100 panel layout: a setting (assumed), see offaxis-100.toml and "
    "scripts/make_offaxis_tables.py"
)


def inside(r, phi):
    """The point at parent radius ``r`` and azimuth ``phi`` lies in the aperture circle."""
    return np.hypot(r * np.cos(phi) - CENTRE_M, r * np.sin(phi)) <= RADIUS_M + 1e-9


def hoops():
    """Per hoop: its radii, its zone, its grid's step (rad), the grid's first edge
    (rad, at cell 0) and the grid cells (integers) that are panels."""
    bounds = np.linspace(R_LO_M, R_HI_M, HOOPS + 1)
    out = []
    for i in range(HOOPS):
        zone = int(np.round(np.log2(ZONE_RADIUS_M / (0.5 * (bounds[i] + bounds[i + 1])))))
        step = np.radians(DELTA_DEG) * 2.0**zone
        first = -0.5 * step if zone % 2 == 0 else 0.0  # a centred panel, or a rib, at 0
        k = np.arange(-int(np.pi / step) - 2, int(np.pi / step) + 2)
        start = first + k * step
        ok = np.ones(len(k), dtype=bool)
        for r in bounds[i : i + 2]:
            ok &= inside(r, start) & inside(r, start + step)
        out.append((bounds[i], bounds[i + 1], zone, step, first, k[ok]))
    return out


def tables():
    """The panels' and the actuators' CSV text, and the two counts."""
    rows = hoops()
    # Every corner is a whole number of half steps of the finest grid (a centred
    # panel's edges are half a step off the rib grid's).
    half = 0.5 * np.radians(DELTA_DEG) * 2.0 ** min(r[2] for r in rows)
    radii = [r[0] for r in rows] + [rows[-1][1]]

    def edge(step, first, k):
        return round(float((first + k * step) / half))

    corners = {}  # (boundary, index on the half-step grid) -> id
    for i, (_, _, _, step, first, cells) in enumerate(rows):
        for j in (i, i + 1):
            for k in np.concatenate([cells, cells + 1]):
                corners.setdefault((j, edge(step, first, k)), None)
    a_buf, p_buf = io.StringIO(), io.StringIO()
    a_out = csv.writer(a_buf, lineterminator="\n")
    a_out.writerow(("id", "radius_m", "azimuth_deg"))
    for j, e in sorted(corners):
        corners[(j, e)] = f"A{j:02d}{'+' if e >= 0 else '-'}{abs(e):03d}"
        a_out.writerow((corners[(j, e)], repr(float(radii[j])), repr(float(np.degrees(e * half)))))
    p_out = csv.writer(p_buf, lineterminator="\n")
    p_out.writerow(
        ("id", "adjusters", "r_inner_m", "r_outer_m", "azimuth_start_deg", "azimuth_end_deg")
    )
    for i, (r_in, r_out, _, step, first, cells) in enumerate(rows):
        for n, k in enumerate(int(v) for v in cells):
            lo, hi = edge(step, first, k), edge(step, first, k + 1)
            ids = [corners[(i, lo)], corners[(i, hi)], corners[(i + 1, hi)], corners[(i + 1, lo)]]
            p_out.writerow(
                (
                    f"H{i + 1:02d}-{n + 1:03d}",
                    " ".join(ids),
                    repr(float(r_in)),
                    repr(float(r_out)),
                    repr(float(np.degrees(lo * half))),
                    repr(float(np.degrees(hi * half))),
                )
            )
    n_panels = sum(len(r[5]) for r in rows)
    return p_buf.getvalue(), a_buf.getvalue(), n_panels, len(corners)


def main():
    panels, actuators, n_panels, n_actuators = tables()
    (OUT / "offaxis-100-panels.csv").write_text(HEADER + "\n" + panels)
    (OUT / "offaxis-100-actuators.csv").write_text(HEADER + "\n" + actuators)
    print(f"{n_panels} panels in {HOOPS} hoops, {n_actuators} actuators")


if __name__ == "__main__":
    main()
