"""``dishsurf design pipeline-count`` as a user runs it (small dish, few counts)."""

import json

from typer.testing import CliRunner

from dishsurf.cli.main import app


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def test_pipeline_count_json_and_plot(tmp_path):
    png = tmp_path / "count.png"
    code, out, _ = run(
        "design",
        "pipeline-count",
        "-t",
        "generic-small",
        "--counts",
        "12,48",
        "--trials",
        "1",
        "--exposures",
        "2",
        "--json",
        "--plot",
        png,
    )
    assert code == 0
    data = json.loads(out)
    (study,) = data["studies"]
    assert study["counts"] == [12, 48] and study["rule"] == "rings"
    assert study["exposures"] == 2 and len(study["runs"]) == 2
    assert all(v is None or v > 0 for v in study["median_error_mm"])
    assert data["design_level"]["noise_mm"] > 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_pipeline_count_bad_input_is_one_line():
    for args in (("--counts", "0"), ("--counts", "3,x"), ("--trials", "0")):
        code, out, err = run("design", "pipeline-count", "-t", "generic-small", *args)
        assert code == 2 and out == ""
        assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
