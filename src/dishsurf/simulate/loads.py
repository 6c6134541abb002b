"""Load cases for synthetic truth: a telescope's summed loads, and loads jittered.

The load laws (gravity against elevation, temperature, wind, the unit gravity modes)
are the structure's physics and live in :mod:`dishsurf.structure.loads`; they are
imported here under their old names so that ``dishsurf.simulate.loads`` keeps working.
What only a truth needs stays here: :func:`load_case` sums the loads of one observing
condition for a :class:`~dishsurf.telescope.Telescope`, and :func:`perturbed` jitters
every coefficient of a field, for truth fields that lie outside the basis a
correction fits.

Examples
--------
>>> load = GravityLoad(36.3, 55.0, 45.0, hub_radius_m=6.0)
>>> load.deviation_rms_m(45.0)
0.0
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
from dishsurf.structure.loads import (
    STEEL_EXPANSION_PER_K,
    GravityLoad,
    RememberingField,
    ThermalLoad,
    WindLoad,
    describe,
    field_rms_m,
    from_description,
    unit_gravity_modes,
)
from dishsurf.validate import finite as _finite

__all__ = [
    "STEEL_EXPANSION_PER_K",
    "FocalChange",
    "GravityLoad",
    "RememberingField",
    "ThermalLoad",
    "WindLoad",
    "describe",
    "field_rms_m",
    "from_description",
    "load_case",
    "perturbed",
    "unit_gravity_modes",
]


def _non_negative(name, value):
    v = _finite(name, value)
    if v < 0:
        raise InputError(f"{name} must be non-negative, got {value!r}")
    return v


# ------------------------------------------------------------------------- load case


def load_case(
    tel,
    *,
    elevation_deg,
    delta_t_k=0.0,
    gradient_k_per_m=(0.0, 0.0),
    front_to_back_k=0.0,
    wind_m_s=0.0,
    wind_azimuth_deg=0.0,
    scale=1.0,
    seed=0,
):
    """The summed gravity, thermal and wind deformation of a telescope, default loads.

    Parameters
    ----------
    tel : Telescope
        Its optics (focal length, diameter, hub) and frame (rigging elevation, which
        end of the elevation axis raises the elevation) are used.
    elevation_deg : float, deg
        Elevation, 0-90.
    delta_t_k : float, K
        Uniform temperature change.
    gradient_k_per_m : (2,) float, K/m
        Temperature gradient across the aperture.
    front_to_back_k : float, K
        Front-to-back temperature difference.
    wind_m_s : float, m/s
        Wind speed.
    wind_azimuth_deg : float, deg
        Azimuth of the windward edge in the aperture plane.
    scale : float
        Factor on the whole field.
    seed : int
        Seed of the random gravity residual.

    Returns
    -------
    ScaledField
        ``scale`` times the sum of gravity, thermal and wind fields.
    """
    f = tel.optics.focal_length_m
    r = tel.optics.diameter_m / 2.0
    gravity = GravityLoad(
        f,
        r,
        tel.frame.rigging_elevation_deg,
        hub_radius_m=tel.optics.hub_radius_m,
        seed=seed,
        x_axis_raises_elevation=tel.frame.x_axis_raises_elevation,
    )
    fields = (
        gravity.at(elevation_deg),
        ThermalLoad(f, r).at(
            delta_t_k, gradient_k_per_m=gradient_k_per_m, front_to_back_k=front_to_back_k
        ),
        WindLoad(f, r).at(wind_m_s, wind_azimuth_deg),
    )
    return ScaledField(SumField(fields), _finite("scale", scale))


# ------------------------------------------------------------------------ perturbed


def perturbed(field, *, fraction=0.2, rng):
    """The same field with every coefficient multiplied by ``1 + u``, ``|u| <= fraction``.

    Coefficients are the amplitudes of normal and tangential fields, the focal change
    and each component of rigid translations and rotations; ``u`` is uniform in
    ``[-fraction, fraction]``, drawn in the order the field tree is walked. Patterns
    (random modes included) and scale factors are kept.

    Parameters
    ----------
    field : DeformationField
        A field built from the kinds of this module and of
        :mod:`dishsurf.simulate.deformation`.
    fraction : float
        Largest relative change, 0-1.
    rng : numpy.random.Generator or int
        Source (or seed) of the perturbations.

    Returns
    -------
    DeformationField
        A field of the same structure.

    Examples
    --------
    >>> f = perturbed(FocalChange(1e-3, focal_length_m=10.0), fraction=0.1, rng=0)
    >>> bool(0.9e-3 <= f.delta_f_m <= 1.1e-3)
    True
    """
    frac = _non_negative("fraction", fraction)
    if frac > 1:
        raise InputError(f"fraction must be within 0-1, got {fraction!r}")
    if isinstance(rng, int | np.integer) and not isinstance(rng, bool):
        rng = np.random.default_rng(int(rng))
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng must be a numpy.random.Generator or a seed, got {type(rng)}")

    def jitter(size=None):
        return 1.0 + rng.uniform(-frac, frac, size)

    def walk(f):
        if isinstance(f, SumField):
            return SumField(tuple(walk(g) for g in f.fields))
        if isinstance(f, ScaledField):
            return ScaledField(walk(f.field), f.factor)
        if isinstance(f, FocalChange):
            return FocalChange(f.delta_f_m * jitter(), focal_length_m=f.focal_length_m)
        if isinstance(f, NormalField):
            return dataclasses.replace(f, amplitude_m=f.amplitude_m * jitter())
        if isinstance(f, TangentialField):
            return dataclasses.replace(
                f,
                radial_amplitude_m=f.radial_amplitude_m * jitter(),
                azimuthal_amplitude_m=f.azimuthal_amplitude_m * jitter(),
            )
        if isinstance(f, RigidMotion):
            return RigidMotion(f.translation_m * jitter(3), f.rotation_rad * jitter(3), f.pivot_m)
        raise InputError(f"cannot perturb field of type {type(f).__name__}")

    return walk(field)
