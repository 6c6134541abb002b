"""Misell phase retrieval: the aperture phase from two or more defocused power maps.

The model is the OOF one (:mod:`dishsurf.holography.oof`): map ``d`` sees

    A_d = a(r) open(x, y) exp(j [phi(x, y) - k dz_d axial(r)]),   P_d = s_d |F A_d|^2 + b_d,

with ``F`` the far-field transform ``sum A exp(+j k (u x + v y)) dx dy``. Where OOF fits a
few Zernike coefficients to the powers, Misell's algorithm (Misell 1973; Morris 1985
for antennas) recovers ``phi`` on the whole aperture grid by alternating projections:
from the current phase, for each map in turn, transform the field with that map's
defocus to the far field, keep the phase and impose the measured amplitude
``s_d sqrt(P_d - b_d)`` where the map was measured, transform back, remove the defocus,
and keep the phase with the known illumination on the open aperture.

The transforms are exact matrix DFTs over one full period of the far field: the
aperture step ``lambda / (N du)`` makes ``N`` far-field samples of the map's step ``du``
span the period, so the backward transform is the forward's adjoint over ``N^2``
(a unitary pair). The measured raster is a block of that period; outside it the
far field is set to zero (the map's extent is the resolution), and inside it, where
the power is below the noise, the model's amplitude is kept. ``b_d`` is the median
of the map's border and ``s_d`` the least-squares scale of the measured amplitude to
the model's, both per map, the scale refreshed every iteration.

The misfit is the relative RMS of model against measured amplitude over the
measured pixels, all maps. The iteration stops when it has changed by less than
``tol`` (relative) over the last ``window`` iterations, or at ``max_iterations``
(then ``converged`` is False). Several starts (the zero phase and smooth random
phases of a stated RMS) are run; the answer is the lowest misfit, and the spread of
the starts that reach within 5 % of it is reported.

The retrieved phase is wrapped; it is unwrapped by least squares on the open
aperture (the wrapped differences of neighbours integrated as a Poisson problem),
then piston and tilt (and, for the RMS without it, defocus) are removed with the
illumination weights, as OOF does. The twin (``-phi(-x, -y)`` with the defocus
labels swapped) fits equally well: the labels decide, as for OOF.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.optimize import minimize_scalar
from scipy.sparse.linalg import lsqr
from scipy.spatial import cKDTree

from dishsurf.errors import InputError
from dishsurf.holography.aperture import defocus_axial, open_aperture, require_on_axis
from dishsurf.holography.beammap import C_M_PER_S
from dishsurf.holography.oof import zernike_terms
from dishsurf.structure.zernike import ZernikePattern

__all__ = ["MisellResult", "MisellStart", "border_noise", "retrieve_phase"]

# Ties across a gap between pieces of the aperture: this many closest pixel pairs,
# no further apart than this many grid steps.
_BRIDGES = 5
_BRIDGE_PX = 4.0
_TAPER_RANGE_DB = (0.0, 30.0)
# Measured amplitudes are imposed where the power exceeds this many noise sigmas.
_TRUSTED_SIGMA = 3.0


@dataclass(frozen=True)
class MisellStart:
    """One start's run: its misfit per iteration and whether the stopping rule fired."""

    seed: int | None
    misfit: np.ndarray
    converged: bool
    phase_rad: np.ndarray = field(repr=False)

    @property
    def final_misfit(self):
        """The last iteration's relative amplitude misfit."""
        return float(self.misfit[-1])


@dataclass
class MisellResult:
    """The retrieved aperture phase and its surface (NaN off the open aperture).

    ``phase_rad`` is unwrapped with piston and tilt removed; ``sigma_starts_normal_m``
    is the per-pixel spread of the starts that reached within 5 % of the best misfit
    (None with a single such start); ``zernike`` the projection of the phase on the
    Zernike terms of orders 1..``zernike_order`` (rad, Noll unit RMS), weighted by
    the illumination. With noise replicas, ``sigma_noise_*`` are the spreads of the
    normal map and the Zernike terms over them and ``noise_sigma`` the maps' border
    noise used.
    """

    x_m: np.ndarray
    phase_rad: np.ndarray
    path_m: np.ndarray
    normal_m: np.ndarray
    sigma_starts_normal_m: np.ndarray | None
    rms_path_m: float
    rms_path_no_defocus_m: float
    rms_normal_m: float
    efficiency: float
    starts: list
    best: int
    terms: list
    zernike_rad: np.ndarray
    zernike_spread_rad: np.ndarray | None
    seconds: float
    taper_db: float = float("nan")
    sigma_noise_normal_m: np.ndarray | None = None
    sigma_noise_zernike_rad: np.ndarray | None = None
    noise_sigma: np.ndarray | None = None
    start_normal_m: list = field(default_factory=list, repr=False)

    @property
    def y_m(self):
        """The grid's y axis (the x axis's), m."""
        return self.x_m

    @property
    def sigma_normal_m(self):
        """The spreads over starts and noise replicas in quadrature, m; None without."""
        parts = [
            p for p in (self.sigma_starts_normal_m, self.sigma_noise_normal_m) if p is not None
        ]
        return np.sqrt(sum(p**2 for p in parts)) if parts else None

    @property
    def converged(self):
        """True when the best start's stopping rule fired before the limit."""
        return self.starts[self.best].converged

    def summary(self):
        """A JSON-ready dict (units in the keys)."""
        best = self.starts[self.best]
        spread = self.zernike_spread_rad
        return {
            "method": "misell",
            "converged": self.converged,
            "iterations": len(best.misfit),
            "misfit_final": best.final_misfit,
            "starts": [
                {
                    "seed": s.seed,
                    "iterations": len(s.misfit),
                    "misfit_final": s.final_misfit,
                    "converged": s.converged,
                }
                for s in self.starts
            ],
            "best_start": self.best,
            "rms_path_um": self.rms_path_m * 1e6,
            "rms_path_no_defocus_um": self.rms_path_no_defocus_m * 1e6,
            "rms_normal_um": self.rms_normal_m * 1e6,
            "phase_efficiency": self.efficiency,
            "taper_db": self.taper_db,
            "terms_nm": [list(t) for t in self.terms],
            "zernike_rad": self.zernike_rad.tolist(),
            "zernike_spread_rad": None if spread is None else spread.tolist(),
            "zernike_sigma_noise_rad": None
            if self.sigma_noise_zernike_rad is None
            else self.sigma_noise_zernike_rad.tolist(),
            "seconds": self.seconds,
        }


class _Grid:
    """The aperture grid matched to the maps' step and the DFT matrices over a period."""

    def __init__(self, tel, maps, n_grid, taper_db):
        lam = C_M_PER_S / maps.frequency_hz
        du = _step(maps.u, "u")
        dv = _step(maps.v, "v")
        if abs(du - dv) > 1e-6 * du:
            raise InputError(f"map steps differ in u and v ({du:.4g}, {dv:.4g} rad), expected one")
        radius = tel.optics.diameter_m / 2.0
        n_period = int(np.ceil(lam / (du * 2.0 * radius / n_grid)))
        n_period = max(n_period, len(maps.u), len(maps.v))
        step = lam / (n_period * du)
        n_a = int(np.ceil(2.0 * radius / step)) + 1
        x = (np.arange(n_a) - (n_a - 1) / 2.0) * step
        gx, gy = np.meshgrid(x, x)
        r = np.hypot(gx, gy)
        self.open = open_aperture(tel, gx, gy) & (r <= radius)
        if self.open.sum() < 20:
            raise InputError(
                f"the maps' extent gives only {self.open.sum()} aperture samples, expected >= 20"
            )
        k = 2.0 * np.pi / lam
        self.k, self.lam, self.x, self.gx, self.gy, self.step = k, lam, x, gx, gy, step
        self.amp = np.where(self.open, 10.0 ** (-taper_db * (r / radius) ** 2 / 20.0), 0.0)
        self.defocus = [-k * dz * defocus_axial(tel, r) for dz in maps.defocus_m]
        # The far field's period: the map's samples and those around them.
        lo_u = (n_period - len(maps.u)) // 2
        lo_v = (n_period - len(maps.v)) // 2
        uu = maps.u[0] + (np.arange(n_period) - lo_u) * du
        vv = maps.v[0] + (np.arange(n_period) - lo_v) * dv
        self.eu = np.exp(1j * k * np.outer(uu, x))
        self.ev = np.exp(1j * k * np.outer(vv, x))
        self.block = (slice(lo_v, lo_v + len(maps.v)), slice(lo_u, lo_u + len(maps.u)))
        self.n_period = n_period
        self.focal_length_m = tel.focal_length_m
        self.radius = radius

    def forward(self, a):
        return self.ev @ a @ self.eu.T

    def backward(self, f):
        return (self.ev.conj().T @ f @ self.eu.conj()) / self.n_period**2


def _step(axis, name):
    a = np.asarray(axis, float)
    if len(a) < 2:
        raise InputError(f"map {name} axis has {len(a)} sample, expected a raster of >= 2")
    step = (a[-1] - a[0]) / (len(a) - 1)
    # Files round the axes (the SRT maps to 1e-6 rad, 3 % of a step).
    if not (step > 0 and np.all(np.abs(np.diff(a) - step) <= 0.05 * step)):
        raise InputError(f"map {name} axis is not evenly spaced, expected a regular raster")
    return float(step)


def _measured_amplitudes(maps):
    """``(sqrt(P - b), trusted)`` per map: ``b`` the median of its border pixels and
    ``trusted`` where ``P - b`` exceeds ``_TRUSTED_SIGMA`` times the border's scatter.

    Below that the square root turns noise into amplitude (at a power SNR of 200 a
    pixel of no power reads 0.07 of the peak amplitude, more than the sidelobes), so
    there the model's amplitude is kept.
    """
    out = []
    for p, sig in zip(np.asarray(maps.power, float), border_noise(maps.power), strict=True):
        border = np.concatenate([p[0], p[-1], p[1:-1, 0], p[1:-1, -1]])
        above = p - np.median(border)
        out.append((np.sqrt(np.clip(above, 0.0, None)), above > _TRUSTED_SIGMA * sig))
    return out


def _run(grid, meas, phase, max_iterations, tol, window):
    """Alternating projections from ``phase``; returns (phase, misfits, converged)."""
    misfits = []
    for it in range(max_iterations):
        total, norm = 0.0, 0.0
        for d, (m, ok) in enumerate(meas):
            f = grid.forward(grid.amp * np.exp(1j * (phase + grid.defocus[d])))
            block = f[grid.block]
            model = np.abs(block)
            scale = float(np.sum(model[ok] * m[ok]) / np.sum(m[ok] ** 2))
            total += float(np.sum((model[ok] - scale * m[ok]) ** 2))
            norm += float(np.sum((scale * m[ok]) ** 2))
            # Outside the map the far field is set to zero (the map's extent is the
            # resolution: what radiates only there is not measured); inside, where
            # the power is below the noise, the model's is kept.
            g = np.zeros_like(f)
            g[grid.block] = np.where(ok, scale * m * np.exp(1j * np.angle(block)), block)
            back = grid.backward(g)
            phase = np.where(grid.open, np.angle(back) - grid.defocus[d], 0.0)
        misfits.append(np.sqrt(total / norm))
        if it >= window and abs(misfits[-1 - window] - misfits[-1]) <= tol * misfits[-1]:
            return phase, np.array(misfits), True
    return phase, np.array(misfits), False


def _pairs(mask):
    """Index pairs of neighbours on ``mask``: grid neighbours, and the closest pixels
    across the gaps between its pieces (feed-leg shadows cut the aperture apart; the
    phase is continuous under a shadow a few pixels wide, so the nearest pixels across
    it tie the pieces' 2 pi offsets)."""
    idx = -np.ones(mask.shape, int)
    idx[mask] = np.arange(mask.sum())
    pa, pb = [], []
    for da, db in ((0, 1), (1, 0)):
        a = idx[: mask.shape[0] - da, : mask.shape[1] - db]
        b = idx[da:, db:]
        ok = (a >= 0) & (b >= 0)
        pa.append(a[ok])
        pb.append(b[ok])
    labels, n = ndimage.label(mask)
    if n > 1:
        rc = np.argwhere(mask)
        lab = labels[mask]
        for i in range(1, n + 1):
            for j in range(i + 1, n + 1):
                ti = cKDTree(rc[lab == i])
                d, near = ti.query(rc[lab == j])
                keep = np.argsort(d)[:_BRIDGES]
                keep = keep[d[keep] <= _BRIDGE_PX]
                pa.append(np.flatnonzero(lab == i)[near[keep]])
                pb.append(np.flatnonzero(lab == j)[keep])
    return np.concatenate(pa), np.concatenate(pb)


def _unwrap(phase, mask):
    """Least-squares unwrapping on ``mask``: integrate the wrapped neighbour differences."""
    pa, pb = _pairs(mask)
    vals = phase[mask]
    diff = np.angle(np.exp(1j * (vals[pb] - vals[pa])))
    n_eq = len(pa)
    e = np.arange(n_eq)
    # One more row pins the piston (removed afterwards anyway).
    rows = np.concatenate([e, e, [n_eq]])
    cols = np.concatenate([pb, pa, [0]])
    coef = np.concatenate([np.ones(n_eq), -np.ones(n_eq), [1.0]])
    a = sp.csr_matrix((coef, (rows, cols)), shape=(n_eq + 1, mask.sum()))
    rhs = np.concatenate([diff, [vals[0]]])
    sol = lsqr(a, rhs, atol=1e-12, btol=1e-12, iter_lim=20 * mask.sum())[0]
    out = np.full(mask.shape, np.nan)
    out[mask] = sol
    return out


def _remove(values, w, basis):
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq((basis * sw).T, values * sw, rcond=None)
    return values - coef @ basis, coef


def _smooth_start(grid, rms_rad, rng, order=4):
    """A random phase of Zernike orders 2..``order`` with ``rms_rad`` RMS."""
    radius = grid.radius
    terms = [t for t in zernike_terms(order) if t[0] >= 2]
    c = rng.normal(size=len(terms))
    c *= rms_rad / np.sqrt(np.sum(c**2))
    return sum(
        ci * ZernikePattern(n, m, radius).values(grid.gx, grid.gy)
        for ci, (n, m) in zip(c, terms, strict=True)
    )


def retrieve_phase(
    tel,
    maps,
    *,
    starts=5,
    start_rms_rad=1.0,
    max_iterations=400,
    tol=1e-4,
    window=10,
    n_grid=48,
    taper_db=None,
    zernike_order=5,
    noise_draws=0,
    seed=0,
):
    """Retrieve the aperture phase from defocused power maps by Misell's algorithm.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its optics: focal lengths, aperture radius, blockage, edge taper.
    maps : dishsurf.holography.oof.OofMaps
        Two or more power maps with their defocus (at least two different).
    starts : int
        Starts: the zero phase, then ``starts - 1`` smooth random phases.
    start_rms_rad : float, rad
        RMS of the random starts' phase.
    max_iterations : int
        Iteration limit per start.
    tol : float
        Relative misfit change over ``window`` iterations that stops a start.
    window : int
        Iterations the stopping rule looks back.
    n_grid : int
        Aperture samples across the diameter, about (the map's step rounds it).
    taper_db : float or "fit", optional, dB
        The Gaussian edge taper ``10^(-T rho^2 / 20)``; the description's
        ``edge_taper_db`` without it; ``"fit"``: the one (0-30 dB) whose retrieval
        misfits least.
    zernike_order : int
        Orders of the Zernike projection reported.
    noise_draws : int
        Replicas of the maps with white noise of each map's border scatter added, each
        retrieved from the answer: their spread is ``sigma_noise_*`` (0: none).
    seed : int
        Seed of the random starts and the noise replicas.

    Returns
    -------
    MisellResult
    """
    from dishsurf.holography.blas_threads import one_blas_thread

    require_on_axis(tel)

    if len(maps.defocus_m) < 2 or len(np.unique(maps.defocus_m)) < 2:
        raise InputError("Misell needs two or more maps at different defocus, got fewer")
    if not (isinstance(noise_draws, int) and (noise_draws == 0 or noise_draws >= 2)):
        raise InputError(f"noise_draws = {noise_draws!r}, expected 0 (none) or an integer >= 2")
    for name, val, low in (
        ("starts", starts, 1),
        ("max_iterations", max_iterations, 2),
        ("window", window, 1),
        ("zernike_order", zernike_order, 1),
    ):
        if not (isinstance(val, int) and val >= low):
            raise InputError(f"{name} = {val!r}, expected an integer >= {low}")
    t0 = time.perf_counter()
    with one_blas_thread():
        meas = _measured_amplitudes(maps)
        if taper_db == "fit":
            taper = _fitted_taper(tel, maps, meas, n_grid, max_iterations, tol, window)
        else:
            taper = float(tel.optics.edge_taper_db if taper_db is None else taper_db)
        grid = _Grid(tel, maps, n_grid, taper)
        rng = np.random.default_rng(seed)
        runs = []
        for i in range(starts):
            p0 = np.zeros(grid.gx.shape) if i == 0 else _smooth_start(grid, start_rms_rad, rng)
            ph, mis, ok = _run(grid, meas, p0, max_iterations, tol, window)
            runs.append(MisellStart(None if i == 0 else seed, mis, ok, ph))
        result = _result(grid, runs, zernike_order, 0.0)
        result.taper_db = taper
        if noise_draws:
            _noise_spread(
                result,
                grid,
                maps,
                runs[result.best].phase_rad,
                noise_draws,
                rng,
                max_iterations,
                tol,
                window,
                zernike_order,
            )
    result.seconds = time.perf_counter() - t0
    return result


def _fitted_taper(tel, maps, meas, n_grid, max_iterations, tol, window):
    """The Gaussian edge taper (dB, 0-30) whose retrieval from zero misfits least."""

    def misfit(t):
        grid = _Grid(tel, maps, n_grid, float(t))
        return _run(grid, meas, np.zeros(grid.gx.shape), max_iterations, tol, window)[1][-1]

    best = minimize_scalar(misfit, bounds=_TAPER_RANGE_DB, method="bounded", options={"xatol": 0.5})
    return float(best.x)


def border_noise(power):
    """Each map's noise sigma: the robust scatter (1.4826 MAD) of its border pixels.

    Parameters
    ----------
    power : (n_maps, n_v, n_u) ndarray
        The maps.

    Returns
    -------
    (n_maps,) ndarray, the maps' units
    """
    out = []
    for p in np.asarray(power, float):
        b = np.concatenate([p[0], p[-1], p[1:-1, 0], p[1:-1, -1]])
        out.append(1.4826 * np.median(np.abs(b - np.median(b))))
    return np.array(out)


def _noise_spread(result, grid, maps, phase, draws, rng, max_iterations, tol, window, order):
    """Spread of the answer over replicas of the maps with their border noise added."""
    sig = border_noise(maps.power)
    normals, coefs = [], []
    for _ in range(draws):
        noisy = np.asarray(maps.power, float) + sig[:, None, None] * rng.normal(
            size=np.shape(maps.power)
        )
        meas = _measured_amplitudes(
            type(maps)(maps.u, maps.v, noisy, maps.defocus_m, maps.frequency_hz)
        )
        ph, _, _ = _run(grid, meas, phase, max_iterations, tol, window)
        flat, normal, *_ = _surface(grid, ph)
        normals.append(normal)
        coefs.append(_zernike(grid, flat, order)[1])
    result.sigma_noise_normal_m = _grid_of(grid, np.std(normals, axis=0, ddof=1))
    result.sigma_noise_zernike_rad = np.std(coefs, axis=0, ddof=1)
    result.noise_sigma = sig


def _surface(grid, phase):
    """Unwrapped phase less piston and tilt, its path and normal maps and the RMS."""
    m = grid.open
    w = grid.amp[m]
    vals = _unwrap(phase, m)[m]
    x, y = grid.gx[m], grid.gy[m]
    one = np.ones_like(x)
    flat, _ = _remove(vals, w, np.array([one, x, y]))
    nodef, _ = _remove(vals, w, np.array([one, x, y, x * x + y * y]))
    a2 = (x * x + y * y) / (4 * grid.focal_length_m**2)
    normal = flat * grid.lam * np.sqrt(1 + a2) / (4 * np.pi)

    def rms(v):
        return float(np.sqrt(np.sum(w * v**2) / np.sum(w)))

    eff = float(abs(np.sum(w * np.exp(1j * flat))) ** 2 / np.sum(w) ** 2)
    return flat, normal, rms(flat / grid.k), rms(nodef / grid.k), rms(normal), eff


def _zernike(grid, flat, order):
    m = grid.open
    radius = grid.radius
    terms = zernike_terms(order)
    basis = np.array(
        [ZernikePattern(n, mm, radius).values(grid.gx[m], grid.gy[m]) for n, mm in terms]
    )
    sw = np.sqrt(grid.amp[m])
    coef, *_ = np.linalg.lstsq((basis * sw).T, flat * sw, rcond=None)
    return terms, coef


def _grid_of(grid, vals):
    out = np.full(grid.gx.shape, np.nan)
    out[grid.open] = vals
    return out


def _result(grid, runs, order, seconds):
    finals = np.array([r.final_misfit for r in runs])
    best = int(np.argmin(finals))
    surfaces = [_surface(grid, r.phase_rad) for r in runs]
    flat, normal, rms_path, rms_nodef, rms_normal, eff = surfaces[best]
    terms, coef = _zernike(grid, flat, order)
    good = [i for i in range(len(runs)) if finals[i] <= 1.05 * finals[best]]
    sigma, spread = None, None
    if len(good) > 1:
        sigma = _grid_of(grid, np.std([surfaces[i][1] for i in good], axis=0, ddof=1))
        spread = np.std([_zernike(grid, surfaces[i][0], order)[1] for i in good], axis=0, ddof=1)
    return MisellResult(
        x_m=grid.x,
        phase_rad=_grid_of(grid, flat),
        path_m=_grid_of(grid, -flat / grid.k),
        normal_m=_grid_of(grid, normal),
        sigma_starts_normal_m=sigma,
        rms_path_m=rms_path,
        rms_path_no_defocus_m=rms_nodef,
        rms_normal_m=rms_normal,
        efficiency=eff,
        starts=runs,
        best=best,
        terms=terms,
        zernike_rad=coef,
        zernike_spread_rad=spread,
        seconds=seconds,
        start_normal_m=[_grid_of(grid, s[1]) for s in surfaces],
    )
