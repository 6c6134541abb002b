"""Epochs of the small preset shared by the command-line tests of this folder.

Not a conftest.py: ``tests/conftest.py`` is imported as ``conftest`` by other tests.
A test module's fixture calls :func:`small_epochs_root`; the epochs are made once per
session, whichever module asks first.
"""

from dishsurf.cli.main import main


def small_epochs_root(tmp_path_factory):
    """A reference and a deformed epoch of ``generic-small`` (ref, e1), seeds 1 and 2.

    Read-only: tests that change an epoch copy it first.
    """
    root = tmp_path_factory.getbasetemp() / "small-epochs"
    if (root / "e1" / "epoch.json").is_file():
        return root
    common = ["simulate", "epoch", "-t", "generic-small", "--elevation-deg", "50"]
    assert main([*common, "--reference", "--seed", "1", "--out", str(root / "ref")]) == 0
    deformed = ["--seed", "2", "--deformation", "normal:rms_mm=0.5,corr_m=3"]
    ref = ["--reference-dir", str(root / "ref")]
    assert main([*common, *deformed, *ref, "--out", str(root / "e1")]) == 0
    return root
