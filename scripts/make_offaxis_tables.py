"""Write the panel and actuator tables of the ``offaxis-100`` preset.

The aperture is the circle of radius 50 m centred 54 m from the parent's axis
(along +x) on a paraboloid of F = 60 m. The panels lie in 44 hoops about the
parent's axis, of equal radial width (2.25 m) from r = 4.5 to 103.5 m (inside the
circle's nearest and farthest points, 4 and 104 m, so that the first and last hoops
hold panels). Hoop ``i`` is cut by an azimuth grid of ``DELTA_DEG * 2**z_i`` starting
at ``OFFSET_DEG``, with ``z_i = round(log2(54 m / r_i))`` at its mid radius ``r_i``:
the grid doubles toward the vertex and halves beyond r = 76 m, so panels are 1.3 to
2.6 m wide across the hoops instead of the 0.16-3.6 m of one grid. The grids nest
(each a power of two of one step, from one start), so corners are shared; where a
hoop's grid is coarser than its neighbour's, the finer one's corners in the middle of
its panels' edges carry actuators of the finer panels only. A cell is a panel when
its four corners lie in the circle; one actuator sits at every corner.
``DELTA_DEG`` and ``OFFSET_DEG`` are the grid that gives the public 2004 panels; the
corner rule then gives 2161 actuators, not the public 2209 (the real hoops' grids
are not these).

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
DELTA_DEG = 1.834
OFFSET_DEG = 0.2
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
    """Per hoop: its radii, its grid's step (rad) and the grid cells (integers) that
    are panels."""
    bounds = np.linspace(R_LO_M, R_HI_M, HOOPS + 1)
    out = []
    for i in range(HOOPS):
        zone = int(np.round(np.log2(CENTRE_M / (0.5 * (bounds[i] + bounds[i + 1])))))
        step = np.radians(DELTA_DEG) * 2.0**zone
        k = np.arange(-int(np.pi / step) - 2, int(np.pi / step) + 2)
        start = np.radians(OFFSET_DEG) + k * step
        ok = np.ones(len(k), dtype=bool)
        for r in bounds[i : i + 2]:
            ok &= inside(r, start) & inside(r, start + step)
        out.append((bounds[i], bounds[i + 1], step, k[ok]))
    return out


def tables():
    """The panels' and the actuators' CSV text, and the two counts."""
    rows = hoops()
    fine = np.radians(DELTA_DEG) * 2.0 ** min(
        int(np.round(np.log2(CENTRE_M / (0.5 * (a + b))))) for a, b, _, _ in rows
    )
    radii = [r[0] for r in rows] + [rows[-1][1]]

    def edge(step, k):
        # A corner's index on the finest grid: the grids nest, so it is an integer.
        return round(float(k * step / fine))

    corners = {}  # (boundary, index on the finest grid) -> id
    for i, (_, _, step, cells) in enumerate(rows):
        for j in (i, i + 1):
            for k in np.concatenate([cells, cells + 1]):
                corners.setdefault((j, edge(step, k)), None)
    a_buf, p_buf = io.StringIO(), io.StringIO()
    a_out = csv.writer(a_buf, lineterminator="\n")
    a_out.writerow(("id", "radius_m", "azimuth_deg"))
    for j, e in sorted(corners):
        corners[(j, e)] = f"A{j:02d}{'+' if e >= 0 else '-'}{abs(e):03d}"
        az = OFFSET_DEG + np.degrees(e * fine)
        a_out.writerow((corners[(j, e)], repr(float(radii[j])), repr(float(az))))
    p_out = csv.writer(p_buf, lineterminator="\n")
    p_out.writerow(
        ("id", "adjusters", "r_inner_m", "r_outer_m", "azimuth_start_deg", "azimuth_end_deg")
    )
    for i, (r_in, r_out, step, cells) in enumerate(rows):
        for n, k in enumerate(int(v) for v in cells):
            ids = [corners[(i, edge(step, k))], corners[(i, edge(step, k + 1))]]
            ids += [corners[(i + 1, edge(step, k + 1))], corners[(i + 1, edge(step, k))]]
            p_out.writerow(
                (
                    f"H{i + 1:02d}-{n + 1:03d}",
                    " ".join(ids),
                    repr(float(r_in)),
                    repr(float(r_out)),
                    repr(float(OFFSET_DEG + np.degrees(k * step))),
                    repr(float(OFFSET_DEG + np.degrees((k + 1) * step))),
                )
            )
    n_panels = sum(len(r[3]) for r in rows)
    return p_buf.getvalue(), a_buf.getvalue(), n_panels, len(corners)


def main():
    panels, actuators, n_panels, n_actuators = tables()
    (OUT / "offaxis-100-panels.csv").write_text(HEADER + "\n" + panels)
    (OUT / "offaxis-100-actuators.csv").write_text(HEADER + "\n" + actuators)
    print(f"{n_panels} panels in {HOOPS} hoops, {n_actuators} actuators")


if __name__ == "__main__":
    main()
