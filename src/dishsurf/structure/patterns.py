"""Scalar patterns on the aperture plane: what displacement fields multiply by an amplitude.

A *pattern* is a frozen dataclass with ``values(x_m, y_m) -> ndarray``: a scalar
function on the aperture plane, dimensionless. :class:`ConstantPattern` is a piston;
:class:`RandomSmoothPattern` is one fixed draw of a smooth random function (random
Fourier features of a Gaussian covariance), evaluable anywhere. The Zernike
polynomials are in :mod:`dishsurf.structure.zernike`.

Random patterns are normalised on a fixed sample of the aperture,
:func:`normalisation_sample`, so their RMS there is the requested value to rounding.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dishsurf.errors import InputError
from dishsurf.validate import finite as _finite
from dishsurf.validate import positive as _positive

__all__ = [
    "ConstantPattern",
    "RandomSmoothPattern",
    "ScalarPattern",
    "normalisation_sample",
]

# Size of the fixed aperture sample the random fields are normalised on: dense enough
# that the RMS on a fresh sample agrees to well under 1 % for L >= radius / 20.
_NORMALISATION_POINTS = 20_000
# Rows evaluated at once by the random pattern, to bound its (rows, modes) buffers
# (26 MB at 200 modes). Not smaller: freeing buffers that size raises glibc's mmap
# threshold, so the renderer's MB-sized temporaries then come from the heap; with
# 1024 rows the demo's background draw took 1.6x as long, in page faults.
_CHUNK = 16_384
# The cosines are most of what a scenario's truth costs, and it asks for the same ones
# more than once: a random response is normalised on the aperture sample and its RMS
# is then taken there again, and every load case visits the targets and actuators.
# The last few sums are kept, keyed by a digest of the modes and the points; larger
# inputs than this are not.
_MEMO_POINTS = 100_000
_MEMO_ENTRIES = 16
_memo: OrderedDict[bytes, np.ndarray] = OrderedDict()
_memo_lock = threading.Lock()


@runtime_checkable
class ScalarPattern(Protocol):
    """Anything with ``values(x_m, y_m) -> ndarray``: a dimensionless aperture function."""

    def values(self, x_m, y_m) -> np.ndarray:
        """Pattern value at aperture positions ``x_m, y_m`` (broadcast), dimensionless."""
        ...


def _check_pattern(pattern):
    if not isinstance(pattern, ScalarPattern):
        raise InputError(f"pattern must have a values(x_m, y_m) method, got {type(pattern)}")


def normalisation_sample(radius_m, *, inner_radius_m=0.0, n=_NORMALISATION_POINTS):
    """The fixed, equal-area sample of the aperture that random fields are scaled on.

    A sunflower (Vogel) spiral: point ``i`` at radius
    ``sqrt(r_in**2 + (R**2 - r_in**2) (i + 1/2) / n)`` and azimuth ``i`` times the golden
    angle, so every point stands for the same area of the annulus.

    Parameters
    ----------
    radius_m : float, m
        Outer radius ``R`` of the aperture.
    inner_radius_m : float, m
        Inner radius ``r_in`` (the hub); 0 for the full disc.
    n : int
        Number of points.

    Returns
    -------
    x_m, y_m : (n,) ndarray, m

    Examples
    --------
    >>> x, y = normalisation_sample(2.0, n=100)
    >>> bool(np.hypot(x, y).max() < 2.0)
    True
    """
    big = _positive("radius_m", radius_m)
    small = _finite("inner_radius_m", inner_radius_m)
    if not 0.0 <= small < big:
        raise InputError(f"inner_radius_m must be in [0, radius_m), got {inner_radius_m!r}")
    if int(n) != n or n < 1:
        raise InputError(f"n must be a positive integer, got {n!r}")
    i = np.arange(int(n), dtype=float)
    r = np.sqrt(small * small + (big * big - small * small) * (i + 0.5) / n)
    theta = i * math.pi * (3.0 - math.sqrt(5.0))
    return r * np.cos(theta), r * np.sin(theta)


@dataclass(frozen=True)
class ConstantPattern:
    """The same value everywhere (a piston when used in a :class:`NormalField`).

    Parameters
    ----------
    value : float
        The value, dimensionless.
    """

    value: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "value", _finite("value", self.value))

    def values(self, x_m, y_m):
        """Pattern value at aperture positions.

        Parameters
        ----------
        x_m, y_m : array_like, m
            Aperture positions (broadcast together).

        Returns
        -------
        ndarray
            ``value`` in the broadcast shape.
        """
        x, _ = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        return np.full(x.shape, self.value)


@dataclass(frozen=True, eq=False)
class RandomSmoothPattern:
    """A smooth random function by random Fourier features (Gaussian covariance).

    ``f(x) = scale * sqrt(2 / M) * sum_j cos(k_j . x + phi_j)`` over ``M`` modes. With
    ``k_j ~ N(0, I / L**2)`` (the spectrum of the covariance below) and ``phi_j``
    uniform in ``[0, 2 pi)``, the unscaled function has zero mean and covariance
    ``E f(x) f(x + d) = exp(-|d|**2 / (2 L**2))`` over the ensemble; at ``|d| = L``
    the correlation is ``exp(-1/2) ~= 0.61``. One draw is a fixed, deterministic
    function evaluable anywhere. Build it with :meth:`draw`.

    Parameters
    ----------
    wavevectors_per_m : (M, 2) array_like, rad/m
        The ``k_j``.
    phases_rad : (M,) array_like, rad
        The ``phi_j``.
    scale : float
        Overall factor (set by :meth:`draw` to give unit RMS on the normalisation sample).
    correlation_length_m : float, m
        The ``L`` the wavevectors were drawn for (kept for descriptions).
    """

    wavevectors_per_m: np.ndarray
    phases_rad: np.ndarray
    scale: float = 1.0
    correlation_length_m: float = math.nan

    def __post_init__(self):
        k = np.array(self.wavevectors_per_m, dtype=float)
        p = np.array(self.phases_rad, dtype=float)
        if k.ndim != 2 or k.shape[1] != 2 or k.shape[0] < 1:
            raise InputError(f"wavevectors_per_m must have shape (M, 2), got {k.shape}")
        if p.shape != (k.shape[0],):
            raise InputError(f"phases_rad must have shape ({k.shape[0]},), got {p.shape}")
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(p))):
            raise InputError("wavevectors_per_m and phases_rad must be finite")
        k.flags.writeable = False
        p.flags.writeable = False
        object.__setattr__(self, "wavevectors_per_m", k)
        object.__setattr__(self, "phases_rad", p)
        object.__setattr__(self, "scale", _finite("scale", self.scale))
        object.__setattr__(self, "correlation_length_m", float(self.correlation_length_m))

    @classmethod
    def draw(cls, rng, *, correlation_length_m, radius_m, n_modes=200, inner_radius_m=0.0):
        """Draw one pattern, scaled to unit RMS on :func:`normalisation_sample`.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the modes (``2 M`` normals then ``M`` uniforms are drawn).
        correlation_length_m : float, m
            ``L`` of the Gaussian covariance.
        radius_m : float, m
            Outer radius of the aperture the RMS is taken over.
        n_modes : int
            Number of Fourier features ``M``.
        inner_radius_m : float, m
            Inner radius of the aperture the RMS is taken over.

        Returns
        -------
        RandomSmoothPattern
        """
        if not isinstance(rng, np.random.Generator):
            raise InputError(f"rng must be a numpy.random.Generator, got {type(rng)}")
        length = _positive("correlation_length_m", correlation_length_m)
        if int(n_modes) != n_modes or n_modes < 1:
            raise InputError(f"n_modes must be a positive integer, got {n_modes!r}")
        x, y = normalisation_sample(radius_m, inner_radius_m=inner_radius_m)
        k = rng.standard_normal((int(n_modes), 2)) / length
        phases = rng.uniform(0.0, 2.0 * math.pi, int(n_modes))
        raw = cls(k, phases, 1.0, length)
        rms = float(np.sqrt(np.mean(raw.values(x, y) ** 2)))
        if not rms > 0:  # every mode at a node of every sample point: vanishingly rare
            raise InputError("random pattern vanished on the aperture; draw again")
        return cls(k, phases, 1.0 / rms, length)

    def values(self, x_m, y_m):
        """Pattern value at aperture positions.

        Parameters
        ----------
        x_m, y_m : array_like, m
            Aperture positions (broadcast together).

        Returns
        -------
        ndarray
            The random function there.
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        sums = _cosine_sums(self.wavevectors_per_m, self.phases_rad, x.ravel(), y.ravel())
        factor = self.scale * math.sqrt(2.0 / self.phases_rad.size)
        return (factor * sums).reshape(x.shape)


def _cosine_sums(wavevectors, phases, x, y):
    """``sum_j cos(k_j . (x, y) + phi_j)`` at each point (flat ``x, y``), remembered."""
    key = None
    if x.size <= _MEMO_POINTS:
        digest = hashlib.blake2b(digest_size=20)
        digest.update(np.array([len(phases), x.size], dtype=np.int64).tobytes())
        for part in (wavevectors, phases, x, y):
            digest.update(np.ascontiguousarray(part).tobytes())
        key = digest.digest()
        with _memo_lock:
            if key in _memo:
                _memo.move_to_end(key)
                return _memo[key]
    kx, ky = wavevectors[:, 0], wavevectors[:, 1]
    sums = np.empty(x.shape)
    arg = np.empty((min(_CHUNK, x.size), len(phases)))
    term = np.empty_like(arg)
    for start in range(0, x.size, _CHUNK):
        sl = slice(start, start + _CHUNK)
        a, t = arg[: len(x[sl])], term[: len(x[sl])]
        np.multiply(x[sl, None], kx, out=a)
        np.multiply(y[sl, None], ky, out=t)
        a += t
        a += phases
        np.cos(a, out=a)
        a.sum(axis=1, out=sums[sl])
    if key is not None:
        sums.flags.writeable = False
        with _memo_lock:
            _memo[key] = sums
            while len(_memo) > _MEMO_ENTRIES:
                _memo.popitem(last=False)
    return sums
