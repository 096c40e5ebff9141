"""Per-vertex temporal filters: the baselines users apply to captures today.

Each filter smooths every vertex coordinate independently along time: it takes and returns
``(T, n, 3)`` arrays (float64) and knows nothing of the mesh. They are what the shape-space flow of
:mod:`mocapclean.clean` is measured against (``bench/bench_quality.py``), and what a user can run
to compare. Every filter is a plain function ``name(points, *, parameters) -> points`` with its
parameters keyword-only and checked, so that new ones (Butterworth, One Euro, bilateral) sit beside
these and a benchmark can sweep all of them alike through :data:`FILTERS`.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.ndimage
import scipy.signal

__all__ = ["FILTERS", "gaussian_filter", "savitzky_golay_filter"]


def _frames(points: np.ndarray, minimum: int = 1) -> np.ndarray:
    """``points`` as float64 ``(T, n, 3)`` with ``T >= minimum``, or a ValueError."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[0] < minimum:
        raise ValueError(f"points must have shape (T >= {minimum}, n, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points contain NaN or infinite values")
    return points


def gaussian_filter(points: np.ndarray, *, sigma: float) -> np.ndarray:
    """Gaussian smoothing of every vertex coordinate along time.

    The ends are extended with mode ``'nearest'`` (the first and last frame repeated), as in
    DCC "smooth" tools: a capture does not continue backwards in time as its mirror image,
    and ``'reflect'`` would put a velocity corner at the ends. A linear motion is therefore
    biased towards the held value within about ``2 * sigma`` frames of each end (the price of
    any symmetric kernel at a border); inside, constant and linear motions pass unchanged.

    Parameters
    ----------
    points : (T, n, 3) float array
        The frames, ``T >= 1``.
    sigma : float
        Standard deviation of the kernel in frames (> 0). The kernel is truncated at 4 sigma.
        White noise of variance ``v`` keeps variance ``v / (2 sigma sqrt(pi))`` (for sigma
        above about 1).

    Returns
    -------
    (T, n, 3) float64

    Raises
    ------
    ValueError
        A bad shape, NaN/inf points, or a sigma that is not a positive finite number.
    """
    points = _frames(points)
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not math.isfinite(sigma) or sigma <= 0:
        raise ValueError(f"sigma must be a positive finite number (frames), got {sigma!r}")
    return scipy.ndimage.gaussian_filter1d(points, float(sigma), axis=0, mode="nearest")


def savitzky_golay_filter(points: np.ndarray, *, window: int, order: int) -> np.ndarray:
    """Savitzky-Golay smoothing (a least-squares polynomial in a sliding window) along time.

    Mode ``'interp'``: the first and last ``window // 2`` frames take the value of the
    polynomial fitted to the first (last) whole window, so polynomials of degree up to
    ``order`` pass unchanged everywhere, ends included.

    Parameters
    ----------
    points : (T, n, 3) float array
        The frames, ``T >= window``.
    window : int
        Frames in the window: odd, ``> order``.
    order : int
        Degree of the polynomial, ``>= 0``. White noise of variance ``v`` keeps variance
        ``v * h[window // 2]`` inside, ``h`` the filter's coefficients (``3 (3 w^2 - 7) / (4 w (w^2 - 4))``
        for orders 2 and 3, ``w`` the window).

    Returns
    -------
    (T, n, 3) float64

    Raises
    ------
    ValueError
        A bad shape, NaN/inf points, an even window, ``order >= window``, or fewer frames
        than the window.
    """
    for name, value in (("window", window), ("order", order)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}")
    if window % 2 == 0 or window <= order:
        raise ValueError(f"window must be odd and greater than order = {order}, got {window}")
    points = _frames(points, minimum=int(window))
    return scipy.signal.savgol_filter(points, int(window), int(order), axis=0, mode="interp")


#: Filter name -> function, for tools that sweep or choose filters by name.
FILTERS = {"gaussian": gaussian_filter, "savitzky_golay": savitzky_golay_filter}
