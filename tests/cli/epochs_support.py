"""generic-small epochs simulated once for the command-line tests of outputs."""

from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.io import atomic

TEL = ["--telescope", "generic-small", "--elevation-deg", "50"]
DEFORM = ["--deformation", "normal:rms_mm=0.5,corr_m=3"]


def cli(*args):
    """Run ``dishsurf ARGS`` in this process, the writer's operation count reset."""
    atomic._operations = 0
    return CliRunner().invoke(app, [str(a) for a in args])


def ok(result):
    """``result``, after checking that the command succeeded."""
    assert result.exit_code == 0, result.output
    return result


def simulate_epochs(d):
    """A reference, epochs of seeds 2 and 3, their measurements and target tables.

    ``e1`` is another name of ``e2`` (a link), for the tests that want one epoch.
    """
    ok(cli("simulate", "epoch", *TEL, "--reference", "--out", d / "ref"))
    for seed in (2, 3):
        args = ["--seed", seed, *DEFORM, "--reference-dir", d / "ref", "--out", d / f"e{seed}"]
        ok(cli("simulate", "epoch", *TEL, *args))
    (d / "e1").symlink_to("e2", target_is_directory=True)
    ok(cli("measure", d / "ref", d / "e2", "--out", d / "old-result", "--no-plot"))
    ok(cli("measure", d / "ref", d / "e3", "--out", d / "new-result", "--no-plot"))
    ok(cli("targets", d / "ref", d / "e2", "--out", d / "old.csv"))
    ok(cli("targets", d / "ref", d / "e3", "--out", d / "new.csv"))
    return d
