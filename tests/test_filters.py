"""Per-vertex temporal filters: exactness on motions they must keep, noise reduction, validation."""

import numpy as np
import pytest

from mocapclean.filters import FILTERS, gaussian_filter, savitzky_golay_filter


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


def test_outputs_are_float64_of_the_input_shape_and_inputs_untouched():
    points = np.random.default_rng(4).normal(size=(12, 4, 3)).astype(np.float32)
    before = points.copy()
    for out in (gaussian_filter(points, sigma=1.0), savitzky_golay_filter(points, window=5, order=2)):
        assert out.shape == points.shape and out.dtype == np.float64
    np.testing.assert_array_equal(points, before)


def test_registry_names_the_filters():
    assert FILTERS == {"gaussian": gaussian_filter, "savitzky_golay": savitzky_golay_filter}


@pytest.mark.parametrize("shape", [(10, 4), (10, 4, 2), (0, 4, 3)])
def test_bad_shapes_are_refused(shape):
    points = np.zeros(shape)
    with pytest.raises(ValueError, match="shape"):
        gaussian_filter(points, sigma=1.0)
    with pytest.raises(ValueError, match="shape"):
        savitzky_golay_filter(points, window=5, order=2)


def test_non_finite_points_are_refused():
    points = np.zeros((10, 4, 3))
    points[3, 1, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        gaussian_filter(points, sigma=1.0)
    with pytest.raises(ValueError, match="NaN"):
        savitzky_golay_filter(points, window=5, order=2)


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
