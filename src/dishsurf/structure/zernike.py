"""Zernike polynomials on the aperture disc, (n, m) indexed, unit RMS (Noll's normalisation).

:class:`ZernikePattern` is a scalar pattern (``values(x_m, y_m)``) that
:class:`~dishsurf.structure.fields.NormalField` and
:class:`~dishsurf.structure.fields.TangentialField` multiply by an amplitude: the
low-order shapes of the load laws and the Zernike modes a solver fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError
from dishsurf.validate import positive as _positive

__all__ = ["ZernikePattern"]


def _radial_coefficients(n, m):
    # R_n^m(rho) = sum_k (-1)^k (n-k)! / (k! ((n+m)/2-k)! ((n-m)/2-k)!) rho^(n-2k),
    # in exact integers so that high orders do not lose digits to the factorials.
    return [
        (
            (-1) ** k
            * math.factorial(n - k)
            // (
                math.factorial(k)
                * math.factorial((n + m) // 2 - k)
                * math.factorial((n - m) // 2 - k)
            ),
            n - 2 * k,
        )
        for k in range((n - m) // 2 + 1)
    ]


@dataclass(frozen=True)
class ZernikePattern:
    """A Zernike polynomial on the aperture disc, (n, m) indexed, unit RMS on the disc.

    ``Z = sqrt(n + 1) R_n^|m|(rho)`` for ``m = 0`` and
    ``sqrt(2 (n + 1)) R_n^|m|(rho) cos(m theta)`` (``m > 0``) or ``sin(|m| theta)``
    (``m < 0``), with ``rho = r / radius_m`` and ``theta`` the azimuth from +x toward +y.
    This is Noll's normalisation (mean of ``Z**2`` over the disc is 1, distinct modes
    orthogonal) with the plain (n, m) index: ``(0, 0)`` piston, ``(1, 1)`` tilt about y,
    ``(2, 0)`` defocus, ``(2, 2)`` astigmatism. Beyond the disc the polynomial is
    evaluated as it is (extrapolated).

    Parameters
    ----------
    n : int
        Radial order, ``n >= 0``.
    m : int
        Signed azimuthal order, ``|m| <= n`` and ``n - |m|`` even.
    radius_m : float, m
        Radius of the disc the polynomial is defined on.
    centre_m : (float, float), m
        Centre of the disc in the aperture plane (an off-axis aperture's centre in
        the parent's frame); ``rho`` and ``theta`` are taken about it.

    Examples
    --------
    >>> float(ZernikePattern(2, 0, 1.0).values(1.0, 0.0)) == math.sqrt(3.0)
    True
    """

    n: int
    m: int
    radius_m: float
    centre_m: tuple = (0.0, 0.0)

    def __post_init__(self):
        n, m = self.n, self.m
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in (n, m)):
            raise InputError(f"Zernike n and m must be integers, got n={n!r}, m={m!r}")
        if n < 0 or abs(m) > n or (n - abs(m)) % 2:
            raise InputError(f"Zernike needs n >= 0, |m| <= n, n - |m| even; got n={n}, m={m}")
        object.__setattr__(self, "n", int(n))
        object.__setattr__(self, "m", int(m))
        object.__setattr__(self, "radius_m", _positive("radius_m", self.radius_m))
        c = np.asarray(self.centre_m, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise InputError(
                f"Zernike centre_m must be two finite numbers (m), got {self.centre_m!r}"
            )
        object.__setattr__(self, "centre_m", (float(c[0]), float(c[1])))

    def values(self, x_m, y_m):
        """Pattern value at aperture positions.

        Parameters
        ----------
        x_m, y_m : array_like, m
            Aperture positions (broadcast together).

        Returns
        -------
        ndarray
            The normalised Zernike polynomial there.
        """
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        if self.centre_m != (0.0, 0.0):
            x, y = x - self.centre_m[0], y - self.centre_m[1]
        rho = np.hypot(x, y) / self.radius_m
        am = abs(self.m)
        radial = np.zeros_like(rho)
        for coef, power in _radial_coefficients(self.n, am):
            radial = radial + coef * rho**power
        if self.m == 0:
            return math.sqrt(self.n + 1.0) * radial
        theta = np.arctan2(y, x)
        angular = np.cos(am * theta) if self.m > 0 else np.sin(am * theta)
        return math.sqrt(2.0 * (self.n + 1.0)) * radial * angular
