"""``dishsurf scan diff``: two simulated scans of one dish, outputs, one-line errors."""

import json

import numpy as np

from dishsurf.cli.main import main
from dishsurf.simulate.scan import scan_cloud


def _write(path, seed):
    cloud = scan_cloud(n_points=6000, stations=("feed-arm",), seed=seed)
    np.savetxt(path, cloud.points_m, fmt="%.6f", delimiter=",", header="x,y,z", comments="")


def test_two_scans_of_one_dish_diff_to_terms_consistent_with_zero(tmp_path, capsys):
    _write(tmp_path / "ref.csv", 1)
    _write(tmp_path / "scan.csv", 2)
    args = ["scan", "diff", str(tmp_path / "ref.csv"), str(tmp_path / "scan.csv")]
    code = main(
        [*args, "--cell-m", "10", "--zernike-order", "3", "--json", "--out", str(tmp_path / "o")]
    )
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    lo, hi = doc["chi_square_99pct_range"]
    assert lo < doc["chi_square"] < hi
    assert all(abs(t["coefficient_mm"]) < 4 * t["sigma_mm"] for t in doc["zernike"])
    assert len(doc["zernike"]) == 10
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [
        "cells.csv",
        "scan_difference.json",
    ]


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    _write(tmp_path / "ref.csv", 1)
    ref = str(tmp_path / "ref.csv")
    for args in (
        ["scan", "diff", ref, str(tmp_path / "missing.csv")],
        ["scan", "diff", ref, ref, "--cell-m", "0"],
        ["scan", "diff", ref, ref, "--zernike-order", "13"],
        ["scan", "diff", ref, ref, "--probe-offset-mm", "900"],
    ):
        assert main(args) == 2, args
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and "\n" not in err, err


def test_stations_registered_by_targets_fit_like_the_perfect_merge(tmp_path, capsys):
    out = tmp_path / "tls.csv"
    sim = ["simulate", "scan", "--out", str(out), "--points", "6000", "--seed", "3"]
    stations = ["--station", "feed-arm", "--station", "rim", "--station", "ground"]
    assert main([*sim, *stations, "--targets", "12"]) == 0
    capsys.readouterr()
    args = ["scan", "register", "--out", str(tmp_path / "merged.csv"), "--json", "--fit"]
    for k in (1, 2, 3):
        args += ["--cloud", str(tmp_path / f"tls.station{k}.csv")]
        args += ["--targets", str(tmp_path / f"tls.station{k}.targets.csv")]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["n_tie_targets"] >= 10 and not doc["blunders"]
    lo, hi = doc["chi_square_99pct_range"]
    assert lo < doc["chi_square"] < hi
    fits = {}
    for name in ("tls.csv", "merged.csv"):
        assert main(["fit", str(tmp_path / name), "--robust", "--json"]) == 0
        fits[name] = json.loads(capsys.readouterr().out)
    perfect, merged = fits["tls.csv"], fits["merged.csv"]
    # The registration's own error (~2 arcsec, ~0.5 mm per station) adds little to
    # the noise; the focal length moves by about a millimetre (the fit's sigma does
    # not include the registration's).
    assert merged["rms_normal_m"] < 1.05 * perfect["rms_normal_m"]
    assert abs(merged["focal_length_m"] - 60.0) < 5e-3
    # with the registration's share of the sigma, the focal length is within 3 sigma
    f = doc["fit"]
    assert abs(f["focal_length_m"] - merged["focal_length_m"]) < 1e-6  # CSV rounding
    sigma = np.hypot(f["focal_length_sigma_mm"], f["registration_focal_sigma_mm"]) * 1e-3
    assert 0.2e-3 < f["registration_focal_sigma_mm"] * 1e-3 < 5e-3
    assert abs(f["focal_length_m"] - 60.0) < 3 * sigma


def test_registration_refuses_unpaired_files_in_one_line(tmp_path, capsys):
    out = tmp_path / "tls.csv"
    assert main(["simulate", "scan", "--out", str(out), "--points", "3000", "--targets", "6"]) == 0
    capsys.readouterr()
    code = main(
        [
            "scan",
            "register",
            "--cloud",
            str(tmp_path / "tls.station1.csv"),
            "--cloud",
            str(tmp_path / "tls.station1.csv"),
            "--targets",
            str(tmp_path / "tls.station1.targets.csv"),
            "--out",
            str(tmp_path / "m.csv"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "one target file per cloud" in err
    code = main(
        [
            "scan",
            "register",
            "--cloud",
            str(tmp_path / "tls.station1.csv"),
            "--targets",
            str(tmp_path / "tls.station1.targets.csv"),
            "--out",
            str(tmp_path / "m.csv"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "at least two stations" in err
