"""``dishsurf holo simulate`` and ``dishsurf holo invert`` as a user runs them."""

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from dishsurf.cli.main import app


def run(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def test_simulate_then_invert(tmp_path):
    beam = tmp_path / "beam.txt"
    code, out, err = run(
        "holo", "simulate", "-t", "generic-small", "--frequency-ghz", 12, "--snr", 2000,
        "--deformation", "normal:rms_mm=0.05,corr_m=2", "--map-size", 48, "--out", beam,
    )  # fmt: skip
    assert code == 0, err
    assert beam.read_text().startswith("# dishsurf-beammap/1")
    with np.load(tmp_path / "beam.txt.truth.npz") as z:
        assert z["truth_normal_m"].shape == (48, 48)
    png = tmp_path / "map.png"
    code, out, err = run("holo", "invert", beam, "-t", "generic-small", "--json", "--plot", png)
    assert code == 0, err
    doc = json.loads(out)
    assert png.stat().st_size > 1000
    for key in ("rms_normal_um", "ruze_efficiency", "resolution_m", "defocus_mm"):
        assert key in doc
    # The difference from the truth (same terms removed) is the predicted noise.
    assert 0.6 < doc["truth_difference_rms_um"] / doc["median_sigma_normal_um"] < 1.6
    code, out, _ = run("holo", "invert", beam, "-t", "generic-small")
    assert code == 0 and "Ruze" in out


def test_errors_are_one_line_exit_2(tmp_path):
    code, _, err = run("holo", "invert", tmp_path / "none.npz", "-t", "generic-small")
    assert code == 2 and err.count("\n") == 1 and "no such file" in err
    bad = tmp_path / "bad.npz"
    np.savez(bad, values=np.ones((4, 4)))
    code, _, err = run("holo", "invert", bad, "-t", "generic-small")
    assert code == 2 and "format" in err and "Traceback" not in err
    code, _, err = run("holo", "simulate", "-t", "generic-small", "--frequency-ghz", -1,
                       "--out", tmp_path / "x.npz")  # fmt: skip
    assert code == 2 and "--frequency-ghz" in err
    code, _, err = run("holo", "simulate", "-t", "generic-small", "--map-size", 33,
                       "--out", tmp_path / "x.npz")  # fmt: skip
    assert code == 2 and "even" in err


def test_the_interim_npz_is_still_read(tmp_path):
    from dishsurf.cli.holo import FORMAT
    from dishsurf.io.beam_map import read_beam_map

    beam = tmp_path / "beam.fits"
    code, _, err = run("holo", "simulate", "-t", "generic-small", "--snr", 2000,
                       "--map-size", 32, "--out", beam)  # fmt: skip
    assert code == 0, err
    b = read_beam_map(beam).beam
    npz = tmp_path / "old.npz"
    np.savez(npz, format=FORMAT, telescope="generic-small", values=b.values, u=b.u, v=b.v,
             frequency_hz=b.frequency_hz, boresight=b.boresight, boresight_time=b.boresight_time,
             snr=2000.0, source_distance_m=np.nan)  # fmt: skip
    # And as simulate still writes it for a .npz name (the same seed: the same map).
    written = tmp_path / "written.npz"
    code, out, err = run("holo", "simulate", "-t", "generic-small", "--snr", 2000,
                         "--map-size", 32, "--out", written)  # fmt: skip
    assert code == 0 and "interim" in out, err
    with np.load(written) as z:
        assert str(z["format"]) == FORMAT and np.array_equal(z["values"], b.values)
    docs = []
    for path in (beam, npz):
        code, out, err = run("holo", "invert", path, "-t", "generic-small", "--json",
                             "--strokes", tmp_path / f"{path.stem}.csv")  # fmt: skip
        assert code == 0, err
        docs.append(json.loads(out))
    assert docs[0]["rms_normal_um"] == docs[1]["rms_normal_um"]
    assert docs[0]["correction"] == docs[1]["correction"]
    assert "elevation_deg" in (tmp_path / "beam.csv").read_text()
    assert "elevation_deg" not in (tmp_path / "old.csv").read_text()  # the .npz has none


def test_a_map_of_another_telescope_is_refused(tmp_path):
    beam = tmp_path / "beam.txt"
    code, _, err = run("holo", "simulate", "-t", "generic-small", "--map-size", 32, "--out", beam)
    assert code == 0, err
    code, _, err = run("holo", "invert", beam, "-t", "qtt")
    assert code == 2 and "map of generic-small" in err


OOF_DATA = Path(__file__).parent.parent / "data" / "srt-oof-2019-04-26"
OOF_ARGS = (
    "--in-focus", OOF_DATA / "20190426-101052-S0000-MAPPA_IN.txt",
    "--minus", OOF_DATA / "20190426-110938-S0000-MAPPA_OUT1.txt",
    "--plus", OOF_DATA / "20190426-112403-S0000-MAPPA_OUT2.txt",
)  # fmt: skip


def test_holo_oof_json_on_the_srt_maps():
    code, out, err = run("holo", "oof", *OOF_ARGS, "--order", "2", "--resample", "2", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert [o["order"] for o in doc["orders"]] == [1, 2]
    last = doc["orders"][-1]
    assert last["converged"] and len(last["residual_rms_per_map"]) == 3
    assert all(0 < r < 0.1 for r in last["residual_rms_per_map"])
    assert len(last["sigma_resampled_rad"]) == len(last["coefficients_rad"]) == 5
    assert doc["focal_length_m"] == 21.0236 and doc["aperture_radius_m"] == 32.004


def test_holo_oof_refuses_bad_input(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("1\t2\n")
    args = list(OOF_ARGS)
    args[1] = bad
    code, _out, err = run("holo", "oof", *args)
    assert code == 2 and "bad.txt line 1" in err and len(err.strip().splitlines()) == 1
    code, _out, err = run("holo", "oof", *OOF_ARGS, "--frequency-ghz", "-1")
    assert code == 2 and "--frequency-ghz" in err


def test_holo_oof_exits_3_when_the_fit_does_not_converge(monkeypatch):
    import dishsurf.holography.oof as oof

    real = oof.fit_oof

    def stalled(*args, **kwargs):
        fits = real(*args, **kwargs)
        fits[-1].converged = False
        return fits

    monkeypatch.setattr(oof, "fit_oof", stalled)
    code, _out, err = run("holo", "oof", *OOF_ARGS, "--order", "1", "--resample", "0")
    assert code == 3 and "did not converge at order 1" in err


def test_an_off_axis_telescope_is_refused_in_one_line(tmp_path):
    """Holography models an aperture about the parent's axis: offaxis-100 (54 m off it)
    is refused by every holo command before any file is read or written."""
    out = tmp_path / "beam.txt"
    code, _, err = run("holo", "simulate", "-t", "offaxis-100", "--out", out)
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "offaxis-100" in err and "centred at (54, 0) m" in err and "parent's axis" in err
    assert not out.exists()
    code, _, err = run("holo", "invert", tmp_path / "none.txt", "-t", "offaxis-100")
    assert code == 2 and err.count("\n") == 1 and "centred at (54, 0) m" in err


def test_invert_removes_the_feed_phase_given(tmp_path):
    """A map simulated with a feed phase pattern (c2, c4) = (0.3, 0.6) rad: read as
    surface without --feed-phase-rad (the truth has no such surface), removed with it."""
    beam = tmp_path / "beam.txt"
    code, _, err = run(
        "holo", "simulate", "-t", "generic-small", "--map-size", 48, "--out", beam,
        "--deformation", "normal:rms_mm=0.05,corr_m=2", "--feed-phase-rad", "0.3,0.6",
    )  # fmt: skip
    assert code == 0, err
    diff = {}
    for given in (None, "0.3,0.6"):
        args = ["holo", "invert", beam, "-t", "generic-small", "--json"]
        code, out, err = run(*args, *(["--feed-phase-rad", given] if given else []))
        assert code == 0, err
        diff[given] = json.loads(out)["truth_difference_rms_um"]
    # Measured: 127 um RMS against the truth left in (the pattern beyond the focus
    # term), 31 um removed (the map window's smoothing of it, steepest at the rim:
    # tests/holography/test_feed_phase.py predicts it from the kernel).
    assert diff[None] > 100.0 and diff["0.3,0.6"] < 0.35 * diff[None]
    for bad in ("0.3", "0.3,x", "0.3,nan"):
        code, _, err = run("holo", "invert", beam, "-t", "generic-small", "--feed-phase-rad", bad)
        assert code == 2 and err.count("\n") == 1 and "--feed-phase-rad" in err and "C2,C4" in err
