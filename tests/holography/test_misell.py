"""Misell phase retrieval: a simulated truth (beams by direct summation, another grid and
illumination than the retrieval's), the real SRT maps against the OOF fit, the twin,
the unwrapping across the legs' shadows, refusals."""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from test_oof import DZ, FOCUS, MINUS, PLUS, _gaussian_srt, _simulated, _truth_path, srt_maps

from dishsurf.errors import InputError
from dishsurf.holography.beammap import C_M_PER_S
from dishsurf.holography.misell import _unwrap, retrieve_phase
from dishsurf.telescope import load_telescope

LAM = C_M_PER_S / 22.23e9


def _flat(values, x, y):
    ok = np.isfinite(values)
    a = np.stack([np.ones(ok.sum()), x[ok], y[ok]], axis=1)
    coef, *_ = np.linalg.lstsq(a, values[ok], rcond=None)
    return values[ok] - a @ coef


@pytest.fixture(scope="module")
def simulated():
    tel = _gaussian_srt()
    return tel, _simulated(tel, (-DZ, 0.0, DZ))


def test_recovers_a_simulated_truth_from_every_start(simulated):
    tel, maps = simulated
    res = retrieve_phase(tel, maps, starts=3, start_rms_rad=1.0)
    gx, gy = np.meshgrid(res.x_m, res.x_m)
    radius = tel.optics.diameter_m / 2
    truth = np.where(np.isfinite(res.path_m), _truth_path(gx, gy, radius), np.nan)
    for start, normal in zip(res.starts, res.start_normal_m, strict=True):
        # The stopping rule fired, well before the limit.
        assert start.converged and len(start.misfit) < 100
        path = -2 * normal / np.sqrt(1 + (gx**2 + gy**2) / (4 * tel.focal_length_m**2))
        err = _flat(path, gx, gy) - _flat(truth, gx, gy)
        # Measured 0.16 mm (lambda/85); the truth's path is 0.57 mm RMS.
        assert np.sqrt(np.mean(err**2)) < LAM / 50
    # The projection finds the truth's terms: (2, 2), (3, -1), (3, 3) of the path.
    k = 2 * np.pi / LAM
    got = dict(zip(res.terms, res.zernike_rad, strict=True))
    for nm in ((2, 2), (3, -1), (3, 3)):
        want = -k * {(2, 2): 0.4e-3, (3, -1): 0.3e-3, (3, 3): -0.25e-3}[nm]
        assert got[nm] == pytest.approx(want, abs=0.03)


def test_swapped_labels_give_the_twin(simulated):
    tel, maps = simulated
    right = retrieve_phase(tel, maps, starts=1)
    twin = retrieve_phase(tel, dataclasses.replace(maps, defocus_m=-maps.defocus_m), starts=1)
    parity = np.array([(-1) ** (n + 1) for n, _ in right.terms])
    order2up = np.array([n >= 2 for n, _ in right.terms])
    assert np.allclose(
        twin.zernike_rad[order2up], (parity * right.zernike_rad)[order2up], atol=0.02
    )
    assert twin.starts[0].final_misfit == pytest.approx(right.starts[0].final_misfit, rel=0.02)


def test_fitted_taper_is_the_truths(simulated):
    tel, maps = simulated  # Gaussian illumination of the description's 12 dB edge taper
    res = retrieve_phase(tel, maps, starts=1, taper_db="fit")
    assert res.taper_db == pytest.approx(tel.optics.edge_taper_db, abs=1.5)


def test_real_srt_maps_agree_with_oof_where_the_terms_are_not_radial():
    """The SRT maps: the retrieval converges and its non-radial terms of orders 3 and 5
    (the largest on this dish) are OOF's. The taper is the one the retrieval fits
    (9.1 dB; OOF's 9.3 dB): docs/oof.md, scripts/study_misell.py."""
    res = retrieve_phase(load_telescope("srt"), srt_maps(), starts=1, taper_db=9.0)
    assert res.converged
    # OOF order 5: K(3,-3) 0.327, K(3,-1) 0.618, K(5,-5) -0.195, K(5,-1) -0.252 rad, their
    # resampled sigmas 0.013. Measured here 0.358, 0.576, -0.178, -0.226.
    got = dict(zip(res.terms, res.zernike_rad, strict=True))
    oof = {(3, -3): 0.327, (3, -1): 0.618, (5, -5): -0.195, (5, -1): -0.252}
    for nm, value in oof.items():
        assert got[nm] == pytest.approx(value, abs=0.06), nm
    assert 0.3 < res.efficiency < 0.45  # OOF's: 0.35


def test_unwrapping_ties_the_pieces_cut_apart_by_the_legs():
    y, x = np.mgrid[-1:1:60j, -1:1:60j]
    mask = (x**2 + y**2 < 0.9) & (np.abs(x) > 0.05) & (np.abs(y) > 0.05)  # four pieces
    truth = 7 * x**2 + 4 * y - 3 * x * y
    got = _unwrap(np.angle(np.exp(1j * truth)), mask)
    d = (got - truth)[mask]
    assert np.std(d) < 1e-6


def test_refusals(simulated):
    tel, maps = simulated
    one = dataclasses.replace(maps, defocus_m=np.zeros(3))
    with pytest.raises(InputError, match="two or more maps at different defocus"):
        retrieve_phase(tel, one)
    with pytest.raises(InputError, match="starts"):
        retrieve_phase(tel, maps, starts=0)
    with pytest.raises(InputError, match="noise_draws"):  # one replica has no spread
        retrieve_phase(tel, maps, noise_draws=1)
    bent = dataclasses.replace(maps, u=maps.u * np.linspace(1, 1.3, len(maps.u)))
    with pytest.raises(InputError, match="evenly spaced"):
        retrieve_phase(tel, bent)


def test_cli_retrieve_json_and_strokes(tmp_path, capsys):
    from dishsurf.cli.main import main

    out = tmp_path / "strokes.csv"
    rc = main(
        [
            "holo",
            "retrieve",
            "--in-focus",
            str(FOCUS),
            "--minus",
            str(MINUS),
            "--plus",
            str(PLUS),
            "--starts",
            "1",
            "--noise-draws",
            "2",
            "--taper-db",
            "9",
            "--strokes",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["converged"] and doc["taper_db"] == 9.0
    assert len(doc["zernike_sigma_noise_rad"]) == len(doc["terms_nm"])
    assert doc["strokes"]["n_panel_samples"] > 1000
    lines = [ln for ln in out.read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(lines) > 1000  # the SRT's actuators, a header line
