"""JSON-ready descriptions of fields and patterns, and the fields rebuilt from them.

:func:`describe` turns any field of :mod:`dishsurf.structure.fields` (with its
patterns) into nested dicts ``{"kind": ..., "parameters": {...}}`` holding everything
needed to rebuild it, random modes included, for truth files and caches;
:func:`from_description` rebuilds the identical field. The load laws
(:mod:`dishsurf.structure.loads`) extend both with the loads themselves.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dishsurf.errors import InputError
from dishsurf.structure.fields import (
    FocalChange,
    NormalField,
    RigidMotion,
    ScaledField,
    SumField,
    TangentialField,
)
from dishsurf.structure.patterns import ConstantPattern, RandomSmoothPattern
from dishsurf.structure.zernike import ZernikePattern

__all__ = ["describe", "from_description"]


def _describe_pattern(p):
    if isinstance(p, ConstantPattern):
        return {"kind": "constant", "parameters": {"value": p.value}}
    if isinstance(p, ZernikePattern):
        params = {"n": p.n, "m": p.m, "radius_m": p.radius_m, "indexing": "(n, m)"}
        if p.centre_m != (0.0, 0.0):  # an off-axis aperture's; on axis the text is unchanged
            params["centre_m"] = list(p.centre_m)
        return {"kind": "zernike", "parameters": params}
    if isinstance(p, RandomSmoothPattern):
        return {
            "kind": "random_smooth",
            "parameters": {
                "correlation_length_m": p.correlation_length_m,
                "n_modes": int(p.phases_rad.size),
                "scale": p.scale,
                "wavevectors_per_m": p.wavevectors_per_m.tolist(),
                "phases_rad": p.phases_rad.tolist(),
            },
        }
    if dataclasses.is_dataclass(p):  # a user pattern: its own fields, best effort
        return {"kind": type(p).__name__, "parameters": _plain(dataclasses.asdict(p))}
    raise InputError(f"cannot describe pattern of type {type(p).__name__}")


def _plain(obj):
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def describe(field):
    """JSON-ready description ``{"kind": ..., "parameters": {...}}`` of a field.

    Everything needed to rebuild the identical field is included (the modes of random
    patterns too), so :func:`from_description` inverts it.

    Parameters
    ----------
    field : DeformationField
        The field.

    Returns
    -------
    dict
        Nested dicts, lists, str, int and float only.

    Examples
    --------
    >>> describe(SumField())
    {'kind': 'sum', 'parameters': {'fields': []}}
    """
    if isinstance(field, SumField):
        return {"kind": "sum", "parameters": {"fields": [describe(f) for f in field.fields]}}
    if isinstance(field, ScaledField):
        return {
            "kind": "scaled",
            "parameters": {"factor": field.factor, "field": describe(field.field)},
        }
    if isinstance(field, NormalField):
        return {
            "kind": "normal",
            "parameters": {
                "amplitude_m": field.amplitude_m,
                "focal_length_m": field.focal_length_m,
                "pattern": _describe_pattern(field.pattern),
            },
        }
    if isinstance(field, TangentialField):
        return {
            "kind": "tangential",
            "parameters": {
                "radial_amplitude_m": field.radial_amplitude_m,
                "radial_pattern": _describe_pattern(field.radial_pattern),
                "azimuthal_amplitude_m": field.azimuthal_amplitude_m,
                "azimuthal_pattern": _describe_pattern(field.azimuthal_pattern),
                "focal_length_m": field.focal_length_m,
            },
        }
    if isinstance(field, RigidMotion):
        return {
            "kind": "rigid",
            "parameters": {
                "translation_m": field.translation_m.tolist(),
                "rotation_rad": field.rotation_rad.tolist(),
                "pivot_m": field.pivot_m.tolist(),
            },
        }
    if dataclasses.is_dataclass(field):
        return {"kind": type(field).__name__, "parameters": _plain(dataclasses.asdict(field))}
    raise InputError(f"cannot describe field of type {type(field).__name__}")


def _pattern_from(d):
    kind, p = _kind_params(d)
    if kind == "constant":
        return ConstantPattern(p["value"])
    if kind == "zernike":
        centre = tuple(p.get("centre_m", (0.0, 0.0)))
        return ZernikePattern(int(p["n"]), int(p["m"]), p["radius_m"], centre_m=centre)
    if kind == "random_smooth":
        return RandomSmoothPattern(
            p["wavevectors_per_m"], p["phases_rad"], p["scale"], p["correlation_length_m"]
        )
    raise InputError(f"unknown pattern kind {kind!r}; accepted: constant, zernike, random_smooth")


def _kind_params(d):
    if not isinstance(d, dict) or "kind" not in d or not isinstance(d.get("parameters"), dict):
        raise InputError("a description must be a dict with 'kind' and 'parameters'")
    return d["kind"], d["parameters"]


def from_description(description):
    """Rebuild a field from :func:`describe` output (the built-in kinds).

    Parameters
    ----------
    description : dict
        As returned by :func:`describe` (possibly through JSON).

    Returns
    -------
    DeformationField

    Examples
    --------
    >>> from_description(describe(RigidMotion((1.0, 0.0, 0.0)))) == RigidMotion((1.0, 0, 0))
    True
    """
    kind, p = _kind_params(description)
    try:
        if kind == "sum":
            return SumField(tuple(from_description(f) for f in p["fields"]))
        if kind == "scaled":
            return ScaledField(from_description(p["field"]), p["factor"])
        if kind == "normal":
            return NormalField(
                p["amplitude_m"], _pattern_from(p["pattern"]), focal_length_m=p["focal_length_m"]
            )
        if kind == "tangential":
            return TangentialField(
                p["radial_amplitude_m"],
                _pattern_from(p["radial_pattern"]),
                p["azimuthal_amplitude_m"],
                _pattern_from(p["azimuthal_pattern"]),
                focal_length_m=p["focal_length_m"],
            )
        if kind == "rigid":
            return RigidMotion(p["translation_m"], p["rotation_rad"], p["pivot_m"])
        if kind == "FocalChange":  # described as a plain dataclass, by its class name
            return FocalChange(p["delta_f_m"], focal_length_m=p["focal_length_m"])
    except KeyError as err:
        raise InputError(f"description of kind {kind!r} lacks {err.args[0]!r}") from None
    raise InputError(
        f"unknown field kind {kind!r}; accepted: sum, scaled, normal, tangential, rigid, "
        "FocalChange"
    )
