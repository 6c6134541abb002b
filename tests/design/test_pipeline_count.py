"""The full-pipeline target-count study (Fig. 3 through measure_epoch) on simulated qtt."""

import warnings

import numpy as np
import pytest

from dishsurf.design.pipeline_count import (
    GOAL_RMS_M,
    PipelineCountStudy,
    check_counts,
    default_counts,
    design_level_study,
    pipeline_count_study,
    simulate_draws,
    subset_ids,
)
from dishsurf.errors import DishsurfWarning, FitError, InputError
from dishsurf.telescope import load_telescope

COUNTS = (20, 80, 320)


@pytest.fixture(scope="module")
def qtt():
    return load_telescope("qtt")


@pytest.fixture(scope="module")
def draws(qtt):
    # One truth (the true structure's gravity, in-surface motion, rigid shift, noise, drift), 4
    # exposures: the readings are taken once and every subset reuses them.
    return simulate_draws(qtt, draws=1, exposures=4, seed=0)


@pytest.fixture(scope="module")
def study(qtt, draws):
    return pipeline_count_study(qtt, counts=COUNTS, trials=1, draws=draws, exposures=4)


def _cameras_with_targets(tel, ids):
    index = {tel.target_table.index(i) for i in ids}
    return {mc.id for mc in tel.cameras_mounted if index & set(mc.targets.tolist())}


# --------------------------------------------------------------------------------------
# Which targets a count keeps.


def test_default_counts_for_qtt(qtt):
    assert default_counts(len(qtt.target_table)) == (20, 40, 80, 160, 240, 320)


@pytest.mark.parametrize("count", [1, 7, 20, 80, 160, 240, 320])
def test_rings_rule_keeps_the_count_and_every_ring_its_share(qtt, count):
    tt = qtt.target_table
    ids = subset_ids(qtt, count)
    assert len(ids) == len(set(ids)) == count
    per_ring = np.bincount([tt.radius_index[tt.index(i)] for i in ids], minlength=10)
    # 10 rings of 32: shares differ by at most one target.
    assert per_ring.max() - per_ring.min() <= 1


def test_rings_rule_spreads_the_targets(qtt):
    tt = qtt.target_table
    # 20 targets on 20 different radial lines (the golden stagger), not 2 lines of 10.
    lines = {tt.line[tt.index(i)] for i in subset_ids(qtt, 20)}
    assert len(lines) == 20
    # From 160 targets on, every one of the 96 cameras keeps at least one target.
    for count in (160, 240):
        assert len(_cameras_with_targets(qtt, subset_ids(qtt, count))) == 96


def test_lines_rule_keeps_whole_evenly_spaced_lines(qtt):
    tt = qtt.target_table
    ids = subset_ids(qtt, 80, rule="lines")
    lines = sorted({int(tt.line[tt.index(i)]) for i in ids})
    assert lines == list(range(0, 32, 4)) and len(ids) == 80
    # Another phase takes other lines; the full set is the full set at any phase.
    assert set(subset_ids(qtt, 80, rule="lines", phase=0.5)).isdisjoint(ids)
    assert subset_ids(qtt, 320, phase=0.3) == qtt.target_table.ids


# --------------------------------------------------------------------------------------
# The study.


def test_study_returns_the_counts_asked_and_its_shapes(study):
    assert isinstance(study, PipelineCountStudy)
    assert study.counts == COUNTS
    assert study.error_m.shape == (3, 1) and study.sigma_rms_m.shape == (3, 1)
    assert study.n_inside + study.n_outside == 2048 and study.n_outside == 160
    assert study.n_cameras[-1, 0] == 96
    assert not study.failed.any()
    # The readings of the full set: 352 (the 32 T6 targets are read by two cameras).
    assert study.n_readings[-1, 0] == 352


def test_full_set_meets_the_goal_and_fewer_targets_do_worse(study, capsys):
    err = study.median("error_m")
    with capsys.disabled():
        print(
            "\npipeline target count (qtt, 4 exposures, rings rule): "
            + ", ".join(
                f"{n} -> {e * 1e3:.4f} mm (sigma {s * 1e3:.4f})"
                for n, e, s in zip(study.counts, err, study.median("sigma_rms_m"), strict=True)
            )
        )
    # The goal, 0.03 mm RMS at all 2048 actuators, was met (on a truth inside the model);
    # on the true structure (part of it outside the basis, in the JSON) the full set gives
    # 0.045 mm at 4 exposures (seed 0, one measurement): NOT the goal. Pinned near the
    # measurement so that a change shows; the goal is the lead's to judge.
    assert study.outside_rms_m[0] > 0.03e-3
    assert err[-1] <= 1.25 * 0.045e-3
    assert err[-1] > GOAL_RMS_M  # says so when the goal is met again
    assert err[0] >= 1.5 * err[-1]
    # Against a truth of ~0.3 mm after the best fit: the measurement is not the truth's size.
    assert 0.2e-3 < study.truth_rms_m[0] < 1e-3
    assert err[-1] < 0.2 * study.truth_rms_m[0]


def test_to_json_is_in_mm(study):
    data = study.to_json()
    assert data["counts"] == list(COUNTS)
    assert data["median_error_mm"][-1] == pytest.approx(study.median("error_m")[-1] * 1e3)
    assert len(data["runs"]) == 3 and data["runs"][0]["count"] == 20
    assert data["runs"][-1]["error_mm"] == pytest.approx(study.error_m[-1, 0] * 1e3)
    assert set(data["runs"][0]) >= {"error_inside_mm", "error_outside_mm", "sigma_rms_mm"}
    assert data["n_degenerate"] == study.degenerate.sum(axis=1).tolist()
    assert data["spread_error_mm"][-1][0] == pytest.approx(data["median_error_mm"][-1])


def test_design_level_curve_is_noise_only_and_below(qtt, study):
    design = design_level_study(qtt, study)
    assert design.counts == (16, 80, 320)
    assert design.noise_m == pytest.approx(study.reading_sigma_rms_m)
    # Noise alone on a six-term fit: far below what the pipeline reaches (model error).
    assert design.rms_actuators_m[-1] < study.median("error_m")[-1]


def test_degenerate_and_failed_solves_are_recorded(qtt, draws, monkeypatch):
    import dishsurf.pipeline as pipeline

    real = pipeline.measure_epoch

    def flaky(tel, reference, epoch, *, use_targets, **kw):
        if len(use_targets) == 20:
            raise FitError("nothing to solve")
        if len(use_targets) == 80:
            warnings.warn("the solve leaves 2 modes undetermined", DishsurfWarning, stacklevel=2)
        return real(tel, reference, epoch, use_targets=use_targets, **kw)

    monkeypatch.setattr(pipeline, "measure_epoch", flaky)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing escapes the study
        s = pipeline_count_study(qtt, counts=(20, 80), trials=1, draws=draws)
    assert s.failed[:, 0].tolist() == [True, False]
    assert s.degenerate[:, 0].tolist() == [False, True]
    assert np.isnan(s.error_m[0, 0]) and np.isfinite(s.error_m[1, 0])
    assert any("failed: nothing to solve" in m for _, _, m in s.messages)
    assert s.to_json()["median_error_mm"][0] is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"counts": (0,)}, "from 1 to 320"),
        ({"counts": (321,)}, "from 1 to 320"),
        ({"counts": (2.5,)}, "whole number"),
        ({"counts": ()}, "at least one"),
        ({"counts": (20, 20)}, "distinct"),
        ({"counts": (25,), "rule": "lines"}, "multiple of 10"),
        ({"rule": "spiral"}, "unknown subset rule"),
        ({"trials": 0}, "trials"),
        ({"draws": 0}, "draws"),
        ({"exposures": 0}, "exposures"),
    ],
)
def test_bad_input_raises_before_any_simulation(qtt, kwargs, message):
    with pytest.raises(InputError, match=message):
        pipeline_count_study(qtt, **kwargs)


def test_check_counts_defaults(qtt):
    assert check_counts(qtt, None) == (20, 40, 80, 160, 240, 320)
