"""Scanner stations registered by common targets, against the simulated truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from dishsurf.errors import InputError
from dishsurf.pointcloud.registration import StationTargets, register_stations
from dishsurf.simulate.scan import scan_cloud, station_scans


def _scene(seed, n_targets=12):
    cloud = scan_cloud(n_points=3000, stations=("feed-arm", "rim", "ground"), seed=seed)
    truth, scans = station_scans(cloud, n_targets=n_targets, seed=seed + 100)
    return cloud, truth, scans


def _targets(scans):
    return [StationTargets(s.target_ids, s.target_xyz_m, s.target_sigma_m) for s in scans]


def _true_transform(cloud, k):
    """Station k's frame into station 0's: X_0 = R0^T (R_k X_k + S_k - S_0)."""
    s0, sk = cloud.stations[0], cloud.stations[k]
    return s0.rotation.T @ sk.rotation, s0.rotation.T @ (sk.position_m - s0.position_m)


def _error(reg, cloud, k):
    """(rotation vector, translation) error in the parameters the covariance is of."""
    R, t = _true_transform(cloud, k)
    d_rot = Rotation.from_matrix(reg.rotations[k] @ R.T).as_rotvec()
    return np.r_[d_rot, reg.translations_m[k] - t]


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_transforms_within_their_covariance(seed):
    cloud, _, scans = _scene(seed)
    reg = register_stations(_targets(scans))
    assert not reg.blunders
    lo, hi = chi2.ppf([0.0005, 0.9995], reg.dof)
    assert lo < reg.chi_square < hi
    for k in (1, 2):
        e = _error(reg, cloud, k)
        assert e @ np.linalg.solve(reg.covariances[k], e) < chi2.isf(1e-3, 6)
        # and in physical units: a point 100 m away placed to about a millimetre
        assert np.linalg.norm(e[:3]) * 100 + np.linalg.norm(e[3:]) < 5e-3


def test_registered_points_coincide_with_the_truth():
    cloud, _, scans = _scene(5)
    reg = register_stations(_targets(scans))
    first = cloud.stations[0]
    dish = cloud.points_m @ first.rotation.T + first.position_m
    for k, scan in enumerate(scans):
        placed = reg.transform(k, scan.points_m)
        want = (dish[cloud.station == k] - first.position_m) @ first.rotation
        # rotation error (~2 arcsec) times ~100 m, plus the translation's sigma
        assert np.sqrt(np.mean(np.sum((placed - want) ** 2, axis=1))) < 3e-3


def test_a_moved_target_is_named_and_left_out():
    cloud, _, scans = _scene(6)
    st = _targets(scans)
    seen_by = {q: [k for k, s in enumerate(st) if q in s.ids] for q in st[0].ids}
    tid = next(q for q, ks in seen_by.items() if len(ks) == 3)
    row = st[2].ids.index(tid)
    xyz = st[2].xyz_m.copy()
    xyz[row] += [0.02, 0.0, 0.0]  # 20 mm, about 40 sigma
    st[2] = StationTargets(st[2].ids, xyz, st[2].sigma_m)
    reg = register_stations(st)
    assert [(b["station"], b["id"], b["ambiguous"]) for b in reg.blunders] == [(2, tid, False)]
    e = _error(reg, cloud, 2)
    assert e @ np.linalg.solve(reg.covariances[2], e) < chi2.isf(1e-3, 6)


def test_too_few_common_targets_are_refused():
    _, _, scans = _scene(7)
    st = _targets(scans)[:2]
    keep = [i for i, q in enumerate(st[1].ids) if q in st[0].ids][:2]
    st[1] = StationTargets(
        tuple(st[1].ids[i] for i in keep), st[1].xyz_m[keep], st[1].sigma_m[keep]
    )
    with pytest.raises(InputError, match="shares 2 target"):
        register_stations(st)


def test_targets_on_one_line_are_refused():
    x = np.c_[np.linspace(-30, 30, 5), np.zeros(5), np.zeros(5)]
    ids = [f"T{i}" for i in range(5)]
    s = StationTargets(ids, x, np.full(5, 1e-3))
    with pytest.raises(InputError, match="not on one line"):
        register_stations([s, StationTargets(ids, x + 1.0, np.full(5, 1e-3))])


def test_malformed_targets_are_refused_naming_the_station_from_one():
    x = np.random.default_rng(0).uniform(-30, 30, (6, 3))
    ids = [f"T{i}" for i in range(6)]
    good = StationTargets(ids, x, np.full(6, 1e-3))
    for sigma in (np.full(4, 1e-3), np.full(9, 1e-3)):
        with pytest.raises(InputError, match="station 2: expected one"):
            register_stations([good, StationTargets(ids, x, sigma)])
