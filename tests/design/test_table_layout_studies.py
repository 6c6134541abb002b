"""The target-count studies on table layouts: refused where defined per ring, spread elsewhere."""

import shutil
from importlib import resources
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.design.pipeline_count import design_level_study, subset_ids
from dishsurf.design.target_count import equal_interval_target_indices, target_count_study
from dishsurf.errors import InputError
from dishsurf.telescope import load_telescope

PRESETS_DIR = Path(str(resources.files("dishsurf") / "data" / "telescopes"))


@pytest.fixture(scope="module")
def five_with_targets(tmp_path_factory):
    """five-adjuster-small with one target on each of its 140 actuators."""
    folder = tmp_path_factory.mktemp("five")
    for name in ("five-adjuster-panels.csv", "five-adjuster-actuators.csv"):
        shutil.copy(PRESETS_DIR / name, folder / name)
    text = (PRESETS_DIR / "five-adjuster-small.toml").read_text()
    text = text.replace('name = "five-adjuster-small"', 'name = "five-adjuster-targets"')
    (folder / "five.toml").write_text(text + '\n[targets]\nplacement = "actuators"\n')
    return load_telescope(folder / "five.toml")


@pytest.mark.parametrize("name", ["srt", "five-adjuster-small"])
def test_the_per_ring_study_refuses_a_table_layout_in_one_line(name):
    layout = load_telescope(name).layout
    with pytest.raises(InputError, match="needs a ring layout") as err:
        target_count_study(layout, 10.0, counts=(16,), trials=10)
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="needs a ring layout"):
        equal_interval_target_indices(layout, count=16)


def test_the_cli_refuses_it_without_a_traceback():
    result = CliRunner().invoke(app, ["design", "target-count", "--telescope", "srt"])
    assert result.exit_code != 0
    assert "needs a ring layout" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_a_table_layout_has_no_design_level_curve_beside_a_pipeline_study(five_with_targets):
    study = SimpleNamespace(counts=(14, 140), reading_sigma_rms_m=20e-6)
    assert design_level_study(five_with_targets, study) is None


def test_subsets_of_a_grid_layout_spread_over_its_radii(five_with_targets):
    tt = five_with_targets.target_table
    r_all = tt.radius_m.mean()
    for count in (5, 9, 14):
        for phase in np.arange(8) / 8:
            ids = subset_ids(five_with_targets, count, phase=phase)
            assert len(set(ids)) == count
            # Inner radii taking every extra target (largest remainder, ties inner first)
            # pulled 5 targets 0.73 m in (of a mean 2.34 m); systematic rounding 0.21 m.
            assert abs(tt.radius_m[np.isin(tt.ids, ids)].mean() - r_all) < 0.25  # m
