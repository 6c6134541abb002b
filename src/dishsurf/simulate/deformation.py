"""Deformation fields for synthetic truth: random draws and command-line specs.

The fields themselves (normal, tangential, rigid, sums; patterns, Zernike terms,
descriptions) are the structure's physics and live in :mod:`dishsurf.structure`; they
are imported here under their old names so that ``dishsurf.simulate.deformation``
keeps working. What only a truth needs stays here: :func:`random_smooth_field` draws
a smooth random deformation, and :func:`parse_deformation` builds a field from short
text specs for ``dishsurf simulate``.

Random fields are normalised on a fixed sample of the aperture,
:func:`~dishsurf.structure.patterns.normalisation_sample`, so their RMS there is the
requested value to rounding.
"""

from __future__ import annotations

import math

import numpy as np

from dishsurf.errors import InputError
from dishsurf.structure.description import describe, from_description
from dishsurf.structure.fields import (
    DeformationField,
    NormalField,
    RigidMotion,
    ScaledField,
    SumField,
    TangentialField,
    in_surface_component,
    normal_component,
    rotation_matrix,
    tangent_frame,
)
from dishsurf.structure.patterns import (
    ConstantPattern,
    RandomSmoothPattern,
    ScalarPattern,
    normalisation_sample,
)
from dishsurf.structure.zernike import ZernikePattern
from dishsurf.validate import finite as _finite
from dishsurf.validate import positive as _positive

__all__ = [
    "ConstantPattern",
    "DeformationField",
    "NormalField",
    "RandomSmoothPattern",
    "RigidMotion",
    "ScalarPattern",
    "ScaledField",
    "SumField",
    "TangentialField",
    "ZernikePattern",
    "describe",
    "from_description",
    "in_surface_component",
    "normal_component",
    "normalisation_sample",
    "parse_deformation",
    "random_smooth_field",
    "rotation_matrix",
    "tangent_frame",
]

_ARCSEC = math.pi / (180.0 * 3600.0)
_MM = 1e-3


def random_smooth_field(
    rng,
    *,
    rms_m,
    correlation_length_m,
    radius_m,
    focal_length_m,
    components="normal",
    n_modes=200,
    inner_radius_m=0.0,
):
    """A smooth random deformation with a Gaussian covariance.

    Each scalar pattern is a :class:`RandomSmoothPattern`: random Fourier features with
    wavevectors ``k ~ N(0, I / L**2)`` (the spectrum of the covariance
    ``exp(-|d|**2 / (2 L**2))`` in the aperture plane, correlation ``exp(-1/2)`` at
    ``|d| = L``), phases uniform in ``[0, 2 pi)``; deterministic for a given ``rng``
    state and evaluable anywhere. Patterns are scaled on :func:`normalisation_sample`
    (RMS about zero, the mean not removed) so that, on that sample:

    * ``"normal"``: the RMS of the normal displacement is ``rms_m``;
    * ``"tangential"``: the RMS of the in-surface displacement magnitude is ``rms_m``,
      split equally (``rms_m / sqrt 2`` each) between independent radial and azimuthal
      patterns;
    * ``"3d"``: both of the above, independent, each at ``rms_m`` (so the RMS of the
      3-D magnitude is ``sqrt(2) rms_m``).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the modes.
    rms_m : float, m
        RMS of each component set, as above.
    correlation_length_m : float, m
        ``L`` of the covariance.
    radius_m : float, m
        Outer radius of the aperture the RMS is taken over.
    focal_length_m : float, m
        Focal length of the design paraboloid (for the normals and tangents).
    components : {"normal", "tangential", "3d"}
        Which displacement components the field has.
    n_modes : int
        Fourier features per scalar pattern.
    inner_radius_m : float, m
        Inner (hub) radius of the aperture the RMS is taken over.

    Returns
    -------
    NormalField, TangentialField or SumField
        ``"3d"`` gives ``SumField((normal, tangential))``.
    """
    rms = _finite("rms_m", rms_m)
    if rms < 0:
        raise InputError(f"rms_m must be non-negative, got {rms_m!r}")
    if components not in ("normal", "tangential", "3d"):
        raise InputError(f"components must be 'normal', 'tangential' or '3d', got {components!r}")
    f = _positive("focal_length_m", focal_length_m)

    def draw():
        return RandomSmoothPattern.draw(
            rng,
            correlation_length_m=correlation_length_m,
            radius_m=radius_m,
            n_modes=n_modes,
            inner_radius_m=inner_radius_m,
        )

    parts = []
    if components in ("normal", "3d"):
        parts.append(NormalField(rms, draw(), focal_length_m=f))
    if components in ("tangential", "3d"):
        half = rms / math.sqrt(2.0)
        parts.append(TangentialField(half, draw(), half, draw(), focal_length_m=f))
    return parts[0] if len(parts) == 1 else SumField(tuple(parts))


# ------------------------------------------------------------------ text specs


# kind -> (required keys, optional keys with defaults)
_SPEC_KEYS = {
    "none": ((), {}),
    "normal": (("rms_mm", "corr_m"), {"n_modes": 200}),
    "tangential": (("rms_mm", "corr_m"), {"n_modes": 200}),
    "3d": (("rms_mm", "corr_m"), {"n_modes": 200}),
    "zernike": (("n", "m", "rms_mm"), {}),
    "rigid": (
        (),
        {
            "dx_mm": 0.0,
            "dy_mm": 0.0,
            "dz_mm": 0.0,
            "rx_arcsec": 0.0,
            "ry_arcsec": 0.0,
            "rz_arcsec": 0.0,
            "px_m": 0.0,
            "py_m": 0.0,
            "pz_m": 0.0,
        },
    ),
}
_INT_KEYS = {"n", "m", "n_modes"}
# What a reflector's deformation can be: beyond these a value is a typo or a unit
# mistake (and 1e300 arcsec overflows, 1e20 modes exhaust memory).
_RANGES = {
    "n_modes": (1, 1000),
    "rms_mm": (-math.inf, 1000.0),  # a negative one is refused below, by name
    "corr_m": (1e-3, 1e4),
    "n": (0, 30),
    "m": (-30, 30),
    **{f"d{a}_mm": (-1e4, 1e4) for a in "xyz"},
    **{f"r{a}_arcsec": (-36000.0, 36000.0) for a in "xyz"},
    **{f"p{a}_m": (-1e4, 1e4) for a in "xyz"},
}


def _parse_one(spec):
    if not isinstance(spec, str):
        raise InputError(f"deformation spec must be a string, got {spec!r}")
    kind, _, rest = spec.strip().partition(":")
    kind = kind.strip().lower()
    if kind not in _SPEC_KEYS:
        raise InputError(
            f"unknown deformation kind {kind!r} in {spec!r}; accepted: {', '.join(_SPEC_KEYS)}"
        )
    required, optional = _SPEC_KEYS[kind]
    accepted = (*required, *optional)
    values = dict(optional)
    seen = set()
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, text = (s.strip() for s in item.partition("="))
        if key not in accepted:
            raise InputError(
                f"unknown key {key!r} for {kind!r} in {spec!r}; "
                f"accepted: {', '.join(accepted) or 'none'}"
            )
        if not eq or not text:
            raise InputError(f"key {key!r} in {spec!r} needs a value, as {key}=VALUE")
        if key in seen:
            raise InputError(f"key {key!r} given twice in {spec!r}")
        seen.add(key)
        try:
            values[key] = int(text) if key in _INT_KEYS else float(text)
        except ValueError:
            kind_of = "an integer" if key in _INT_KEYS else "a number"
            raise InputError(f"{key} in {spec!r} must be {kind_of}, got {text!r}") from None
        if not math.isfinite(values[key]):
            raise InputError(f"{key} in {spec!r} must be finite, got {text!r}")
        low, high = _RANGES.get(key, (-math.inf, math.inf))
        if not low <= values[key] <= high:
            raise InputError(f"{key}={text} in {spec!r}: expected {low:g} to {high:g}")
    missing = [k for k in required if k not in seen]
    if missing:
        raise InputError(f"{kind!r} in {spec!r} needs {', '.join(missing)}")
    if "rms_mm" in values and values["rms_mm"] < 0:
        raise InputError(f"rms_mm in {spec!r} must be non-negative")
    return kind, values


def parse_deformation(specs, *, focal_length_m, radius_m, rng):
    """Build a field from command-line specs ``KIND[:key=value,...]``.

    Kinds and keys (units in the key names; unlisted keys default as shown):

    * ``none``: no deformation;
    * ``normal:rms_mm=0.3,corr_m=15[,n_modes=200]``: random normal field;
    * ``tangential:rms_mm=0.2,corr_m=15[,n_modes=200]``: random in-surface field;
    * ``3d:rms_mm=0.2,corr_m=15[,n_modes=200]``: both (see :func:`random_smooth_field`);
    * ``zernike:n=2,m=0,rms_mm=0.5``: a normal :class:`ZernikePattern` over ``radius_m``
      ((n, m) index, signed m) with that RMS over the disc;
    * ``rigid:dx_mm=0,dy_mm=0,dz_mm=1,rx_arcsec=0,ry_arcsec=0,rz_arcsec=0[,px_m,py_m,pz_m]``:
      a :class:`RigidMotion`, rotation vector in arcsec, pivot (default the vertex) in m.

    Parameters
    ----------
    specs : list of str
        The specs, added together; an empty list is no deformation.
    focal_length_m : float, m
        Focal length of the design paraboloid.
    radius_m : float, m
        Aperture radius (random-field normalisation and Zernike disc).
    rng : numpy.random.Generator
        Source of the random fields, drawn in the order of the specs.

    Returns
    -------
    DeformationField
        The single field when one spec is given, else a :class:`SumField`.

    Examples
    --------
    >>> f = parse_deformation(["rigid:dz_mm=1"], focal_length_m=5.0, radius_m=3.0,
    ...                       rng=np.random.default_rng(0))
    >>> f.translation_m.tolist()
    [0.0, 0.0, 0.001]
    """
    if isinstance(specs, str):
        raise InputError("specs must be a list of strings, not one string")
    f = _positive("focal_length_m", focal_length_m)
    radius = _positive("radius_m", radius_m)
    parsed = [_parse_one(s) for s in specs]  # all checked before any random draw
    if parsed and not isinstance(rng, np.random.Generator):
        raise InputError(f"rng must be a numpy.random.Generator, got {type(rng)}")
    fields = []
    for kind, v in parsed:
        if kind == "none":
            continue
        if kind in ("normal", "tangential", "3d"):
            fields.append(
                random_smooth_field(
                    rng,
                    rms_m=v["rms_mm"] * _MM,
                    correlation_length_m=v["corr_m"],
                    radius_m=radius,
                    focal_length_m=f,
                    components=kind,
                    n_modes=v["n_modes"],
                )
            )
        elif kind == "zernike":
            pattern = ZernikePattern(v["n"], v["m"], radius)
            fields.append(NormalField(v["rms_mm"] * _MM, pattern, focal_length_m=f))
        else:  # rigid
            fields.append(
                RigidMotion(
                    translation_m=[v["dx_mm"] * _MM, v["dy_mm"] * _MM, v["dz_mm"] * _MM],
                    rotation_rad=[
                        v["rx_arcsec"] * _ARCSEC,
                        v["ry_arcsec"] * _ARCSEC,
                        v["rz_arcsec"] * _ARCSEC,
                    ],
                    pivot_m=[v["px_m"], v["py_m"], v["pz_m"]],
                )
            )
    return fields[0] if len(fields) == 1 else SumField(tuple(fields))
