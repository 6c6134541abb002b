"""Epochs of the small preset shared by the command-line tests of this folder."""

import pytest

from dishsurf.cli.main import main


@pytest.fixture(scope="session")
def small_epochs(tmp_path_factory):
    """A reference and a deformed epoch of ``generic-small`` (ref, e1), seeds 1 and 2.

    Read-only: tests that change an epoch copy it first.
    """
    root = tmp_path_factory.mktemp("small-epochs")
    common = ["simulate", "epoch", "-t", "generic-small", "--elevation-deg", "50"]
    assert main([*common, "--reference", "--seed", "1", "--out", str(root / "ref")]) == 0
    deformed = ["--seed", "2", "--deformation", "normal:rms_mm=0.5,corr_m=3"]
    ref = ["--reference-dir", str(root / "ref")]
    assert main([*common, *deformed, *ref, "--out", str(root / "e1")]) == 0
    return root
