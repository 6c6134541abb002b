"""Tests of dishsurf.photogrammetry.centroid on synthetic target images.

The images are made here, independently of the package's renderer: a uniform disc
(the retro-reflective target) blurred by a Gaussian (lens, focus) and integrated over
each pixel, computed exactly in the Fourier domain, checked against brute-force
supersampling; a pixel-integrated 2-D Gaussian from erf; Poisson photon noise and
Gaussian read noise from a seeded generator, rounded to uint16.

Camera of the tests: gain 1 e-/DN, read noise 6 e-, background 100 DN, so the
background noise is ~11.7 DN and a 3000 DN peak carries ~55 DN of photon noise.
"""

import numpy as np
import pytest
from scipy import ndimage
from scipy.special import erf, j1

from dishsurf.errors import InputError
from dishsurf.photogrammetry import centroid
from dishsurf.photogrammetry.centroid import (
    CentroidResult,
    TargetFlag,
    flag_names,
    flags_from_names,
    measure_targets,
    measure_windows,
)
from dishsurf.photogrammetry.frames import ArrayFrames, FrameSource, RoiFrames

GAIN, READ_E, BG_DN = 1.0, 6.0, 100.0
SAT_DN = 4095
WIN = 32
CAMERA = {"saturation_dn": SAT_DN, "gain_e_per_dn": GAIN, "read_noise_e": READ_E}


# --------------------------------------------------------------------------------------
# Synthetic target images
# --------------------------------------------------------------------------------------


def disc_profile(centres, diameter=10.0, blur=0.5, shape=(WIN, WIN), over=4):
    """Uniform disc (peak 1) blurred by a Gaussian of ``blur`` px, integrated over pixels.

    Exact: the disc's Fourier transform (2 J1(q)/q) times the Gaussian's and the
    pixel box's (sinc), summed on a grid ``over`` times finer than the pixels, whose
    frequencies (up to ``over / 2`` cycles/px) hold all the blurred spectrum. The
    sum is periodic, so it runs on a canvas padded by more than the disc's radius
    and is cropped: a disc cut by the window edge does not wrap around.
    """
    pad = int(np.ceil(diameter / 2 + 4 * blur)) + 1
    h, w = shape[0] + 2 * pad, shape[1] + 2 * pad
    fu, fv = np.meshgrid(np.fft.fftfreq(w * over, 1.0 / over), np.fft.fftfreq(h * over, 1.0 / over))
    f = np.hypot(fu, fv)
    q = 2 * np.pi * f * diameter / 2
    airy = 2 * j1(np.where(q > 0, q, 1.0)) / np.where(q > 0, q, 1.0)
    airy[q == 0] = 1.0
    spec = np.pi * (diameter / 2) ** 2 * airy * np.exp(-2 * (np.pi * blur * f) ** 2)
    spec = spec * np.sinc(fu) * np.sinc(fv) * over**2
    out = np.array(
        [
            np.fft.ifft2(spec * np.exp(-2j * np.pi * (fu * (uc + pad) + fv * (vc + pad)))).real[
                ::over, ::over
            ][pad:-pad, pad:-pad]
            for uc, vc in np.atleast_2d(centres)
        ]
    )
    return out / disc_plateau(diameter, blur)


def disc_plateau(diameter, blur):
    """Value of the blurred disc at its centre (the plateau the peak refers to)."""
    r = diameter / 2
    return 1.0 - np.exp(-(r**2) / (2 * blur**2))


def supersampled_disc(centre, diameter=10.0, blur=0.5, shape=(WIN, WIN), ss=20):
    """The same image by brute force: supersampled, anti-aliased, blurred, binned."""
    h, w = shape
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    u = (np.arange(w)[:, None] + sub).ravel() - centre[0]
    v = (np.arange(h)[:, None] + sub).ravel() - centre[1]
    r = np.hypot(v[:, None], u[None, :])
    img = np.clip((diameter / 2 - r) * ss + 0.5, 0.0, 1.0)
    img = ndimage.gaussian_filter(img, blur * ss, mode="constant", truncate=5)
    return img.reshape(h, ss, w, ss).mean(axis=(1, 3)) / disc_plateau(diameter, blur)


def gauss_profile(centres, sigma=2.5, shape=(WIN, WIN)):
    """Pixel-integrated 2-D Gaussian of peak ~1 (exact, from erf)."""
    h, w = shape
    out = []
    for uc, vc in np.atleast_2d(centres):
        fu = np.diff(erf((np.arange(w + 1) - 0.5 - uc) / (np.sqrt(2) * sigma)))
        fv = np.diff(erf((np.arange(h + 1) - 0.5 - vc) / (np.sqrt(2) * sigma)))
        out.append(np.outer(fv, fu) / 4 * 2 * np.pi * sigma**2)
    return np.array(out)


def expose(rng, profiles, peak_dn, *, n=1, bg_dn=BG_DN, sat_dn=SAT_DN):
    """Noisy uint16 exposures of each profile: ``(K, n, h, w)``."""
    signal = bg_dn + peak_dn * np.asarray(profiles)[:, None]
    signal = np.broadcast_to(signal, (signal.shape[0], n, *signal.shape[2:]))
    electrons = rng.poisson(signal * GAIN) + rng.normal(0.0, READ_E, signal.shape)
    return np.clip(np.rint(electrons / GAIN), 0, sat_dn).astype(np.uint16)


def random_centres(rng, k, shape=(WIN, WIN)):
    h, w = shape
    return np.column_stack(
        [(w - 1) / 2 + rng.uniform(-0.5, 0.5, k), (h - 1) / 2 + rng.uniform(-0.5, 0.5, k)]
    )


def errors(res, centres):
    return res.u_px - centres[:, 0], res.v_px - centres[:, 1]


# --------------------------------------------------------------------------------------
# The generator itself
# --------------------------------------------------------------------------------------


def test_generator_is_exact_and_matches_supersampling():
    rng = np.random.default_rng(1)
    centres = random_centres(rng, 5)
    fourier = disc_profile(centres)
    axis = np.arange(WIN)
    for img, (uc, vc) in zip(fourier, centres, strict=True):
        brute = supersampled_disc((uc, vc))
        assert np.abs(img - brute).max() < 2e-3
        flux = img.sum()
        assert flux * disc_plateau(10, 0.5) == pytest.approx(np.pi * 25, rel=1e-9)
        # A band-limited image's grey centroid is its centre: no bias from the renderer.
        assert abs(img.sum(axis=0) @ axis / flux - uc) < 1e-4
        assert abs(img.sum(axis=1) @ axis / flux - vc) < 1e-4
        assert img.max() == pytest.approx(1.0, abs=1e-3)


# --------------------------------------------------------------------------------------
# Precision and bias
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("peak_dn", "goal_px"), [(3000, 0.01), (500, 1 / 30)])
def test_centroid_error_meets_goal(capsys, peak_dn, goal_px):
    rng = np.random.default_rng(peak_dn)
    centres = random_centres(rng, 1000)
    res = measure_windows(expose(rng, disc_profile(centres), peak_dn), **CAMERA)
    assert np.all(res.flags == 0)
    du, dv = errors(res, centres)
    rms_axis = np.sqrt(np.mean(np.r_[du, dv] ** 2))
    rms_radial = np.sqrt(np.mean(du**2 + dv**2))
    with capsys.disabled():
        print(
            f"\n10 px disc, peak {peak_dn} DN: centroid error RMS {rms_axis:.4f} px per axis, "
            f"{rms_radial:.4f} px radial (goal {goal_px:.4f}); median SNR "
            f"{np.median(res.snr):.0f}"
        )
    assert rms_radial <= goal_px


@pytest.mark.parametrize(
    ("profile", "peak_dn", "n_noise", "limit_px"),
    [
        ("disc", 3000, 300, 0.003),
        ("gauss", 3000, 300, 0.003),
        # At 500 DN the 4-sigma threshold sits at 9 % of the peak and the cut leaves
        # ~0.002-0.004 px of phase-dependent bias (noise-free: 0.0023 for this disc),
        # still < 15 % of the 1/30 px goal.
        ("disc", 500, 2000, 0.005),
    ],
)
def test_no_pixel_locking(capsys, profile, peak_dn, n_noise, limit_px):
    rng = np.random.default_rng(7)
    phases = np.linspace(0.0, 1.0, 10, endpoint=False)
    # Both axes step through a whole pixel, u and v at different phases.
    centres = np.column_stack([15.5 + phases, 15.5 + (phases + 0.35) % 1.0])
    make = disc_profile if profile == "disc" else gauss_profile
    # n_noise noise realisations of each phase, measured as separate windows.
    stack = expose(rng, make(centres), peak_dn, n=n_noise).reshape(-1, 1, WIN, WIN)
    res = measure_windows(stack, **CAMERA)
    du, dv = errors(res, np.repeat(centres, n_noise, axis=0))
    bias_u = du.reshape(-1, n_noise).mean(axis=1)
    bias_v = dv.reshape(-1, n_noise).mean(axis=1)
    noise = np.std(du) / np.sqrt(n_noise)
    with capsys.disabled():
        print(
            f"\n{profile}, peak {peak_dn} DN: bias over sub-pixel phase: u {bias_u.min():+.4f}"
            f"..{bias_u.max():+.4f}, v {bias_v.min():+.4f}..{bias_v.max():+.4f} px "
            f"(noise of each {noise:.4f})"
        )
    assert np.abs(bias_u).max() < limit_px
    assert np.abs(bias_v).max() < limit_px


def _noise_free(profiles, peak_dn):
    """Noise-free windows; the threshold then sits at the read-noise floor of 11.7 DN."""
    return (BG_DN + peak_dn * profiles)[:, None]


@pytest.mark.parametrize("peak_dn", [3000, 500])
def test_threshold_weights_bias_less_than_background_weights(capsys, peak_dn):
    # The two ways of keeping the pixels above the threshold, on noise-free images (so
    # only the method's own bias shows), threshold 4 x 11.7 DN as on the noisy ones.
    phases = np.linspace(0.0, 1.0, 20, endpoint=False)
    centres = np.column_stack([15.5 + phases, np.full(phases.size, 15.8)])
    opts = centroid._options(SAT_DN, 4.0, 0.0, 1e6, 11.7e6, None, 2.0)
    bias = {}
    for name, profiles in (("disc", disc_profile(centres)), ("gauss", gauss_profile(centres))):
        stack = _noise_free(profiles, peak_dn)
        for sub in (True, False):
            res = centroid._measure_stack(stack, opts, subtract_threshold=sub)
            bias[name, sub] = np.abs(res.u_px - centres[:, 0]).max()
    with capsys.disabled():
        print(
            f"\npeak {peak_dn} DN, max |bias| over phase (px): "
            + ", ".join(
                f"{n} I-thr {bias[n, True]:.4f} / I-bg {bias[n, False]:.4f}"
                for n in ("disc", "gauss")
            )
        )
    for name in ("disc", "gauss"):
        assert bias[name, True] < bias[name, False]
        assert bias[name, True] < 0.003


def test_threshold_weights_give_honest_sigma():
    # With I - background weights, pixels crossing the threshold add scatter the
    # propagated sigma misses; with I - threshold they do not.
    rng = np.random.default_rng(11)
    centres = np.tile([[15.7, 15.2]], (2000, 1))
    stack = expose(rng, gauss_profile(centres), 500)
    opts = centroid._options(SAT_DN, 4.0, 10.0, GAIN, READ_E, None, 2.0)
    ratio = {}
    for sub in (True, False):
        res = centroid._measure_stack(stack, opts, subtract_threshold=sub)
        ratio[sub] = np.mean(res.sigma_u_px) / np.std(res.u_px)
    assert ratio[True] == pytest.approx(1.0, abs=0.1)
    assert ratio[False] < 0.8


@pytest.mark.parametrize("peak_dn", [3000, 500])
def test_reported_sigma_matches_scatter(peak_dn):
    rng = np.random.default_rng(peak_dn + 1)
    centres = np.tile([[15.37, 15.81]], (1500, 1))
    stack = expose(rng, disc_profile(centres[:1]).repeat(1500, axis=0), peak_dn)
    res = measure_windows(stack, **CAMERA)
    du, dv = errors(res, centres)
    assert np.mean(res.sigma_u_px) / np.std(du) == pytest.approx(1.0, abs=0.2)
    assert np.mean(res.sigma_v_px) / np.std(dv) == pytest.approx(1.0, abs=0.2)
    # Without the gain only the background noise is propagated: a lower limit.
    bg_only = measure_windows(stack, saturation_dn=SAT_DN)
    assert np.all(bg_only.sigma_u_px < res.sigma_u_px)
    assert np.allclose(bg_only.u_px, res.u_px)


def test_averaging_exposures_reduces_scatter_by_sqrt_n():
    rng = np.random.default_rng(5)
    n = 16
    centres = random_centres(rng, 400)
    profiles = disc_profile(centres)
    single = measure_windows(expose(rng, profiles, 500), **CAMERA)
    many = measure_windows(expose(rng, profiles, 500, n=n), **CAMERA)
    assert np.all(many.n_exposures_used == n)
    assert np.all(many.flags == 0)
    assert many.exposure_flags.shape == (400, n)
    ratio = np.std(errors(many, centres)[0]) / np.std(errors(single, centres)[0])
    assert ratio == pytest.approx(1 / np.sqrt(n), rel=0.15)
    # The uncertainty of the mean follows, and agrees with the exposures' own scatter.
    assert np.median(many.sigma_u_px / single.sigma_u_px) == pytest.approx(0.25, rel=0.05)
    assert np.median(many.scatter_sigma_u_px / many.sigma_u_px) == pytest.approx(1.0, abs=0.1)
    assert np.std(errors(many, centres)[0]) / np.mean(many.sigma_u_px) == pytest.approx(
        1.0, abs=0.2
    )


def test_bad_exposures_are_left_out_of_the_average():
    rng = np.random.default_rng(6)
    centres = random_centres(rng, 50)
    stack = expose(rng, disc_profile(centres), 2000, n=5)
    # Exposure 2 of every window saturates (a glint), exposure 4 of window 0 is empty.
    stack[:, 2] = expose(rng, disc_profile(centres), 9000)[:, 0]
    stack[0, 4] = expose(rng, np.zeros((1, WIN, WIN)), 0)[0, 0]
    res = measure_windows(stack, **CAMERA)
    assert res.n_exposures_used[0] == 3
    assert np.all(res.n_exposures_used[1:] == 4)
    assert np.all(res.flags == TargetFlag.DROPPED_EXPOSURES)
    assert np.all(res.exposure_flags[:, 2] == TargetFlag.SATURATED)
    assert res.exposure_flags[0, 4] == TargetFlag.MISSING
    good = measure_windows(stack[:, [0, 1, 3]], **CAMERA)
    assert res.u_px[0] == pytest.approx(good.u_px[0])
    assert np.max(np.abs(errors(res, centres)[0])) < 0.03


# --------------------------------------------------------------------------------------
# Flags
# --------------------------------------------------------------------------------------


def test_saturated_target_is_reported_and_flagged():
    rng = np.random.default_rng(8)
    centres = random_centres(rng, 40)
    res = measure_windows(expose(rng, disc_profile(centres), 8000, n=3), **CAMERA)
    assert np.all(res.flags == TargetFlag.SATURATED)
    assert np.all(res.n_exposures_used == 3)
    du, dv = errors(res, centres)
    assert np.all(np.isfinite(du))
    # Clipped flat tops are still symmetric: the centre is fine, only untrusted.
    assert np.sqrt(np.mean(du**2 + dv**2)) < 0.02
    assert np.all(res.peak_dn <= SAT_DN - BG_DN + 30)


def test_missing_target():
    rng = np.random.default_rng(9)
    res = measure_windows(expose(rng, np.zeros((200, WIN, WIN)), 0), **CAMERA)
    assert np.all(res.flags == TargetFlag.MISSING)
    assert np.all(np.isnan(res.u_px)) and np.all(np.isnan(res.sigma_v_px))
    assert np.all(res.n_exposures_used == 0)
    assert res.flag_names()[0] == ["MISSING"]


def test_target_at_the_window_edge():
    rng = np.random.default_rng(10)
    centres = np.array([[4.0, 16.2], [16.0, 28.5], [15.6, 15.4]])
    res = measure_windows(expose(rng, disc_profile(centres), 2000), **CAMERA)
    assert res.flags.tolist() == [TargetFlag.EDGE, TargetFlag.EDGE, TargetFlag.OK]
    assert np.isfinite(res.u_px).all()


def test_faint_targets():
    rng = np.random.default_rng(12)
    centres = random_centres(rng, 300)
    faint = measure_windows(expose(rng, disc_profile(centres, diameter=6), 40), **CAMERA)
    found = (faint.flags & TargetFlag.MISSING) == 0
    assert found.sum() > 150
    is_faint = (faint.flags[found] & TargetFlag.FAINT) != 0
    # FAINT is exactly SNR below min_snr; most of these targets are.
    assert np.array_equal(is_faint, faint.snr[found] < 10.0)
    assert is_faint.mean() > 0.5
    bright = measure_windows(expose(rng, disc_profile(centres[:20]), 500), **CAMERA)
    assert np.all(bright.flags == 0)
    snr = float(np.min(bright.snr))
    strict = measure_windows(
        expose(rng, disc_profile(centres[:20]), 500), min_snr=2 * snr, **CAMERA
    )
    assert np.all(strict.flags == TargetFlag.FAINT)


def test_contaminated_windows():
    rng = np.random.default_rng(13)
    one = disc_profile([[16.1, 15.8]])
    # A second target in the window, well apart.
    two = one + 0.5 * disc_profile([[16.1, 5.0]], diameter=4)
    # Two targets merged into one elongated blob.
    merged = disc_profile([[11.0, 15.8]]) + disc_profile([[21.0, 15.8]])
    # A blob much larger than expected (a glint).
    big = disc_profile([[16.0, 16.0]], diameter=18)
    # A faint far neighbour (< 5 % of the flux): harmless, not flagged.
    weak = one + 0.03 * disc_profile([[5.0, 5.0]], diameter=4)
    # A brighter neighbour off the window's centre does not take the target's place.
    bright = 0.3 * one + 3.0 * disc_profile([[26.0, 26.0]], diameter=4)
    profiles = np.concatenate([one, two, merged, big, weak, bright])
    res = measure_windows(expose(rng, profiles, 2000), expected_size_px=10, **CAMERA)
    c = int(TargetFlag.CONTAMINATED)
    assert res.flags.tolist() == [0, c, c, c, 0, c]
    assert res.u_px[5] == pytest.approx(16.1, abs=0.05)
    assert res.v_px[5] == pytest.approx(15.8, abs=0.05)
    assert res.elongation[2] > 2.0 and res.size_px[3] > 15
    assert res.size_px[0] == pytest.approx(10, abs=1.0)
    assert res.elongation[0] < 1.1
    # The target blob is still the one measured next to a separate neighbour.
    assert res.u_px[1] == pytest.approx(16.1, abs=0.05)
    assert res.v_px[1] == pytest.approx(15.8, abs=0.05)
    # Without an expected size, size alone flags nothing.
    assert measure_windows(expose(rng, big, 2000), **CAMERA).flags[0] == 0


def test_flag_names_round_trip():
    value = TargetFlag.SATURATED | TargetFlag.EDGE | TargetFlag.DROPPED_EXPOSURES
    names = flag_names(value)
    assert names == ["SATURATED", "EDGE", "DROPPED_EXPOSURES"]
    assert flags_from_names(names) == value
    assert flag_names(np.int64(0)) == []
    assert flags_from_names([]) == TargetFlag.OK
    with pytest.raises(InputError):
        flags_from_names(["BLURRY"])
    with pytest.raises(InputError):
        flag_names(1 << 10)


# --------------------------------------------------------------------------------------
# Input
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("stack", "options"),
    [
        (np.zeros((2, 32, 32)), {}),
        (np.zeros((2, 1, 6, 32)), {}),
        (np.zeros((2, 0, 32, 32)), {}),
        (np.full((1, 1, 32, 32), np.nan), {}),
        (np.zeros((1, 1, 32, 32), dtype=bool), {}),
        (np.zeros((1, 1, 32, 32)), {"read_noise_e": 5.0}),
        (np.zeros((1, 1, 32, 32)), {"threshold_sigma": 0.0}),
        (np.zeros((1, 1, 32, 32)), {"gain_e_per_dn": -1.0}),
        (np.zeros((1, 1, 32, 32)), {"max_elongation": 0.5}),
        (np.zeros((1, 1, 32, 32)), {"saturation_dn": float("nan")}),
    ],
)
def test_bad_input_raises(stack, options):
    with pytest.raises(InputError):
        measure_windows(stack, **{"saturation_dn": SAT_DN, **options})


def test_no_windows_and_float_input():
    empty = measure_windows(np.zeros((0, 1, 32, 32), dtype=np.uint16), saturation_dn=SAT_DN)
    assert isinstance(empty, CentroidResult) and len(empty) == 0
    rng = np.random.default_rng(14)
    centres = random_centres(rng, 10)
    stack = expose(rng, disc_profile(centres), 2000)
    as_int = measure_windows(stack, **CAMERA)
    as_float = measure_windows(stack.astype(np.float32), **CAMERA)
    assert np.allclose(as_int.u_px, as_float.u_px, atol=1e-9)


# --------------------------------------------------------------------------------------
# Targets on a sensor
# --------------------------------------------------------------------------------------


class CountingFrames(FrameSource):
    """Frames in memory that count what is read."""

    def __init__(self, data):
        self.camera_id = "counting"
        self.data = data
        self.calls = []

    @property
    def shape(self):
        return self.data.shape

    def window(self, u0, v0, width, height):
        self._check(u0, v0, width, height)
        self.calls.append((u0, v0, width, height))
        return self.data[:, v0 : v0 + height, u0 : u0 + width]


def render_frame(rng, centres, *, shape=(600, 800), peak_dn=2000, n=3):
    """Whole frames with a 10 px disc at each centre (each computed in a 48 px tile)."""
    frame = np.zeros(shape)
    tile = 48
    for uc, vc in centres:
        u0, v0 = int(uc) - tile // 2, int(vc) - tile // 2
        img = disc_profile([[uc - u0, vc - v0]], shape=(tile, tile))[0]
        lo_u, lo_v = max(u0, 0), max(v0, 0)
        hi_u, hi_v = min(u0 + tile, shape[1]), min(v0 + tile, shape[0])
        frame[lo_v:hi_v, lo_u:hi_u] += img[lo_v - v0 : hi_v - v0, lo_u - u0 : hi_u - u0]
    return expose(rng, frame[None], peak_dn, n=n)[0]


def grid_centres(rng, shape=(600, 800), step=80, margin=40):
    u, v = np.meshgrid(
        np.arange(margin, shape[1] - margin, step), np.arange(margin, shape[0] - margin, step)
    )
    return np.column_stack([u.ravel(), v.ravel()]) + rng.uniform(-0.5, 0.5, (u.size, 2))


def test_measure_targets_reads_only_the_windows():
    rng = np.random.default_rng(20)
    centres = grid_centres(rng)
    frames = render_frame(rng, centres)
    source = CountingFrames(frames)
    # Predictions off by up to 2 px: the window still holds the target.
    predicted = centres + rng.uniform(-2, 2, centres.shape)
    res = measure_targets(source, predicted, window_px=32, **CAMERA)
    assert np.all(res.flags == 0)
    assert np.sqrt(np.mean(np.sum((res.uv_px - centres) ** 2, axis=1))) < 0.01
    assert len(source.calls) == len(centres)
    read = sum(w * h for _, _, w, h in source.calls) * frames.shape[0]
    assert read == len(centres) * 32 * 32 * frames.shape[0]
    assert read < 0.2 * frames.size
    # The same as measuring the windows directly, shifted by their origins.
    u0, v0 = source.calls[0][:2]
    direct = measure_windows(frames[None, :, v0 : v0 + 32, u0 : u0 + 32], **CAMERA)
    assert res.u_px[0] == pytest.approx(direct.u_px[0] + u0, abs=1e-12)
    assert res.v_px[0] == pytest.approx(direct.v_px[0] + v0, abs=1e-12)
    # The window is centred on the nearest pixel of the prediction.
    assert u0 == int(np.floor(predicted[0, 0] + 0.5)) - 16


def test_measure_targets_at_and_beyond_the_sensor_edge():
    rng = np.random.default_rng(21)
    shape = (200, 300)
    inside = np.array([[150.3, 100.6], [9.4, 100.2], [150.2, 190.7]])  # two near edges
    frames = render_frame(rng, inside, shape=shape)
    predicted = np.vstack([inside, [[-20.0, 50.0], [np.nan, 10.0], [299.0, 199.3]]])
    source = CountingFrames(frames)
    res = measure_targets(source, predicted, window_px=32, **CAMERA)
    edge, missing = int(TargetFlag.EDGE), int(TargetFlag.MISSING)
    # The corner window was cut (EDGE) and holds no target (MISSING).
    assert res.flags.tolist() == [0, edge, edge, missing, missing, missing | edge]
    assert np.allclose(res.uv_px[:3], inside, atol=0.03)
    assert np.all(res.n_exposures_used[3:] == 0)
    # Off-sensor and NaN predictions read nothing; the corner window is background only.
    assert len(source.calls) == 4


def test_measure_targets_with_array_and_roi_frames():
    rng = np.random.default_rng(22)
    centres = grid_centres(rng)[:12]
    frames = render_frame(rng, centres)
    by_array = measure_targets(ArrayFrames("cam", frames), centres, window_px=32, **CAMERA)
    # A multi-ROI camera that read 40 px ROIs around all targets but the last.
    origins = np.floor(centres[:-1]).astype(int) - 20
    windows = np.stack([frames[:, v : v + 40, u : u + 40] for u, v in origins])
    roi = RoiFrames("cam", origins, windows, width_px=800, height_px=600)
    by_roi = measure_targets(roi, centres, window_px=32, **CAMERA)
    # The same pixels give the same numbers (to rounding: the batches differ).
    assert np.allclose(by_roi.uv_px[:-1], by_array.uv_px[:-1], rtol=0, atol=1e-12)
    assert np.allclose(by_roi.sigma_v_px[:-1], by_array.sigma_v_px[:-1], rtol=1e-12)
    assert by_roi.flags[-1] == TargetFlag.MISSING and by_array.flags[-1] == 0
    assert np.isnan(by_roi.u_px[-1])


@pytest.mark.parametrize(
    ("uv", "options"),
    [
        (np.zeros((3,)), {"window_px": 32, "saturation_dn": SAT_DN}),
        (np.zeros((3, 2)), {"window_px": 4, "saturation_dn": SAT_DN}),
        (np.zeros((3, 2)), {"window_px": 32}),
        (np.zeros((3, 2)), {"window_px": 32, "saturation_dn": SAT_DN, "radius": 3}),
        (np.zeros((3, 2)), {"window_px": 32, "saturation_dn": SAT_DN, "min_snr": -1}),
    ],
)
def test_measure_targets_bad_input(uv, options):
    source = ArrayFrames("cam", np.zeros((1, 100, 100), dtype=np.uint16))
    with pytest.raises(InputError):
        measure_targets(source, uv, **options)
