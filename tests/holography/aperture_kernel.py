"""The aperture field a beam map's window lets the inversion see, computed apart from it.

A map of ``n`` samples ``du`` apart in direction cosine sees the aperture field
convolved with the window's periodic (Dirichlet) kernel on the inversion's grid
``x_a = (i - n/2) lambda / (n du)``:

    A(x_a) = sum_f D(x_a - x_f) a(x_f),   D(d) = exp(j h) sin(n h) / sin(h),
    h = pi du d / lambda,

with ``a`` the simulator's fine aperture field (four samples per grid step). Tests
that predict what a phase added before the window reads as after it (a feed
pattern, a near-field path) build their truth from this, not from the inversion.
"""

import numpy as np

from dishsurf.simulate.beams import aperture_field

__all__ = ["smoothed_field"]

C = 299_792_458.0  # m/s


def smoothed_field(tel, beam, *, frequency_hz, normal_m, defocus_m, phase_rad=None):
    """The fine aperture field, times ``exp(-j phase_rad(x, y))``, seen through the window.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The dish (its diameter bounds the fine grid).
    beam : dishsurf.holography.BeamMap
        The map whose ``u`` axis sets ``n`` and ``du``.
    frequency_hz : float, Hz
        The map's frequency.
    normal_m : callable
        ``normal_m(x, y) -> m``: the surface's normal deviation, as simulated.
    defocus_m : float, m
        The feed's axial defocus, as simulated.
    phase_rad : callable, optional
        ``phase_rad(x, y) -> rad`` added to the field before the window; None: none.

    Returns
    -------
    (n, n) complex ndarray
        The smoothed field on the inversion's grid, indexed [y, x].
    """
    lam = C / frequency_hz
    n, du = beam.u.size, beam.u[1] - beam.u[0]
    step = lam / (n * du) / 4  # the simulator's own fine grid
    m = int(np.ceil(tel.optics.diameter_m / 2 / step))
    xf = (np.arange(-m, m) + 0.5) * step
    gx, gy = np.meshgrid(xf, xf)
    fine = aperture_field(tel, gx, gy, wavelength_m=lam, normal_m=normal_m, defocus_m=defocus_m)
    if phase_rad is not None:
        fine = fine * np.exp(-1j * phase_rad(gx, gy))
    xa = (np.arange(n) - n // 2) * lam / (n * du)
    half = np.pi / lam * du * (xa[:, None] - xf[None, :])
    kernel = np.exp(1j * half) * np.sin(n * half) / np.sin(half)  # half never 0 here
    return kernel @ fine @ kernel.T
