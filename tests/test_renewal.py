"""Reference renewal: the absolute state carried to a new reference epoch over a tie.

Simulated readings (no rendering) of generic-small. The truth: an absolute state at
the old reference (a random normal field, 0.3 mm over 4 m), a tie (0.03 mm over 5 m and
a 0.2 mm axial shift of the dish) during which two targets are replaced (they jump by
1.2 mm along their normal and 0.5 mm sideways) and one camera is serviced (turned by
0.05 deg and shifted 0.3 mm), then a later change (0.4 mm over 3 m and a 0.3 mm
lateral shift). Random smooth fields, not the solver's modes: the truth lies outside
the basis. The solves use Zernike order 3, where generic-small's 48 targets determine
the surface (order 6 leaves it to the priors: 1-2 mm sigmas).
"""

from dataclasses import replace

import numpy as np
import pytest

from dishsurf.camera.drift import CameraDrift
from dishsurf.errors import InputError
from dishsurf.pipeline import measure_epoch, truth_after_best_fit
from dishsurf.renewal import check_tie, renew_reference, screen_tie
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.readings import simulate_targets
from dishsurf.telescope import load_telescope

ORDER = 3


@pytest.fixture(scope="module")
def world():
    tel = load_telescope("generic-small")
    f, radius = tel.focal_length_m, tel.optics.diameter_m / 2

    def field(specs, seed):
        rng = np.random.default_rng(seed)
        return parse_deformation(specs, focal_length_m=f, radius_m=radius, rng=rng)

    absolute = field(["normal:rms_mm=0.3,corr_m=4"], 11)
    tie = field(["normal:rms_mm=0.03,corr_m=5", "rigid:dz_mm=0.2"], 12)
    later = field(["normal:rms_mm=0.4,corr_m=3", "rigid:dx_mm=0.3"], 13)
    tt = tel.target_table
    mounted = tel.cameras_mounted
    serviced = mounted[1].id
    replaced = [tt.ids[mounted[3].targets[2]], tt.ids[mounted[5].targets[4]]]
    jumped = [tt.index(i) for i in replaced]

    def tie_seen(xyz):
        # A replaced target's new disc sits 1.3 mm from the old one; the surface under
        # it moved with the tie alone.
        d = tie.displacement(xyz)
        for i in jumped:
            here = np.all(np.isclose(xyz, tt.xyz_m[i]), axis=1)
            d[here] += 1.2e-3 * tt.normals[i] + np.array([0.5e-3, 0.0, 0.0])
        return d

    tie_targets = simulate_targets(
        tel,
        tie_seen,
        rng=1,
        drift={serviced: CameraDrift((np.radians(0.05), 0.0, 0.0), 0.0)},
        mount_translation_m={serviced: np.array([0.3e-3, 0.0, 0.0])},
    )
    old_map = truth_after_best_fit(tel, absolute.displacement)
    old_sigma = np.full(len(old_map), 0.01e-3)
    renewal = renew_reference(
        tel, tie_targets, old_map_m=old_map, old_sigma_m=old_sigma, zernike_order=ORDER
    )
    return {
        "tel": tel,
        "absolute": absolute,
        "tie": tie,
        "later": later,
        "tie_targets": tie_targets,
        "old_map": old_map,
        "old_sigma": old_sigma,
        "renewal": renewal,
        "replaced": replaced,
        "serviced": serviced,
    }


def test_replaced_targets_and_the_serviced_camera_are_found(world):
    r = world["renewal"]
    assert [i for i, _ in r.screen.replaced] == sorted(world["replaced"])
    assert all("jumped" in why for _, why in r.screen.replaced)
    assert [c for c, _ in r.screen.serviced] == [world["serviced"]]
    assert "turned" in r.screen.serviced[0][1]
    used = {x.camera for x in r.screen.targets.rows if not x.flags}
    assert world["serviced"] not in used


def test_the_carried_map_is_the_true_state_at_the_new_reference(world):
    tel, r = world["tel"], world["renewal"]
    truth = truth_after_best_fit(
        tel, lambda x: world["absolute"].displacement(x) + world["tie"].displacement(x)
    )
    z = (r.deviation_m - truth) / r.sigma_m
    assert np.sqrt(np.mean(z**2)) < 1.5
    assert np.max(np.abs(z)) < 4.0
    # generic-small's readings (0.16 mm sigma) do not resolve this tie's 0.03 mm:
    # how well a larger change is carried is the next test.
    assert np.all(r.sigma_m >= r.old_sigma_m) and np.all(r.sigma_m >= r.tie_sigma_m)
    # Read without leaving them out, the jumps and the serviced camera's shift are
    # taken for surface change.
    raw = measure_epoch(
        tel, None, None, targets=world["tie_targets"], reference_map=world["old_map"],
        zernike_order=ORDER,
    )  # fmt: skip
    e_raw, e = raw.deviation_m - truth, r.deviation_m - truth
    # Measured: 0.88 mm against 0.46 mm at the worst actuator, 0.23 against 0.18 mm RMS.
    assert np.abs(e_raw).max() > 1.5 * np.abs(e).max()
    assert np.sqrt(np.mean(e_raw**2)) > np.sqrt(np.mean(e**2))


def test_a_tie_change_above_the_noise_is_carried(world):
    # A tie of 0.6 mm of coma and astigmatism (nothing replaced or serviced): the map
    # left as it was errs by all of it, the renewed one by the readings' noise. The
    # tie lies inside the order-3 basis here on purpose: this checks the carrying;
    # generic-small's 48 targets cannot carry a change outside its basis (the fixture's
    # random tie is checked against its sigma above).
    tel = world["tel"]
    f, radius = tel.focal_length_m, tel.optics.diameter_m / 2
    rng = np.random.default_rng(14)
    big = parse_deformation(
        ["zernike:n=3,m=1,rms_mm=0.5", "zernike:n=2,m=2,rms_mm=0.3"],
        focal_length_m=f,
        radius_m=radius,
        rng=rng,
    )
    r = renew_reference(
        tel,
        simulate_targets(tel, big.displacement, rng=4),
        old_map_m=world["old_map"],
        old_sigma_m=world["old_sigma"],
        zernike_order=ORDER,
    )
    truth = truth_after_best_fit(
        tel, lambda x: world["absolute"].displacement(x) + big.displacement(x)
    )
    kept = np.sqrt(np.mean((world["old_map"] - truth) ** 2))
    err = r.deviation_m - truth
    # Measured: 0.136 mm renewed against 0.322 mm kept.
    assert np.sqrt(np.mean(err**2)) < 0.6 * kept
    assert np.sqrt(np.mean((err / r.sigma_m) ** 2)) < 1.5


def test_a_later_epoch_through_both_chains_agrees_within_sigma(world):
    tel, r = world["tel"], world["renewal"]
    tie, later = world["tie"], world["later"]
    # Chain 1: against the old reference (as if nothing had been replaced or serviced).
    old_chain = measure_epoch(
        tel,
        None,
        None,
        targets=simulate_targets(tel, lambda x: tie.displacement(x) + later.displacement(x), rng=2),
        reference_map=world["old_map"],
        zernike_order=ORDER,
    )
    # Chain 2: against the new reference with the carried map.
    new_chain = measure_epoch(
        tel,
        None,
        None,
        targets=simulate_targets(tel, later.displacement, rng=3),
        reference_map=r.deviation_m,
        zernike_order=ORDER,
    )
    d = new_chain.deviation_m - old_chain.deviation_m
    # The old map is common to both chains; the tie is the second chain's alone.
    s = np.sqrt(old_chain.sigma_m**2 + new_chain.sigma_m**2 + r.tie_sigma_m**2)
    assert np.sqrt(np.mean((d / s) ** 2)) < 1.2
    assert np.max(np.abs(d / s)) < 4.0
    assert np.sqrt(np.mean(d**2)) < 0.3e-3  # m; the later truth is 0.3 mm RMS


def test_the_old_maps_sigma_goes_through_the_ties_best_fit(world):
    """The old map known to 2 mm at one side's rim actuators, exactly elsewhere: the
    best fit takes up part of such an error there (a tilt and focus from one side) and
    spreads it to the actuators around. The truth is the carried map's own spread:
    the renewal is linear in the old map, so each rim actuator's error moved by its
    sigma, carried, gives one column of it (the same readings each time)."""
    tel = world["tel"]
    x = tel.layout.actuators.xyz(tel.focal_length_m)[:, 0]
    rim = np.flatnonzero(x > 0.8 * tel.optics.diameter_m / 2)
    sigma = np.zeros(len(x))
    sigma[rim] = 2e-3  # m: seven actuators
    targets = simulate_targets(tel, world["tie"].displacement, rng=5)

    def carried(old_map, old_sigma=None):
        return renew_reference(
            tel, targets, old_map_m=old_map, old_sigma_m=old_sigma, zernike_order=ORDER
        )

    base = carried(world["old_map"]).deviation_m
    columns = []
    for j in rim:
        moved = world["old_map"].copy()
        moved[j] += sigma[j]
        columns.append(carried(moved).deviation_m - base)
    truth = np.sqrt(np.sum(np.square(columns), axis=0))  # the old map's part, m
    r = carried(world["old_map"], sigma)
    np.testing.assert_allclose(r.old_sigma_m, truth, rtol=1e-6, atol=1e-12)  # m
    np.testing.assert_allclose(r.sigma_m, np.hypot(truth, r.tie_sigma_m), rtol=1e-6)
    # The sigma as given, the old way: 4.5 % high at the rim, and blind to what the fit
    # spread to the actuators it states as exact (up to 0.2 mm; the tie's is 0.14 mm
    # RMS), where the carried sigma is up to 1.46 times it (measured).
    given = np.hypot(sigma, r.tie_sigma_m)
    assert np.all(given[rim] > 1.03 * r.sigma_m[rim])
    spread = np.setdiff1d(np.arange(len(x)), rim)
    assert np.max(truth[spread]) > 0.15e-3  # m
    assert np.max(r.sigma_m[spread] / given[spread]) > 1.3


def test_given_ids_are_left_out_and_named_given(world):
    tel = world["tel"]
    t = tel.target_table.ids[0]
    cam = tel.cameras_mounted[6].id
    s = screen_tie(tel, world["tie_targets"], replaced=[t], serviced=[cam])
    assert (t, "given") in s.replaced and (cam, "given") in s.serviced
    assert all(x.flags for x in s.targets.rows if x.id == t or x.camera == cam)


def test_a_camera_whose_readings_moved_together_is_taken_as_serviced(world):
    # Its drift fit looks ordinary, but every reading is 0.8 mm off its neighbours'.
    tel = world["tel"]
    cam = tel.cameras_mounted[6].id
    rows = [
        replace(r, dn_m=r.dn_m + 0.8e-3) if r.camera == cam else r
        for r in world["tie_targets"].rows
    ]
    s = screen_tie(tel, replace(world["tie_targets"], rows=tuple(rows)))
    why = dict(s.serviced)
    assert set(why) == {world["serviced"], cam}
    assert "off the other cameras'" in why[cam]
    assert sorted(i for i, _ in s.replaced) == sorted(world["replaced"])


def test_a_tie_without_common_targets_is_refused(world):
    tel = world["tel"]
    every = [mc.id for mc in tel.cameras_mounted]
    with pytest.raises(InputError, match="no common target") as info:
        screen_tie(tel, world["tie_targets"], serviced=every)
    assert "\n" not in str(info.value)
    with pytest.raises(InputError, match="no such target"):
        screen_tie(tel, world["tie_targets"], replaced=["Z99"])


def test_a_tie_far_in_elevation_or_backwards_is_refused():
    old = {"elevation_deg": 50.0, "time_utc": "2026-12-18T10:00:00"}
    with pytest.raises(InputError, match=r"2\.5 deg apart, expected at most 1 deg") as info:
        check_tie(old, {"elevation_deg": 52.5, "time_utc": "2026-12-18T11:00:00"})
    assert "\n" not in str(info.value)
    with pytest.raises(InputError, match="before the old one"):
        check_tie(old, {"elevation_deg": 50.0, "time_utc": "2026-12-18T09:00:00"})
    with pytest.raises(InputError, match="elevation_deg"):
        check_tie(old, {"time_utc": "2026-12-18T11:00:00"})
    assert check_tie(old, {"elevation_deg": 50.5, "time_utc": "2026-12-18T12:30:00"}) == (
        0.5,
        2.5,
    )
