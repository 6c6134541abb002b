"""Write the panel and actuator tables of the ``offaxis-100`` preset.

The aperture is the circle of radius 50 m centred 54 m from the parent's axis
(along +x) on a paraboloid of F = 60 m. The panels lie in 44 hoops about the
parent's axis, of equal radial width from r = 4.5 to 103.5 m (inside the circle's
nearest and farthest points, 4 and 104 m, so that the first and last hoops hold
panels). Every hoop is cut by one common azimuth grid of ``DELTA_DEG`` (cells
centred on azimuth 0), and a cell is a panel when its four corners lie in the
circle. One actuator sits at every corner, shared by the panels that meet there.
``DELTA_DEG`` is the grid that gives the public 2004 panels; the corner rule then
gives 2114 actuators, not the public 2209 (the real surface's hoops do not all share
one grid). Near the vertex the common grid makes narrow panels (0.16 m wide at
r = 4.5 m): a setting, not the real surface's.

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
DELTA_DEG = 2.073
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
    """Per hoop: its radii and the grid edges (integers) its panels start at."""
    bounds = np.linspace(R_LO_M, R_HI_M, HOOPS + 1)
    step = np.radians(DELTA_DEG)
    k = np.arange(-int(np.pi / step) - 1, int(np.pi / step) + 1)
    out = []
    for i in range(HOOPS):
        start, end = (k - 0.5) * step, (k + 0.5) * step
        ok = np.ones(len(k), dtype=bool)
        for r in bounds[i : i + 2]:
            ok &= inside(r, start) & inside(r, end)
        out.append((bounds[i], bounds[i + 1], k[ok]))
    return out, step


def tables():
    """The panels' and the actuators' CSV text."""
    rows, step = hoops()
    corners = {}  # (boundary, edge) -> id
    for i, (_, _, cells) in enumerate(rows):
        for j in (i, i + 1):
            for e in np.concatenate([cells, cells + 1]):
                corners.setdefault((j, int(e)), None)
    radii = [r[0] for r in rows] + [rows[-1][1]]
    a_buf, p_buf = io.StringIO(), io.StringIO()
    a_out = csv.writer(a_buf, lineterminator="\n")
    a_out.writerow(("id", "radius_m", "azimuth_deg"))
    for j, e in sorted(corners):
        corners[(j, e)] = f"A{j:02d}{'+' if e >= 0 else '-'}{abs(e):03d}"
        az = np.degrees((e - 0.5) * step)
        a_out.writerow((corners[(j, e)], repr(float(radii[j])), repr(float(az))))
    p_out = csv.writer(p_buf, lineterminator="\n")
    p_out.writerow(
        ("id", "adjusters", "r_inner_m", "r_outer_m", "azimuth_start_deg", "azimuth_end_deg")
    )
    for i, (r_in, r_out, cells) in enumerate(rows):
        for n, c in enumerate(cells):
            c = int(c)
            adj = (
                corners[(i, c)],
                corners[(i, c + 1)],
                corners[(i + 1, c + 1)],
                corners[(i + 1, c)],
            )
            p_out.writerow(
                (
                    f"H{i + 1:02d}-{n + 1:03d}",
                    " ".join(adj),
                    repr(float(r_in)),
                    repr(float(r_out)),
                    repr(float(np.degrees((c - 0.5) * step))),
                    repr(float(np.degrees((c + 0.5) * step))),
                )
            )
    return p_buf.getvalue(), a_buf.getvalue(), sum(len(r[2]) for r in rows), len(corners)


def main():
    panels, actuators, n_panels, n_actuators = tables()
    (OUT / "offaxis-100-panels.csv").write_text(HEADER + "\n" + panels)
    (OUT / "offaxis-100-actuators.csv").write_text(HEADER + "\n" + actuators)
    print(f"{n_panels} panels in {HOOPS} hoops, {n_actuators} actuators")


if __name__ == "__main__":
    main()
