"""Out-of-focus (OOF) holography: the aperture phase from three power beam maps.

Model (time convention and ``(u, v)`` of :mod:`dishsurf.holography.beammap`): for map
``d`` with the subreflector (or feed) moved by ``dz_d`` along +z,

    A_d(x, y) = a(r) open(x, y) exp(j [phi(x, y) - k dz_d axial(r)]),
    phi = sum_j K_j Z_j(x / R, y / R)          (rad; Z unit RMS, Noll normalised),
    P_d(u, v) = s_d |sum A_d exp(+j k (u x + v y)) dx dy|^2 / peak + b_d,

with ``axial = (1 - a^2) / (1 + a^2) + (1 - b^2) / (1 + b^2)``, ``a = r / 2F``,
``b = r / 2F_eff`` (:func:`dishsurf.simulate.beams.excess_path_m`), ``open`` the
description's blockage (hub, subreflector, leg shadows; evaluated once), ``a(r)`` a
Gaussian taper ``10^(-T rho^2 / 20)`` with the edge taper ``T`` (dB) free (or fixed),
``s_d`` a scale and ``b_d`` a baseline per map (the real maps have a floor). The far
field is a *direct DFT at the map's samples*: the maps are regular rasters, so it is
two small matrix products per map (``E_v A E_u^T``), exact at every sample (no
interpolation); :func:`beam_by_fft` is the zero-padded FFT that gives the same
values where its grid meets the map's (tests/holography/test_oof.py).

Each map is min-max normalised and every pixel weighs the same (the peer's residual
definition, so that residuals compare). Orders step 1 -> N: order ``n`` fits all
Zernike terms ``(n', m)`` with ``1 <= n' <= n`` (piston does nothing to a power map),
started from order ``n - 1``'s answer.

Sign: a power map cannot tell ``A(x, y)`` from ``conj(A(-x, -y))``. That twin has the
phase ``-phi(-x, -y)`` and the defocus term negated; so the twin surface fits the maps
with the labels minus / plus swapped equally well. The defocus sign is the data's.

Surface: the path error is ``dL = -phi / k`` and the normal deviation (toward the
focus > 0) ``dn = -dL / (2 cos alpha) = phi lambda sqrt(1 + a^2) / (4 pi)`` with the
primary's focal length ``F``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from dishsurf.errors import InputError
from dishsurf.holography.aperture import require_on_axis
from dishsurf.holography.beammap import C_M_PER_S
from dishsurf.holography.blas_threads import one_blas_thread
from dishsurf.structure.zernike import ZernikePattern

__all__ = [
    "OofFit",
    "OofMaps",
    "band_limit_cycles_per_rad",
    "band_split",
    "beam_by_fft",
    "fit_oof",
    "leave_one_map_out",
    "noise_part",
    "noise_sigma",
    "order_rms",
    "peer_surface_rms",
    "predict_map",
    "to_pyoof_coefficients",
    "zernike_terms",
]

_TAPER_BOUNDS_DB = (0.0, 40.0)
_MIN_OUT_OF_BAND = 0.05  # the spectrum's least fraction beyond the band for a noise sigma
_K_BOUND_RAD = 20.0


def zernike_terms(order):
    """The ``(n, m)`` of orders 1..``order`` (no piston), n then m ascending."""
    return [(n, m) for n in range(1, order + 1) for m in range(-n, n + 1, 2)]


def to_pyoof_coefficients(terms, coeffs_rad):
    """The coefficients in pyoof's convention: the same phase map, in waves.

    pyoof (``pyoof.zernike.U(n, l, rho, theta)``, ``pyoof.aperture``) writes the phase
    as ``phi = 2 pi sum K(n, l) U(n, l)`` with Born & Wolf's *unnormalised* circle
    polynomials ``U = R_n^|l|(rho) cos(l theta)`` (``l >= 0``) or ``sin(|l| theta)``
    (``l < 0``), ``R_n^|l|(1) = 1``, ``rho = r / pr``, ``theta = arctan2(y, x)``; its
    ``K`` are in wavelengths of path. Here ``Z_nm = N_nm U(n, m)`` with Noll's
    ``N = sqrt(n + 1)`` (``m = 0``) or ``sqrt(2 (n + 1))``, so
    ``K_pyoof(n, m) = K(n, m) N_nm / (2 pi)``. Linear: sigmas convert the same way.

    Parameters
    ----------
    terms : list of (n, m)
        The Zernike terms.
    coeffs_rad : (n_terms,) array_like, rad
        Their coefficients (or sigmas) in this module's convention.

    Returns
    -------
    (n_terms,) ndarray, waves
    """
    c = np.asarray(coeffs_rad, float)
    if c.shape != (len(terms),):
        raise InputError(f"{c.shape} coefficients for {len(terms)} terms, expected one each")
    norm = np.array([math.sqrt((n + 1.0) * (1 if m == 0 else 2)) for n, m in terms])
    return c * norm / (2.0 * np.pi)


@dataclass(frozen=True)
class OofMaps:
    """Three power maps on one regular raster.

    Attributes
    ----------
    u, v : (n_u,), (n_v,) ndarray, rad (direction cosines)
    power : (3, n_v, n_u) ndarray
        Maps at ``defocus_m`` (minus, in focus, plus order as given).
    defocus_m : (3,) ndarray, m
        Axial subreflector (feed) offset of each map along +z.
    frequency_hz : float, Hz
    """

    u: np.ndarray
    v: np.ndarray
    power: np.ndarray
    defocus_m: np.ndarray
    frequency_hz: float

    def __post_init__(self):
        p = np.asarray(self.power, float)
        if p.ndim != 3 or p.shape[1:] != (len(self.v), len(self.u)):
            raise InputError(f"power maps of shape {p.shape}, expected (k, n_v, n_u) on u, v")
        if not np.all(np.isfinite(p)):
            raise InputError("a power map holds a value that is not finite, expected numbers")
        if len(self.defocus_m) != p.shape[0]:
            raise InputError(f"{len(self.defocus_m)} defocus values for {p.shape[0]} maps")
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0):
            raise InputError(f"frequency {self.frequency_hz!r} Hz, expected > 0")
        object.__setattr__(self, "power", p)
        object.__setattr__(self, "defocus_m", np.asarray(self.defocus_m, float))

    @property
    def normalised(self):
        """Each map min-max normalised to 0..1."""
        p = self.power
        lo = p.min(axis=(1, 2), keepdims=True)
        hi = p.max(axis=(1, 2), keepdims=True)
        if np.any(hi <= lo):
            raise InputError("a power map is constant, expected a beam")
        return (p - lo) / (hi - lo)


class _Model:
    """The forward model on one aperture grid (basis and DFT matrices built once)."""

    def __init__(self, tel, maps, order, n_grid):
        from dishsurf.holography.aperture import defocus_axial, open_aperture

        o = tel.optics
        self.radius = o.diameter_m / 2.0
        self.lam = C_M_PER_S / maps.frequency_hz
        k = 2.0 * np.pi / self.lam
        step = 2.0 * self.radius / n_grid
        x = (np.arange(n_grid) - (n_grid - 1) / 2.0) * step
        gx, gy = np.meshgrid(x, x)
        r = np.hypot(gx, gy)
        inside = open_aperture(tel, gx, gy) & (r <= self.radius)
        self.sel = np.flatnonzero(inside.ravel())
        self.shape = gx.shape
        self.x, self.gx, self.gy, self.inside = x, gx, gy, inside
        self.step = step
        self.rho2 = (r.ravel()[self.sel] / self.radius) ** 2
        self.terms = zernike_terms(order)
        self.basis = np.array(
            [
                ZernikePattern(n, m, self.radius).values(gx, gy).ravel()[self.sel]
                for n, m in self.terms
            ]
        )
        f = tel.focal_length_m
        axial = defocus_axial(tel, r.ravel()[self.sel])
        self.defocus_phase = -k * np.outer(maps.defocus_m, axial)
        self.eu = np.exp(1j * k * np.outer(maps.u, x)) * step
        self.ev = np.exp(1j * k * np.outer(maps.v, x)) * step
        self.n_maps = len(maps.defocus_m)
        self.k = k
        self.focal_length_m = f

    def amplitude(self, taper_db):
        return 10.0 ** (-taper_db * self.rho2 / 20.0)

    def beams(self, coeffs, taper_db):
        """Complex beams (n_maps, n_v, n_u), each over the in-focus peak's scale."""
        phase = coeffs @ self.basis if len(coeffs) else np.zeros(len(self.sel))
        amp = self.amplitude(taper_db)
        out = []
        flat = np.zeros(self.shape[0] * self.shape[1], complex)
        for d in range(self.n_maps):
            flat[self.sel] = amp * np.exp(1j * (phase + self.defocus_phase[d]))
            out.append(self.ev @ flat.reshape(self.shape) @ self.eu.T)
        norm = np.sum(amp) * self.step**2  # the unaberrated in-focus peak
        return np.array(out) / norm

    def power(self, p, taper_fixed):
        nz = len(self.terms)
        coeffs = p[:nz]
        taper = taper_fixed if taper_fixed is not None else p[nz]
        rest = p[nz + (taper_fixed is None) :]
        scale, base = rest[: self.n_maps], rest[self.n_maps :]
        b = self.beams(coeffs, taper)
        return scale[:, None, None] * (b.real**2 + b.imag**2) + base[:, None, None]


def beam_by_fft(field, step_m, du, wavelength_m):
    """The far field of an aperture field by zero-padded FFT, at ``(i - n // 2) du``.

    ``field`` is sampled at ``(m - (n_a - 1) / 2) step_m``; the FFT period is
    ``lambda / du`` (``n = round(lambda / (du step_m))`` points, so ``du`` is matched
    to within the rounding). Returns ``(V, u_axis)``: the (n, n) beam with the
    convention ``exp(+j k (u x + v y))`` and its axis.
    """
    n_a = field.shape[0]
    n = round(wavelength_m / (du * step_m))
    if n < n_a:
        raise InputError(f"FFT grid {n} smaller than the aperture's {n_a}")
    pad = np.zeros((n, n), complex)
    pad[:n_a, :n_a] = field
    x0 = -(n_a - 1) / 2.0 * step_m
    spec = np.fft.ifft2(pad) * n * n * step_m * step_m  # exp(+j ...): the inverse FFT
    spec = np.fft.fftshift(spec)
    u = (np.arange(n) - n // 2) * wavelength_m / (n * step_m)
    k = 2 * np.pi / wavelength_m
    shift = np.exp(1j * k * u * x0)
    return spec * shift[:, None] * shift[None, :], u


@dataclass
class OofFit:
    """One order's OOF answer.

    Coefficients ``K_j`` (rad) of ``terms`` with formal and resampled sigmas; maps on
    the fit's aperture grid (NaN off the reflecting aperture). With resampling:
    ``sigma_resampled_rad`` the noise's part, ``sigma_systematic_rad`` the smooth
    misfit's (:func:`_resampled`), ``sigma_discretisation_rad`` the aperture grid's
    (:func:`_discretisation_sigma`, pooled per radial order), ``noise_sigma`` each
    map's white-noise sigma (min-max normalised units) and ``sigma_normal_m`` the
    normal map's sigma of all three in quadrature (the covariances added; the grid's
    taken as uncorrelated).
    """

    order: int
    terms: list
    coeffs_rad: np.ndarray
    sigma_formal_rad: np.ndarray
    sigma_resampled_rad: np.ndarray | None
    taper_db: float
    taper_free: bool
    scale: np.ndarray
    baseline: np.ndarray
    residual_rms: np.ndarray
    converged: bool
    message: str
    at_bound: list
    x_m: np.ndarray
    phase_rad: np.ndarray
    path_m: np.ndarray
    normal_m: np.ndarray
    rms_path_m: float
    rms_path_no_defocus_m: float
    rms_normal_m: float
    efficiency: float
    seconds: float
    nfev: int
    model: np.ndarray = field(repr=False)
    wavelength_m: float = float("nan")
    sigma_systematic_rad: np.ndarray | None = None
    noise_sigma: np.ndarray | None = None
    sigma_normal_m: np.ndarray | None = field(default=None, repr=False)
    sigma_discretisation_rad: np.ndarray | None = None

    @property
    def y_m(self):
        """The aperture grid's y axis, m (the grid is square: the x axis)."""
        return self.x_m

    @property
    def sigma_total_rad(self):
        """The noise, systematic and discretisation sigmas in quadrature (None without
        resampling; the discretisation's left out where it was not estimated)."""
        if self.sigma_resampled_rad is None:
            return None
        total = np.hypot(self.sigma_resampled_rad, self.sigma_systematic_rad)
        if self.sigma_discretisation_rad is None:
            return total
        return np.hypot(total, self.sigma_discretisation_rad)

    def summary(self):
        """A JSON-ready dict (units in the keys)."""
        sig = self.sigma_resampled_rad
        return {
            "order": self.order,
            "terms_nm": [list(t) for t in self.terms],
            "coefficients_rad": self.coeffs_rad.tolist(),
            "sigma_formal_rad": self.sigma_formal_rad.tolist(),
            "sigma_resampled_rad": None if sig is None else sig.tolist(),
            "sigma_systematic_rad": _list(self.sigma_systematic_rad),
            "sigma_discretisation_rad": _list(self.sigma_discretisation_rad),
            "sigma_total_rad": _list(self.sigma_total_rad),
            "noise_sigma_per_map": _list(self.noise_sigma),
            "coefficients_pyoof_waves": to_pyoof_coefficients(self.terms, self.coeffs_rad).tolist(),
            "sigma_formal_pyoof_waves": to_pyoof_coefficients(
                self.terms, self.sigma_formal_rad
            ).tolist(),
            "sigma_resampled_pyoof_waves": None
            if sig is None
            else to_pyoof_coefficients(self.terms, sig).tolist(),
            "taper_db": self.taper_db,
            "taper_free": self.taper_free,
            "scale": self.scale.tolist(),
            "baseline": self.baseline.tolist(),
            "residual_rms_per_map": self.residual_rms.tolist(),
            "converged": self.converged,
            "function_evaluations": self.nfev,
            "parameters_at_bound": self.at_bound,
            "rms_path_um": self.rms_path_m * 1e6,
            "rms_path_no_defocus_um": self.rms_path_no_defocus_m * 1e6,
            "rms_normal_um": self.rms_normal_m * 1e6,
            "phase_efficiency": self.efficiency,
            "seconds": self.seconds,
        }


def _list(a):
    return None if a is None else np.asarray(a).tolist()


def _names(terms, taper_free, n_maps):
    out = [f"K({n},{m})" for n, m in terms] + (["taper_db"] if taper_free else [])
    return out + [f"scale[{d}]" for d in range(n_maps)] + [f"baseline[{d}]" for d in range(n_maps)]


def _bounds(nz, taper_free, n_maps):
    lo = [-_K_BOUND_RAD] * nz + ([_TAPER_BOUNDS_DB[0]] if taper_free else [])
    hi = [_K_BOUND_RAD] * nz + ([_TAPER_BOUNDS_DB[1]] if taper_free else [])
    lo += [0.0] * n_maps + [-0.5] * n_maps
    hi += [100.0] * n_maps + [0.5] * n_maps
    return np.array(lo), np.array(hi)


def _solve(model, data, start, taper_fixed, max_nfev=200):
    lo, hi = _bounds(len(model.terms), taper_fixed is None, model.n_maps)
    start = np.clip(start, lo + 1e-9, hi - 1e-9)

    def resid(p):
        return (model.power(p, taper_fixed) - data).ravel()

    return least_squares(resid, start, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev), lo, hi


def _remove(values, w, basis):
    """``values`` less its weighted fit by ``basis`` rows."""
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq((basis * sw).T, values * sw, rcond=None)
    return values - coef @ basis


def _surface(model, coeffs, taper_db):
    """Phase, path and normal maps and their RMS / efficiency (illumination weighted)."""
    phase = coeffs @ model.basis
    w = model.amplitude(taper_db)
    r = np.hypot(model.gx, model.gy).ravel()[model.sel]
    one = np.ones_like(phase)
    tilt = [model.gx.ravel()[model.sel], model.gy.ravel()[model.sel]]
    flat = _remove(phase, w, np.array([one, *tilt]))
    nodef = _remove(phase, w, np.array([one, *tilt, r**2]))
    path = -flat / model.k
    a2 = (r / (2 * model.focal_length_m)) ** 2
    normal = flat * model.lam * np.sqrt(1 + a2) / (4 * np.pi)

    def rms(x):
        return float(np.sqrt(np.sum(w * x**2) / np.sum(w)))

    eff = float(abs(np.sum(w * np.exp(1j * flat))) ** 2 / np.sum(w) ** 2)

    def grid(vals):
        g = np.full(model.shape[0] * model.shape[1], np.nan)
        g[model.sel] = vals
        return g.reshape(model.shape)

    return (
        grid(flat),
        grid(path),
        grid(normal),
        rms(path),
        rms(nodef / model.k),
        rms(normal),
        eff,
    )


def fit_oof(
    tel,
    maps,
    *,
    order=3,
    n_grid=48,
    taper_db=None,
    resample=0,
    block=10,
    rng=None,
    start=None,
    resample_from=1,
    n_grid_check=None,
):
    """Fit Zernike aperture phases of orders 1..``order`` to the maps, each from the last.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its optics: focal lengths, aperture radius, blockage.
    maps : OofMaps
        The three power maps and their offsets.
    order : int
        The highest Zernike radial order (>= 1).
    n_grid : int
        Aperture samples across the diameter (the map's extent needs
        ``D / n_grid < lambda / (2 u_max)``).
    taper_db : float, optional
        Fix the Gaussian edge taper, dB; free (0..40 dB) without it.
    resample : int
        Refits for each of the noise and the systematic sigma (0: none, else >= 2):
        ``sigma_resampled_rad`` from white noise of each map's level beyond the band
        limit, ``sigma_systematic_rad`` from the residual's smooth part block
        resampled (:func:`_resampled`).
    block : int
        Block size of the systematic's resampling, pixels per side.
    rng : numpy.random.Generator, optional
        For the resampling.
    start : dict, optional
        ``{(n, m): K}`` to start order 1 from (default zero).
    resample_from : int
        Resample only the orders from this one up (the lower ones are steps).
    n_grid_check : int, optional
        With resampling, the second aperture grid whose refit gives
        ``sigma_discretisation_rad`` (default ``round(1.5 n_grid)``; 0: none).

    Returns
    -------
    list of OofFit
        One per order, 1..``order``.
    """
    require_on_axis(tel)
    with one_blas_thread():
        return _fit_orders(tel, maps, order, n_grid, taper_db, resample, block, rng, start,
                           resample_from, n_grid_check)  # fmt: skip


def _fit_orders(tel, maps, order, n_grid, taper_db, resample, block, rng, start, resample_from,
                n_grid_check=None):  # fmt: skip
    if not (isinstance(order, int) and 1 <= order <= 10):
        raise InputError(f"order {order!r}, expected an integer 1 to 10")
    if resample == 1 or resample < 0:
        raise InputError(f"resample {resample!r}, expected 0 (none) or a count >= 2")
    lam = C_M_PER_S / maps.frequency_hz
    umax = max(np.abs(maps.u).max(), np.abs(maps.v).max())
    if tel.optics.diameter_m / n_grid > lam / (2 * umax):
        raise InputError(f"aperture grid {n_grid} too coarse for the map's extent")
    if n_grid_check is None:
        n_grid_check = round(1.5 * n_grid)
    if n_grid_check and (not isinstance(n_grid_check, int) or n_grid_check == n_grid):
        raise InputError(f"check grid {n_grid_check!r}, expected 0 (none) or another size")
    data = maps.normalised
    full = _Model(tel, maps, order, n_grid)
    check = _Model(tel, maps, order, n_grid_check) if resample >= 2 and n_grid_check else None
    n_maps = full.n_maps
    fits, prev = [], dict(start or {})
    taper0 = float(tel.optics.edge_taper_db) if taper_db is None else float(taper_db)
    extra = [taper0] if taper_db is None else []
    lin = [1.0] * n_maps + [0.0] * n_maps
    for n in range(1, order + 1):
        t0 = time.perf_counter()
        idx = [i for i, t in enumerate(full.terms) if t[0] <= n]
        model = _subset(full, idx)
        p0 = np.array([prev.get(t, 0.0) for t in model.terms] + extra + lin)
        if n == 1:
            p0[len(idx) + len(extra) : len(idx) + len(extra) + n_maps] = _scale_guess(
                model, p0, taper_db, data
            )
        res, lo, hi = _solve(model, data, p0, taper_db)
        fit = _report(model, maps, data, res, lo, hi, taper_db, n, t0)
        if resample >= 2 and n >= resample_from:
            _attach_sigmas(fit, model, _resampled(model, maps, data, res, taper_db, resample,
                                                  block, rng))  # fmt: skip
            if check is not None:
                _attach_discretisation(fit, model, _subset(check, idx), data, res, taper_db)
        fit.seconds = time.perf_counter() - t0
        fits.append(fit)
        prev = dict(zip(model.terms, res.x[: len(idx)], strict=True))
        nz = len(idx)
        extra = list(res.x[nz : nz + len(extra)])
        lin = list(res.x[nz + len(extra) :])
    return fits


def _subset(full, idx):
    """``full`` (a :class:`_Model`) with only its terms ``idx``."""
    model = _Model.__new__(_Model)
    model.__dict__.update(full.__dict__)
    model.terms = [full.terms[i] for i in idx]
    model.basis = full.basis[idx]
    return model


def _discretisation_sigma(check, data, res, taper_fixed, nz):
    """Each coefficient's error from the aperture grid: its refit on a second grid.

    The fit's far field sums over square cells (1.3 m on 48 x 48 for the SRT); the
    disc's edge, the hub and the legs fall on the cells as a staircase, whose error
    in the coefficients jumps about with the grid's size rather than shrinking as a
    power of the cell (the noise-free study in docs/oof.md: 0.0061, 0.0048, 0.0017,
    0.0030 rad RMS at 32, 48, 64, 72 cells), so no Richardson extrapolation. Two
    grids' errors are then of like size and unrelated, and their difference has
    ``sqrt(2)`` times either's spread: ``|K(n) - K(n')| / sqrt(2)`` per coefficient,
    pooled as the RMS over its radial order (:func:`order_rms`).
    """
    other, _, _ = _solve(check, data, res.x, taper_fixed, max_nfev=50)
    return order_rms(check.terms, np.abs(other.x[:nz] - res.x[:nz]) / math.sqrt(2.0))


def order_rms(terms, sigma_rad):
    """Each coefficient's sigma: the RMS of its radial order's sigmas.

    A sigma from one difference (``|K - K'| / sqrt(2)``) has one degree of freedom: a
    quarter of such sigmas fall below 0.32 of the spread they estimate, and one whose
    difference happens to be near 0 claims the coefficient is exact. The grid's error
    is of like size over the terms of one radial order ``n`` (the staircase of the rim
    and the blockage speaks to every azimuthal ``m`` of a radius alike), so each gets
    their RMS, ``n + 1`` degrees of freedom. Not the larger of it and its own: that
    one's mean square is 1.43 times the spread's, and on simulated maps the totals
    were over-cautious (pooled error / sigma 0.64, against 0.85 with the RMS alone;
    docs/oof.md).

    Parameters
    ----------
    terms : list of (int, int)
        The ``(n, m)`` of each coefficient.
    sigma_rad : (J,) array_like, rad
        One sigma per coefficient, >= 0.

    Returns
    -------
    (J,) ndarray, rad
        The RMS of ``sigma`` over the terms of ``n_j``, for each ``j``.

    Examples
    --------
    >>> order_rms([(1, -1), (1, 1), (2, 0)], [0.0, 0.02, 0.005]).round(4)
    array([0.0141, 0.0141, 0.005 ])
    """
    sigma = np.asarray(sigma_rad, dtype=float)
    n = np.array([t[0] for t in terms])
    if sigma.shape != n.shape:
        raise InputError(f"{sigma.size} sigmas for {n.size} terms; expected one a term")
    out = np.empty_like(sigma)
    for order in np.unique(n):
        at = n == order
        out[at] = np.sqrt(np.mean(sigma[at] ** 2))
    return out


def _attach_discretisation(fit, model, check, data, res, taper_fixed):
    sig = _discretisation_sigma(check, data, res, taper_fixed, len(model.terms))
    fit.sigma_discretisation_rad = sig
    if fit.sigma_normal_m is not None:  # the grid's part added to the normal map's sigma
        grid = _normal_sigma(model, np.diag(sig**2), fit.taper_db)
        fit.sigma_normal_m = np.hypot(fit.sigma_normal_m, grid)


def _attach_sigmas(fit, model, sig):
    fit.noise_sigma = sig.noise_per_map
    fit.sigma_resampled_rad = np.sqrt(np.clip(np.diag(sig.cov_noise), 0, None))
    fit.sigma_systematic_rad = np.sqrt(np.clip(np.diag(sig.cov_systematic), 0, None))
    fit.sigma_normal_m = _normal_sigma(model, sig.cov_noise + sig.cov_systematic, fit.taper_db)


def _scale_guess(model, p, taper_fixed, data):
    """Per-map scales that match the model's peaks to the data's (a sane start)."""
    nz = len(model.terms)
    q = p.copy()
    q[nz + (taper_fixed is None) :] = [1.0] * model.n_maps + [0.0] * model.n_maps
    m = model.power(q, taper_fixed)
    return np.clip(data.max(axis=(1, 2)) / m.max(axis=(1, 2)), 1e-3, 99.0)


def _report(model, maps, data, res, lo, hi, taper_fixed, order, t0):
    nz = len(model.terms)
    tf = taper_fixed is None
    pred = model.power(res.x, taper_fixed)
    r = pred - data
    rms = np.sqrt(np.mean(r**2, axis=(1, 2)))
    dof = max(r.size - len(res.x), 1)
    s2 = float(np.sum(r**2) / dof)
    try:
        cov = np.linalg.pinv(res.jac.T @ res.jac) * s2
        formal = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        formal = np.full(len(res.x), np.nan)
    names = _names(model.terms, tf, model.n_maps)
    span = hi - lo
    at = [
        names[i]
        for i in range(len(res.x))
        if min(res.x[i] - lo[i], hi[i] - res.x[i]) < 1e-6 * span[i]
    ]
    taper = float(res.x[nz]) if tf else float(taper_fixed)
    surf = _surface(model, res.x[:nz], taper)
    return OofFit(
        order=order,
        terms=model.terms,
        coeffs_rad=res.x[:nz].copy(),
        sigma_formal_rad=formal[:nz],
        sigma_resampled_rad=None,
        taper_db=taper,
        taper_free=tf,
        scale=res.x[nz + tf : nz + tf + model.n_maps].copy(),
        baseline=res.x[nz + tf + model.n_maps :].copy(),
        residual_rms=rms,
        converged=bool(res.success) and res.status > 0,
        nfev=int(res.nfev),
        message=str(res.message),
        at_bound=at,
        x_m=model.x,
        phase_rad=surf[0],
        path_m=surf[1],
        normal_m=surf[2],
        rms_path_m=surf[3],
        rms_path_no_defocus_m=surf[4],
        rms_normal_m=surf[5],
        efficiency=surf[6],
        seconds=time.perf_counter() - t0,
        model=pred,
        wavelength_m=model.lam,
    )


def band_limit_cycles_per_rad(model):
    """The highest spatial frequency a power map of the aperture holds, cycles / rad.

    ``P = |E|^2`` and ``E(u)`` is the aperture's transform, so ``P``'s spectrum is the
    aperture's autocorrelation: nothing beyond ``D / lambda``. The model's maps and
    their derivatives (the Jacobian) are band-limited the same way.
    """
    return 2.0 * model.radius / model.lam


def band_split(residual, u, v, limit):
    """A residual map's smooth part (spatial frequency <= ``limit``) and the rest.

    Parameters
    ----------
    residual : (n_v, n_u) ndarray
        Data - model on a regular raster.
    u, v : (n_u,), (n_v,) ndarray, rad
        The raster's axes.
    limit : float, cycles / rad
        The band limit, :func:`band_limit_cycles_per_rad`.

    Returns
    -------
    smooth, rest : (n_v, n_u) ndarray
        ``smooth + rest == residual``.
    in_band : float
        The fraction of the raster's spectrum inside the band.
    """
    fu = np.fft.fftfreq(len(u), u[1] - u[0])
    fv = np.fft.fftfreq(len(v), v[1] - v[0])
    band = np.hypot(fu[None, :], fv[:, None]) <= limit
    smooth = np.fft.ifft2(np.fft.fft2(residual) * band).real
    return smooth, residual - smooth, float(band.mean())


def _max_step_rad(limit):
    """The raster step that leaves ``_MIN_OUT_OF_BAND`` of the spectrum beyond ``limit``.

    The band is a disc of radius ``limit`` in a square of side ``1 / step``; the disc
    less its four segments past the square's sides covers 95 % of the square when its
    radius is 0.599 of the side (solved once): ``step = 0.599 / limit``, about
    ``lambda / (1.67 D)``.
    """
    return 0.599 / limit


def noise_part(residual, u, v, limit):
    """Each map's noise: its residual beyond the band limit, scaled to the whole band.

    Beyond ``D / lambda`` neither the sky nor the model has power, so what is there is
    noise whatever the model's misfit. White noise keeps the fraction ``1 - in_band``
    of its variance there, hence the scale ``1 / sqrt(1 - in_band)``: the pixel's
    squared value then estimates its noise variance (the real maps' noise grows with
    the signal, so one sigma per map would not do).

    Parameters
    ----------
    residual : (n_maps, n_v, n_u) ndarray
        Data - model per map (or the data: a model has no power beyond the limit).
    u : (n_u,) ndarray, rad
        The raster's u axis.
    v : (n_v,) ndarray, rad
        The raster's v axis.
    limit : float, cycles / rad
        The band limit, :func:`band_limit_cycles_per_rad`.

    Returns
    -------
    noise, smooth : (n_maps, n_v, n_u) ndarray
        The scaled noise part and the residual's part within the band.

    Raises
    ------
    InputError
        When less than 5 % of the raster's spectrum lies beyond the band limit (the
        maps are sampled coarser than about ``lambda / (1.2 D)``): no noise to see.
    """
    noise, smooth = [], []
    for r in residual:
        low, rest, in_band = band_split(r, u, v, limit)
        if 1.0 - in_band < _MIN_OUT_OF_BAND:
            # Too few samples beyond the band for a variance: the scale would blow up.
            step = max(abs(u[1] - u[0]), abs(v[1] - v[0]))
            raise InputError(
                f"map samples {step:.3g} rad apart leave {1.0 - in_band:.1%} of the spectrum "
                f"beyond the band limit, expected >= {_MIN_OUT_OF_BAND:.0%}: sample at most "
                f"{_max_step_rad(limit):.3g} rad (lambda / (1.67 D)) for a noise estimate"
            )
        noise.append(rest / np.sqrt(1.0 - in_band))
        smooth.append(low)
    return np.array(noise), np.array(smooth)


def noise_sigma(residual, u, v, limit):
    """Each map's noise RMS per pixel, from :func:`noise_part` (the residual's units).

    Parameters
    ----------
    residual : (n_maps, n_v, n_u) ndarray
        Data - model per map.
    u : (n_u,) ndarray, rad
        The raster's u axis.
    v : (n_v,) ndarray, rad
        The raster's v axis.
    limit : float, cycles / rad
        The band limit.

    Returns
    -------
    (n_maps,) ndarray
    """
    noise, _ = noise_part(residual, u, v, limit)
    return np.sqrt(np.mean(noise**2, axis=(1, 2)))


def _block_draw(r, block, rng):
    """``r`` (n_maps, n_v, n_u) with its ``block`` x ``block`` blocks drawn with
    replacement, per map (the edge strips past the last whole block stay zero)."""
    out = np.zeros_like(r)
    _, nv, nu = r.shape
    bv, bu = nv // block, nu // block
    for d in range(r.shape[0]):
        for i in range(bv):
            for j in range(bu):
                si, sj = rng.integers(bv), rng.integers(bu)
                out[d, i * block : (i + 1) * block, j * block : (j + 1) * block] = r[
                    d, si * block : (si + 1) * block, sj * block : (sj + 1) * block
                ]
    return out


def _refits(model, pred, res, taper_fixed, perturbations):
    """Coefficients refitted to ``pred`` + each perturbation, started at the answer."""
    nz = len(model.terms)
    return np.array(
        [_solve(model, pred + p, res.x, taper_fixed, max_nfev=50)[0].x[:nz] for p in perturbations]
    )


def _psd_part(c):
    """A symmetric matrix with its negative eigenvalues set to zero."""
    w, q = np.linalg.eigh((c + c.T) / 2.0)
    return (q * np.clip(w, 0.0, None)) @ q.T


@dataclass
class _Sigmas:
    noise_per_map: np.ndarray
    cov_noise: np.ndarray
    cov_systematic: np.ndarray


def _resampled(model, maps, data, res, taper_fixed, count, block, rng):
    """Coefficient covariances: the noise's, and the smooth misfit's as a systematic.

    The residual is split at the band limit (:func:`band_split`). The part beyond it
    is noise alone (:func:`noise_part`); ``count`` refits to the model plus that part
    with a random sign per pixel (a wild bootstrap: white noise of each pixel's own
    variance, in band as well) give the noise covariance. The smooth part holds the
    model's own misfit, the same in every noise draw: resampled as noise (the earlier
    sigma) it made the sigma about twice the scatter at the maps' SNR. It is block
    resampled here, ``block`` x ``block`` pixels (about a beam), ``count`` refits;
    that scatter less the noise's (the smooth part also holds the in-band noise) is
    the systematic covariance: what a misfit of this size moves the coefficients by
    were it placed at random.
    """
    rng = rng or np.random.default_rng(0)
    pred = model.power(res.x, taper_fixed)
    r = data - pred
    limit = band_limit_cycles_per_rad(model)
    part, smooth = noise_part(r, maps.u, maps.v, limit)
    sig = np.sqrt(np.mean(part**2, axis=(1, 2)))
    noise = [part * rng.choice([-1.0, 1.0], size=r.shape) for _ in range(count)]
    blocks = [_block_draw(smooth, block, rng) for _ in range(count)]
    c_noise = np.atleast_2d(np.cov(_refits(model, pred, res, taper_fixed, noise), rowvar=False))
    c_block = np.atleast_2d(np.cov(_refits(model, pred, res, taper_fixed, blocks), rowvar=False))
    return _Sigmas(sig, c_noise, _psd_part(c_block - c_noise))


def _normal_sigma(model, cov, taper_db):
    """The normal map's sigma (NaN off the aperture) of a coefficient covariance:
    the normal map is linear in the coefficients (piston and tilt removed)."""
    nz = len(model.terms)
    rows = np.array([_surface(model, np.eye(nz)[j], taper_db)[2].ravel() for j in range(nz)])
    ok = np.isfinite(rows[0])
    var = np.full(rows.shape[1], np.nan)
    b = rows[:, ok]
    var[ok] = np.einsum("ip,ij,jp->p", b, cov, b)
    return np.sqrt(np.clip(var, 0.0, None)).reshape(model.shape)


def predict_map(tel, fit, maps, index, *, n_grid=48):
    """The held-out map ``index`` as a fit of the other maps predicts it.

    The phase and taper are the fit's; only the held-out map's scale and baseline
    (two numbers a power map always needs) are fitted to it, by linear least squares.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the fit used.
    fit : OofFit
        A fit of maps that leave ``index`` out.
    maps : OofMaps
        All the maps (the held-out one's raster and defocus are used).
    index : int
        The held-out map.
    n_grid : int
        The fit's aperture grid.

    Returns
    -------
    predicted : (n_v, n_u) ndarray
        On the held-out map's min-max normalised scale.
    residual_rms : float
        RMS over all its pixels of normalised data - prediction (the peer's residual).
    """
    one = OofMaps(maps.u, maps.v, maps.power[index : index + 1],
                  maps.defocus_m[index : index + 1], maps.frequency_hz)  # fmt: skip
    model = _Model(tel, one, fit.order, n_grid)
    b = model.beams(fit.coeffs_rad, fit.taper_db)[0]
    shape = (b.real**2 + b.imag**2).ravel()
    data = one.normalised[0].ravel()
    a = np.column_stack([shape, np.ones_like(shape)])
    coef, *_ = np.linalg.lstsq(a, data, rcond=None)
    pred = (a @ coef).reshape(one.power.shape[1:])
    return pred, float(np.sqrt(np.mean((one.normalised[0] - pred) ** 2)))


def leave_one_map_out(tel, maps, *, order, n_grid=48, taper_db=None):
    """Fit every pair of the maps and predict the third: the held-out residual per map.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its optics.
    maps : OofMaps
        Three or more maps.
    order : int
        The highest Zernike radial order.
    n_grid : int
        Aperture samples across the diameter.
    taper_db : float, optional
        Fix the taper, dB (free without it).

    Returns
    -------
    (n_maps,) ndarray
        Map ``d``'s residual RMS as predicted by the fit of the others.
    """
    n = len(maps.defocus_m)
    if n < 3:
        raise InputError(f"leaving one map out needs three or more maps, got {n}")
    out = []
    for d in range(n):
        keep = [i for i in range(n) if i != d]
        rest = OofMaps(maps.u, maps.v, maps.power[keep], maps.defocus_m[keep], maps.frequency_hz)
        fit = fit_oof(tel, rest, order=order, n_grid=n_grid, taper_db=taper_db)[-1]
        out.append(predict_map(tel, fit, maps, d, n_grid=n_grid)[1])
    return np.array(out)


def peer_surface_rms(tel, fit):
    """The surface RMS under the peer's definitions, for a like-for-like comparison.

    The phase of the fit's Zernike terms over the whole disc (the subreflector's
    shadow and the legs included), only tilt (and piston) removed, unweighted, turned
    into a normal deviation with the *effective* focal length (which understates the
    surface error by about 11.5 % on the SRT against the primary's).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its optics (the effective focal length from ``[optics.secondary]``, else F).
    fit : OofFit
        The fit.

    Returns
    -------
    float, m
    """
    radius = tel.optics.diameter_m / 2.0
    x = fit.x_m
    gx, gy = np.meshgrid(x, x)
    disc = np.hypot(gx, gy) <= radius
    phase = sum(k * ZernikePattern(n, m, radius).values(gx[disc], gy[disc])
                for k, (n, m) in zip(fit.coeffs_rad, fit.terms, strict=True))  # fmt: skip
    flat = _remove(phase, np.ones_like(phase), np.array([np.ones_like(phase), gx[disc], gy[disc]]))
    sec = tel.optics.secondary
    f_eff = sec.effective_focal_length_m if sec is not None else tel.focal_length_m
    lam = fit.wavelength_m
    r2 = gx[disc] ** 2 + gy[disc] ** 2
    normal = flat * lam * np.sqrt(1 + r2 / (4 * f_eff**2)) / (4 * np.pi)
    return float(np.sqrt(np.mean(normal**2)))
