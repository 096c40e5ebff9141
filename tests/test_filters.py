"""Per-vertex temporal filters: exactness on motions they must keep, noise reduction, validation."""

import numpy as np
import pytest

from mocapclean.filters import (
    FILTERS,
    bilateral_filter,
    butterworth_filter,
    gaussian_filter,
    one_euro_filter,
    savitzky_golay_filter,
)

#: One valid setting of every filter, for the tests that every filter must pass alike.
SETTINGS = {
    "gaussian": dict(sigma=1.0),
    "savitzky_golay": dict(window=5, order=2),
    "butterworth": dict(order=4, cutoff=0.1),
    "one_euro": dict(min_cutoff=1.0, beta=0.5),
    "bilateral": dict(sigma_t=1.5, sigma_r=0.2),
}


def _polynomial_motion(degree, T=40, n=7, seed=0):
    """Every vertex coordinate a random polynomial of ``degree`` in time, shape (T, n, 3)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(-1.0, 1.0, T)
    coefficients = rng.normal(size=(degree + 1, n, 3))
    return sum(c * t[:, None, None] ** k for k, c in enumerate(coefficients))


def test_constant_kept_by_every_filter():
    points = np.broadcast_to(np.random.default_rng(1).normal(size=(5, 3)), (30, 5, 3))
    np.testing.assert_allclose(gaussian_filter(points, sigma=3.0), points, atol=1e-12)
    np.testing.assert_allclose(savitzky_golay_filter(points, window=9, order=2), points, atol=1e-12)
    # A constant is every filter's fixed point: a normalized average of equal values, the
    # steady state of a recursion started on it. Only rounding separates them.
    for name, parameters in SETTINGS.items():
        np.testing.assert_allclose(FILTERS[name](points, **parameters), points, atol=1e-12, err_msg=name)


def test_gaussian_keeps_linear_motion_away_from_the_ends():
    points = _polynomial_motion(1, T=60)
    sigma = 2.5
    out = gaussian_filter(points, sigma=sigma)
    # 'nearest' holds the end frames, so only frames beyond the 4-sigma kernel reach are exact.
    inner = slice(int(4 * sigma) + 1, -int(4 * sigma) - 1)
    np.testing.assert_allclose(out[inner], points[inner], atol=1e-12)
    assert np.abs(out[0] - points[0]).max() > 1e-3


@pytest.mark.parametrize("order", [2, 3, 4])
@pytest.mark.parametrize("window", [5, 11, 21])
def test_savitzky_golay_keeps_polynomials_up_to_its_order_everywhere(window, order):
    if window <= order:
        pytest.skip("window must exceed order")
    for degree in range(order + 1):
        points = _polynomial_motion(degree, T=40, seed=degree)
        np.testing.assert_allclose(savitzky_golay_filter(points, window=window, order=order), points, atol=1e-10)


def test_savitzky_golay_does_not_keep_a_higher_degree():
    points = _polynomial_motion(3, T=40)
    assert np.abs(savitzky_golay_filter(points, window=11, order=2) - points).max() > 1e-4


def _variance_ratio(filtered, noise):
    # Interior frames only: the ends see a different (one-sided or held) kernel.
    return filtered[20:-20].var() / noise[20:-20].var()


@pytest.mark.parametrize("sigma", [1.5, 4.0])
def test_gaussian_reduces_white_noise_variance_by_the_kernel_energy(sigma):
    noise = np.random.default_rng(2).normal(size=(400, 200, 3))
    # A unit-area Gaussian kernel has squared sum 1 / (2 sigma sqrt(pi)).
    expected = 1.0 / (2.0 * sigma * np.sqrt(np.pi))
    assert _variance_ratio(gaussian_filter(noise, sigma=sigma), noise) == pytest.approx(expected, rel=0.03)


@pytest.mark.parametrize("window", [5, 15, 31])
def test_savitzky_golay_reduces_white_noise_variance_by_its_centre_coefficient(window):
    noise = np.random.default_rng(3).normal(size=(400, 200, 3))
    # The filter is a projection, so its coefficients' squared sum is its centre coefficient;
    # for orders 2 and 3 that is 3 (3 w^2 - 7) / (4 w (w^2 - 4)).
    expected = 3.0 * (3.0 * window**2 - 7.0) / (4.0 * window * (window**2 - 4.0))
    for order in (2, 3):
        ratio = _variance_ratio(savitzky_golay_filter(noise, window=window, order=order), noise)
        assert ratio == pytest.approx(expected, rel=0.03)


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_outputs_are_float64_of_the_input_shape_and_inputs_untouched(name):
    for points in (
        np.random.default_rng(4).normal(size=(12, 4, 3)).astype(np.float32),
        np.random.default_rng(5).normal(size=(12, 4, 3)),
    ):
        before = points.copy()
        out = FILTERS[name](points, **SETTINGS[name])
        assert out.shape == points.shape and out.dtype == np.float64
        assert not np.shares_memory(out, points)
        np.testing.assert_array_equal(points, before)


def test_registry_names_the_filters():
    assert FILTERS == {
        "gaussian": gaussian_filter,
        "savitzky_golay": savitzky_golay_filter,
        "butterworth": butterworth_filter,
        "one_euro": one_euro_filter,
        "bilateral": bilateral_filter,
    }


@pytest.mark.parametrize("name", sorted(SETTINGS))
@pytest.mark.parametrize("shape", [(10, 4), (10, 4, 2), (0, 4, 3)])
def test_bad_shapes_are_refused(name, shape):
    with pytest.raises(ValueError, match="shape"):
        FILTERS[name](np.zeros(shape), **SETTINGS[name])


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_non_finite_points_are_refused(name):
    for bad in (np.nan, np.inf):
        points = np.zeros((10, 4, 3))
        points[3, 1, 2] = bad
        with pytest.raises(ValueError, match="NaN"):
            FILTERS[name](points, **SETTINGS[name])


@pytest.mark.parametrize("sigma", [0, -1.0, np.inf, np.nan, True, "2"])
def test_gaussian_refuses_bad_sigma(sigma):
    with pytest.raises(ValueError, match="sigma"):
        gaussian_filter(np.zeros((10, 4, 3)), sigma=sigma)


@pytest.mark.parametrize(
    "window, order, match",
    [(6, 2, "odd"), (3, 3, "greater"), (5, -1, "order"), (5.0, 2, "integer"), (5, True, "integer"), (11, 2, "T >= 11")],
)
def test_savitzky_golay_refuses_bad_parameters(window, order, match):
    with pytest.raises(ValueError, match=match):
        savitzky_golay_filter(np.zeros((10, 4, 3)), window=window, order=order)


def test_parameters_are_keyword_only():
    with pytest.raises(TypeError):
        gaussian_filter(np.zeros((10, 4, 3)), 1.0)
    with pytest.raises(TypeError):
        savitzky_golay_filter(np.zeros((10, 4, 3)), 5, 2)
    with pytest.raises(TypeError):
        butterworth_filter(np.zeros((10, 4, 3)), 4, 0.1)
    with pytest.raises(TypeError):
        one_euro_filter(np.zeros((10, 4, 3)), 1.0, 0.5)
    with pytest.raises(TypeError):
        bilateral_filter(np.zeros((10, 4, 3)), 1.5, 0.2)


# --- Butterworth (zero-phase) ---


def _decay(order, cutoff):
    """Decay time in frames of the slowest pole of a Butterworth low-pass: what its pad must cover."""
    return 1.0 / (2.0 * np.pi * cutoff * np.sin(np.pi / (2.0 * order)))


@pytest.mark.parametrize("order", [1, 2, 4, 8])
@pytest.mark.parametrize("cutoff", [0.05, 0.1, 0.25])
def test_butterworth_keeps_linear_motion(order, cutoff):
    points = _polynomial_motion(1, T=400)
    step = np.abs(points[1] - points[0]).max()
    error = np.abs(butterworth_filter(points, order=order, cutoff=cutoff) - points).max(axis=(1, 2)) / step
    # The odd extension continues a line exactly; what is left is the start-up transient of the
    # recursion, mostly spent in the 8-tau pad: about 1e-3 of a frame's motion remains at the
    # end frames (measured up to 1.4e-3, order 8 at 0.25), and beyond another 8 tau inside it
    # has decayed below 1e-5 of it (measured up to 6e-6: the slowest pole's tau is the analog
    # estimate, a little short at high cutoffs).
    inner = int(np.ceil(8 * _decay(order, cutoff))) + 1
    assert error[inner:-inner].max() < 1e-5
    assert error.max() < 3e-3


def test_butterworth_on_short_captures():
    # The pad is cut to T - 1 frames (filtfilt refuses more); one frame is returned as it is.
    rng = np.random.default_rng(6)
    for T in (1, 2, 3, 5, 12):
        points = rng.normal(size=(T, 4, 3))
        out = butterworth_filter(points, order=4, cutoff=0.05)
        assert out.shape == points.shape and np.all(np.isfinite(out))
    one = rng.normal(size=(1, 4, 3))
    np.testing.assert_array_equal(butterworth_filter(one, order=2, cutoff=0.1), one)
    constant = np.broadcast_to(one, (3, 4, 3))
    np.testing.assert_allclose(butterworth_filter(constant, order=8, cutoff=0.02), constant, atol=1e-12)


def test_butterworth_keeps_the_end_frames_noise_included():
    noise = np.random.default_rng(14).normal(size=(60, 50, 3))
    out = butterworth_filter(noise, order=2, cutoff=0.1)
    # The odd extension is point-symmetric about each end frame, and a zero-phase filter keeps the
    # centre of a point-symmetric signal: the ends stay (up to the cut transient, 1e-3 of them here)
    # while the frames inside are smoothed.
    assert np.abs(out[[0, -1]] - noise[[0, -1]]).max() < 1e-3 * np.abs(noise[[0, -1]]).max()
    assert _variance_ratio(out, noise) < 0.3


@pytest.mark.parametrize("order, cutoff", [(2, 0.1), (4, 0.05), (4, 0.2), (8, 0.1)])
def test_butterworth_reduces_white_noise_variance_by_its_squared_response(order, cutoff):
    noise = np.random.default_rng(7).normal(size=(400, 200, 3))
    # Forward and backward: the power response is |H|^4 = (1 + (tan(pi f) / tan(pi fc))^(2N))^-2,
    # and white noise keeps its integral over f in (-1/2, 1/2).
    f = np.linspace(-0.5, 0.5, 200_001)
    expected = np.trapezoid((1.0 + (np.tan(np.pi * f) / np.tan(np.pi * cutoff)) ** (2 * order)) ** -2.0, f)
    ratio = _variance_ratio(butterworth_filter(noise, order=order, cutoff=cutoff), noise)
    assert ratio == pytest.approx(expected, rel=0.03)


def test_butterworth_halves_a_sine_at_its_cutoff_and_keeps_a_slow_one():
    T, cutoff = 400, 0.1
    t = np.arange(T)
    for frequency, gain in ((cutoff, 0.5), (0.01, 1.0)):
        points = np.broadcast_to(np.sin(2 * np.pi * frequency * t)[:, None, None], (T, 2, 3))
        out = butterworth_filter(points, order=4, cutoff=cutoff)
        # Zero phase: the output is the input scaled, in phase (checked away from the ends).
        np.testing.assert_allclose(out[100:-100], gain * points[100:-100], atol=2e-3)


@pytest.mark.parametrize(
    "order, cutoff, match",
    [
        (0, 0.1, "order"),
        (13, 0.1, "order"),
        (4.0, 0.1, "integer"),
        (True, 0.1, "integer"),
        (4, 0.0, "cutoff"),
        (4, -0.1, "cutoff"),
        (4, 0.5, "cutoff"),
        (4, np.nan, "cutoff"),
        (4, "0.1", "cutoff"),
    ],
)
def test_butterworth_refuses_bad_parameters(order, cutoff, match):
    with pytest.raises(ValueError, match=match):
        butterworth_filter(np.zeros((10, 4, 3)), order=order, cutoff=cutoff)


# --- One Euro ---


def test_one_euro_with_a_huge_min_cutoff_is_near_identity():
    points = _polynomial_motion(3, T=40) + np.random.default_rng(8).normal(scale=0.1, size=(40, 7, 3))
    out = one_euro_filter(points, min_cutoff=1e6, beta=0.0)
    # alpha = 1 / (1 + fps / (2 pi 1e6)) = 1 - 3.8e-6: each frame keeps 3.8e-6 of the gap to the
    # previous output, a gap no larger than the largest step of the input.
    step = np.abs(np.diff(points, axis=0)).max()
    assert np.abs(out - points).max() < 1e-5 * step
    assert out[0] is not points[0] and np.array_equal(out[0], points[0])


@pytest.mark.parametrize("min_cutoff", [0.5, 2.0, 8.0])
def test_one_euro_at_rest_is_a_first_order_low_pass(min_cutoff):
    noise = np.random.default_rng(9).normal(size=(400, 200, 3))
    # beta = 0: y_t = y_t-1 + a (x_t - y_t-1), whose white-noise gain is a / (2 - a).
    a = 1.0 / (1.0 + 24.0 / (2.0 * np.pi * min_cutoff))
    ratio = _variance_ratio(one_euro_filter(noise, min_cutoff=min_cutoff, beta=0.0), noise)
    assert ratio == pytest.approx(a / (2.0 - a), rel=0.03)


def test_one_euro_follows_fast_motion_with_beta_and_shares_the_cutoff_of_a_point():
    T = 60
    t = np.arange(T) / 24.0
    # One vertex moving fast along x and one still; the fast one lags less with beta > 0.
    points = np.zeros((T, 2, 3))
    points[:, 0, 0] = 10.0 * t
    lag = {
        beta: abs(one_euro_filter(points, min_cutoff=0.5, beta=beta)[-1, 0, 0] - points[-1, 0, 0]) for beta in (0, 1)
    }
    assert lag[1] < 0.2 * lag[0]
    # The cutoff is the vertex's: its y and z follow as fast as its x does. A motion along the
    # diagonal, filtered, stays on the diagonal (a per-coordinate speed would give each its own).
    diagonal = np.zeros((T, 1, 3))
    diagonal[:, 0, :] = np.outer(10.0 * t**2, [1.0, 0.2, 0.05])
    out = one_euro_filter(diagonal, min_cutoff=0.5, beta=1.0)
    np.testing.assert_allclose(out[:, 0, 1], 0.2 * out[:, 0, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out[:, 0, 2], 0.05 * out[:, 0, 0], rtol=1e-12, atol=1e-12)


def test_one_euro_depends_on_the_frame_rate():
    points = _polynomial_motion(2, T=30) + np.random.default_rng(10).normal(scale=0.05, size=(30, 7, 3))
    # The cutoffs are in hertz: at 48 fps the same cutoff spans twice the frames, smoothing more.
    at_24 = one_euro_filter(points, min_cutoff=1.0, beta=0.0)
    at_48 = one_euro_filter(points, min_cutoff=1.0, beta=0.0, fps=48.0)
    np.testing.assert_array_equal(at_24, one_euro_filter(points, min_cutoff=1.0, beta=0.0, fps=24.0))
    assert np.abs(np.diff(at_48, 2, axis=0)).mean() < np.abs(np.diff(at_24, 2, axis=0)).mean()


@pytest.mark.parametrize(
    "parameters, match",
    [
        (dict(min_cutoff=0.0, beta=0.1), "min_cutoff"),
        (dict(min_cutoff=np.inf, beta=0.1), "min_cutoff"),
        (dict(min_cutoff=1.0, beta=-0.1), "beta"),
        (dict(min_cutoff=1.0, beta=np.nan), "beta"),
        (dict(min_cutoff=1.0, beta=None), "beta"),
        (dict(min_cutoff=1.0, beta=0.1, d_cutoff=0.0), "d_cutoff"),
        (dict(min_cutoff=1.0, beta=0.1, fps=-24.0), "fps"),
        (dict(min_cutoff=1.0, beta=0.1, fps=True), "fps"),
    ],
)
def test_one_euro_refuses_bad_parameters(parameters, match):
    with pytest.raises(ValueError, match=match):
        one_euro_filter(np.zeros((10, 4, 3)), **parameters)


# --- Bilateral ---


def _gaussian_average(points, sigma_t):
    """The truncated (at ceil(3 sigma_t)) Gaussian average along time, renormalized at the ends."""
    T = len(points)
    gap = np.subtract.outer(np.arange(T), np.arange(T))
    weights = np.where(np.abs(gap) <= np.ceil(3 * sigma_t), np.exp(-(gap**2) / (2 * sigma_t**2)), 0.0)
    return np.einsum("ts,snk->tnk", weights / weights.sum(axis=1, keepdims=True), points)


@pytest.mark.parametrize("sigma_t", [0.5, 1.0, 2.5])
def test_bilateral_with_a_huge_sigma_r_is_the_normalized_gaussian_average(sigma_t):
    points = _polynomial_motion(3, T=25) + np.random.default_rng(11).normal(scale=0.1, size=(25, 7, 3))
    expected = _gaussian_average(points, sigma_t)
    # The squared distances are O(1) here: at sigma_r = 1e6 the range weights are 1 - 1e-12.
    np.testing.assert_allclose(bilateral_filter(points, sigma_t=sigma_t, sigma_r=1e6), expected, atol=1e-10)
    np.testing.assert_allclose(bilateral_filter(points, sigma_t=sigma_t, sigma_r=np.inf), expected, atol=1e-12)


def test_bilateral_reduces_white_noise_by_its_kernel_and_keeps_a_step():
    sigma_t = 2.0
    noise = np.random.default_rng(12).normal(size=(400, 200, 3))
    # Inside, with the range weights all 1, the gain is sum w^2 / (sum w)^2 of the kernel.
    k = np.arange(-6, 7)
    w = np.exp(-(k**2) / (2 * sigma_t**2))
    ratio = _variance_ratio(bilateral_filter(noise, sigma_t=sigma_t, sigma_r=np.inf), noise)
    assert ratio == pytest.approx(np.sum(w**2) / np.sum(w) ** 2, rel=0.03)
    # With sigma_r of 3 noise standard deviations, noise is still averaged (less: its far samples
    # weigh less) ...
    tight = _variance_ratio(bilateral_filter(noise, sigma_t=sigma_t, sigma_r=3.0 * np.sqrt(3.0)), noise)
    assert ratio < tight < 0.5
    # ... but a step of 100 deviations is kept where the Gaussian blurs it over the window.
    step = np.zeros((40, 50, 3))
    step[20:] = 1.0
    step += np.random.default_rng(13).normal(scale=0.01, size=step.shape)
    out = bilateral_filter(step, sigma_t=sigma_t, sigma_r=0.05)
    assert np.abs(out[18:22] - np.round(step[18:22])).max() < 0.05
    assert np.abs(_gaussian_average(step, sigma_t)[19] - 0.0).min() > 0.2


@pytest.mark.parametrize(
    "parameters, match",
    [
        (dict(sigma_t=0.0, sigma_r=1.0), "sigma_t"),
        (dict(sigma_t=np.inf, sigma_r=1.0), "sigma_t"),
        (dict(sigma_t=1.0, sigma_r=0.0), "sigma_r"),
        (dict(sigma_t=1.0, sigma_r=-1.0), "sigma_r"),
        (dict(sigma_t=1.0, sigma_r=np.nan), "sigma_r"),
        (dict(sigma_t="1", sigma_r=1.0), "sigma_t"),
    ],
)
def test_bilateral_refuses_bad_parameters(parameters, match):
    with pytest.raises(ValueError, match=match):
        bilateral_filter(np.zeros((10, 4, 3)), **parameters)
