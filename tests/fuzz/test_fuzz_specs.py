"""Command-line specs under mutations: ``--deform`` (parse_deformation), ``--motion-prior``."""

from __future__ import annotations

import numpy as np
import pytest
from _mutate import PROFILE, assert_one_line_naming, mutated_text
from hypothesis import given, settings
from hypothesis import strategies as st

from dishsurf.cli.measure import _motion_prior
from dishsurf.errors import InputError
from dishsurf.simulate.deformation import parse_deformation

DEFORM = (
    "normal:rms_mm=0.3,corr_m=15,n_modes=20",
    "tangential:rms_mm=0.2,corr_m=10,n_modes=20",
    "3d:rms_mm=0.2,corr_m=15,n_modes=20",
    "zernike:n=3,m=-1,rms_mm=0.5",
    "rigid:dx_mm=0.1,dy_mm=0,dz_mm=1,rx_arcsec=2,ry_arcsec=0,rz_arcsec=0,px_m=0,py_m=0,pz_m=1",
    "none",
)
DEFORM_KEYS = ("rms_mm", "corr_m", "n_modes", "n", "m", "dx_mm", "rx_arcsec", "px_m", "kind")
PRIORS = ("0.05,20,0.03,10", "0.05,20,0.03,10,0.01", "default", "fit", "none")


def _deform(specs):
    field = parse_deformation(specs, focal_length_m=4.8, radius_m=6.0, rng=np.random.default_rng(1))
    xyz = np.array([[1.0, 2.0, 0.26], [3.0, -1.0, 0.52]])
    du = field.displacement(xyz) if hasattr(field, "displacement") else None
    if du is not None:
        assert np.isfinite(du).all()


@pytest.mark.parametrize("seed", DEFORM)
@settings(PROFILE.__class__(PROFILE, max_examples=max(PROFILE.max_examples // 4, 30)))
@given(data=st.data())
def test_mutated_deformation_specs_are_refused_in_one_line(seed, data):
    spec = data.draw(mutated_text(seed), label="spec")
    try:
        _deform([spec])
    except InputError as exc:
        # The spec (or the key in it) is the place; the option name is the caller's.
        assert_one_line_naming(exc, "", fields=(repr(spec), *DEFORM_KEYS))


@pytest.mark.parametrize("seed", PRIORS)
@settings(PROFILE.__class__(PROFILE, max_examples=max(PROFILE.max_examples // 4, 30)))
@given(data=st.data())
def test_mutated_motion_priors_are_refused_in_one_line(seed, data):
    text = data.draw(mutated_text(seed), label="text")
    try:
        prior = _motion_prior(text)
    except InputError as exc:
        assert_one_line_naming(exc, "", fields=("--motion-prior", "rms", "length"))
    else:
        assert (
            prior in ("default", "fit", None)
            or np.isfinite([prior.normal_rms_m, prior.normal_length_m]).all()
        )


def test_a_huge_mode_count_is_refused():
    with pytest.raises(InputError, match="n_modes"):
        _deform(["normal:rms_mm=0.2,corr_m=10,n_modes=99999999999999999999"])


def test_an_absurd_rotation_is_refused():
    with pytest.raises(InputError, match="rx_arcsec"):
        _deform(["rigid:rx_arcsec=2e300"])
