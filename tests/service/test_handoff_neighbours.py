"""The hand-off's neighbour check on table layouts: pairs of actuators of one panel."""

from types import SimpleNamespace

import numpy as np
import pytest

from dishsurf.geometry.layout import PanelLayout
from dishsurf.service.handoff import CheckLimits, check_strokes, panel_neighbours
from dishsurf.telescope import load_telescope

LIMITS = CheckLimits(
    travel_min_m=-15e-3, travel_max_m=15e-3, max_step_m=2e-3, max_neighbour_difference_m=3e-3
)


def _dry_run(layout, positions_m):
    """check_strokes from zero positions to ``positions_m`` (strokes = positions)."""
    p = np.asarray(positions_m, float)
    ids = tuple(layout.actuators.ids)
    s = SimpleNamespace(ids=ids, strokes_m=p, positions_m=p, enabled=np.ones(len(p), bool))
    return check_strokes(s, LIMITS, np.zeros(len(p)), panel_neighbours(layout))


def _xy_key(layout):
    """Neighbour pairs as sets of rounded (x, y) positions, m: comparable across layouts."""
    a = layout.actuators
    xy = np.round(
        np.column_stack([a.radius_m * np.cos(a.azimuth_rad), a.radius_m * np.sin(a.azimuth_rad)]), 4
    )
    return {tuple(sorted((tuple(xy[i]), tuple(xy[j])))) for i, j in panel_neighbours(layout)}


@pytest.fixture(scope="module")
def srt():
    return load_telescope("srt").layout


def test_srt_neighbours_are_the_panel_edges_of_its_rings(srt):
    # srt's tables are 7 rings of 36 and 7 of 108 panels: written as the ring rule,
    # the same actuator positions pair up the same way.
    radii = np.unique(np.round(srt.actuators.radius_m, 6))
    rings = PanelLayout(tuple(radii), (36,) * 7 + (108,) * 7)
    assert _xy_key(srt) == _xy_key(rings)
    assert len(panel_neighbours(srt)) == 2160


def test_a_step_between_two_srt_neighbours_is_flagged_and_not_between_strangers(srt):
    ids = srt.actuators.ids
    i, j, k = (ids.index(a) for a in ("S00-000", "S00-001", "S00-002"))
    p = np.zeros(len(ids))
    p[i], p[j] = 1.8e-3, -1.8e-3  # each within the 2 mm step, 3.6 mm apart on one edge
    run = _dry_run(srt, p)
    assert run.kinds() == ["neighbour"]
    assert [v.actuator for v in run.violations] == ["S00-000/S00-001"]
    assert run.violations[0].value_m == pytest.approx(3.6e-3, abs=1e-12)  # m
    # S00-000 and S00-002 adjust no common panel: the same step between them passes.
    p = np.zeros(len(ids))
    p[i], p[k] = 1.8e-3, -1.8e-3
    assert _dry_run(srt, p).passed


def test_five_adjuster_panels_pair_all_their_own_adjusters_and_nothing_else():
    layout = load_telescope("five-adjuster-small").layout
    nb = panel_neighbours(layout)
    panel_of = {a: i for i, adj in enumerate(layout.panels.adjusters) for a in adj}
    assert len(nb) == len(layout.panels) * 10  # 5 choose 2 on each panel
    assert all(panel_of[i] == panel_of[j] for i, j in nb)
    # The nearest adjusters of two panels (0.3 m apart) are no neighbours.
    ids = layout.actuators.ids
    a, b = ids.index("Q01A2"), ids.index("Q01A1")
    xy = layout.actuators.xyz(3.2)[:, :2]
    other = int(
        np.argmin(
            np.where(
                [panel_of[m] != panel_of[a] for m in range(len(ids))],
                np.hypot(*(xy - xy[a]).T),
                np.inf,
            )
        )
    )
    assert np.hypot(*(xy[other] - xy[a])) == pytest.approx(0.3, abs=1e-9)  # m
    p = np.zeros(len(ids))
    p[a], p[other] = 1.8e-3, -1.8e-3
    assert _dry_run(layout, p).passed
    p[other], p[b] = 0.0, -1.8e-3
    assert [v.actuator for v in _dry_run(layout, p).violations] == ["Q01A1/Q01A2"]
