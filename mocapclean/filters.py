"""Per-vertex temporal filters: the baselines users apply to captures today.

Each filter smooths every vertex coordinate independently along time: it takes and returns
``(T, n, 3)`` arrays (float64) and knows nothing of the mesh. They are what the shape-space flow of
:mod:`mocapclean.clean` is measured against (``bench/bench_quality.py``), and what a user can run
to compare. Every filter is a plain function ``name(points, *, parameters) -> points`` with its
parameters keyword-only and checked (a ValueError, naming it, for a parameter outside the range
its description gives, as for points of another shape or with NaN or infinite values), so that a
benchmark can sweep all of them alike through :data:`FILTERS`:

* :func:`gaussian_filter`, :func:`savitzky_golay_filter`: the "smooth" tools of DCC packages;
* :func:`butterworth_filter`: zero-phase low-pass (forward and backward), the biomechanics and
  marker-cleaning standard;
* :func:`one_euro_filter`: the adaptive causal low-pass of interactive tracking (Casiez et al. 2012);
* :func:`bilateral_filter`: edge-preserving temporal smoothing of each vertex trajectory, as
  Vlasic et al. (2008) applied to their mesh captures.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.ndimage
import scipy.signal

from mocapclean.config import DEFAULT_FPS

__all__ = [
    "FILTERS",
    "bilateral_filter",
    "butterworth_filter",
    "gaussian_filter",
    "one_euro_filter",
    "savitzky_golay_filter",
]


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
        Standard deviation of the kernel in frames (> 0, finite). The kernel is truncated at 4 sigma.
        White noise of variance ``v`` keeps variance ``v / (2 sigma sqrt(pi))`` (for sigma
        above about 1).

    Returns
    -------
    (T, n, 3) float64
    """
    points = _frames(points)
    sigma = _number("sigma", sigma, "frames")
    return scipy.ndimage.gaussian_filter1d(points, sigma, axis=0, mode="nearest")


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
    """
    window, order = _integer("window", window), _integer("order", order)
    if order < 0:
        raise ValueError(f"order must be >= 0, got {order}")
    if window % 2 == 0 or window <= order:
        raise ValueError(f"window must be odd and greater than order = {order}, got {window}")
    points = _frames(points, minimum=window)
    return scipy.signal.savgol_filter(points, window, order, axis=0, mode="interp")


def _integer(name, value):
    """``value`` as an int, or a ValueError naming ``name`` (a bool or a float is no integer here)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)


def _number(name, value, unit, *, zero=False, infinite=False):
    """``value`` as a float, or a ValueError naming ``name``: positive (or ``>= 0``), finite unless allowed."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number ({unit}), got {value!r}")
    value = float(value)
    if math.isnan(value) or (math.isinf(value) and not infinite) or value < 0 or (value == 0 and not zero):
        bound = ">= 0" if zero else "> 0"
        finite = "" if infinite else " and finite"
        raise ValueError(f"{name} must be {bound}{finite} ({unit}), got {value!r}")
    return value


def butterworth_filter(points: np.ndarray, *, order: int, cutoff: float) -> np.ndarray:
    """Zero-phase Butterworth low-pass of every vertex coordinate along time.

    The filter of ``scipy.signal.butter`` runs forward and then backward over the frames (the
    ``filtfilt`` scheme; here ``scipy.signal.sosfiltfilt``, its form in second-order sections,
    which keeps its accuracy at high orders and low cutoffs where the transfer-function form loses
    digits), so there is no lag and the magnitude response is the Butterworth's squared,
    ``1 / (1 + (tan(pi f) / tan(pi cutoff)) ** (2 order))`` at ``f`` cycles per frame: one half
    (-6 dB) at the cutoff.

    The ends are extended by point reflection about the end frames (``padtype='odd'``: a locally
    linear continuation), so that the filter's start-up transient is spent in the extension:
    by ``8 tau`` frames, ``tau = 1 / (2 pi cutoff sin(pi / (2 order)))`` the decay time of the
    filter's slowest pole (its transient falls to ``e^-8``), at least scipy's default
    ``3 (order + 1)``, and at most ``T - 1`` (``filtfilt`` refuses a pad as long as the capture).
    Constant motion passes unchanged everywhere; linear motion passes unchanged inside and,
    where the pad is the full ``8 tau``, at the ends too; on short captures, whose pad is cut to
    ``T - 1``, a remainder of the transient reaches the first and last frames. The first and
    last frames themselves are (nearly) kept as they are, noise included: the extended signal is
    point-symmetric about them, and a zero-phase filter keeps the centre of such a signal.

    Parameters
    ----------
    points : (T, n, 3) float array
        The frames, ``T >= 1`` (one frame is returned as it is).
    order : int
        Order of the Butterworth filter, ``1 <= order <= 12``; forward and backward make the
        roll-off that of ``2 order``.
    cutoff : float
        Cutoff frequency in cycles per frame, ``0 < cutoff < 0.5`` (0.5 is Nyquist: the fraction of
        Nyquist that ``scipy.signal.butter`` takes is ``2 cutoff``). At ``fps`` frames per second
        it is ``cutoff * fps`` Hz: 0.1 at 24 fps is 2.4 Hz.

    Returns
    -------
    (T, n, 3) float64
    """
    order = _integer("order", order)
    if not 1 <= order <= 12:
        raise ValueError(f"order must be between 1 and 12, got {order}")
    cutoff = _number("cutoff", cutoff, "cycles per frame")
    if cutoff >= 0.5:
        raise ValueError(f"cutoff must be below 0.5 cycles per frame (Nyquist), got {cutoff!r}")
    points = _frames(points)
    if len(points) == 1:
        return points.copy()
    sos = scipy.signal.butter(order, 2.0 * cutoff, btype="low", output="sos")
    decay = 1.0 / (2.0 * math.pi * cutoff * math.sin(math.pi / (2.0 * order)))
    padlen = min(max(3 * (order + 1), math.ceil(8.0 * decay)), len(points) - 1)
    return scipy.signal.sosfiltfilt(sos, points, axis=0, padtype="odd", padlen=padlen)


def one_euro_filter(
    points: np.ndarray, *, min_cutoff: float, beta: float, d_cutoff: float = 1.0, fps: float = DEFAULT_FPS
) -> np.ndarray:
    """The One Euro filter (Casiez, Roussel and Vogel 2012) of every vertex trajectory.

    A first-order low-pass whose cutoff rises with speed: slow motion is smoothed hard (jitter
    is what shows when little moves) and fast motion little (lag is what shows when it moves).
    Frame by frame, for every vertex at once::

        speed  = |low-pass at d_cutoff of (x_t - y_{t-1}) * fps|     (norm of the 3-vector)
        cutoff = min_cutoff + beta * speed
        y_t    = y_{t-1} + alpha(cutoff) * (x_t - y_{t-1}),  alpha(f) = 1 / (1 + fps / (2 pi f))

    with ``y_0 = x_0`` and the filtered derivative starting at zero. The speed is that of the
    vertex as a point in 3-D, so its three coordinates share one cutoff. The filter is causal, as
    in interactive tracking where it comes from: it lags behind the motion by about
    ``1 / (2 pi cutoff)`` seconds, and the last frames are not held.

    Parameters
    ----------
    points : (T, n, 3) float array
        The frames, ``T >= 1``.
    min_cutoff : float
        Cutoff at rest, in hertz (> 0, finite).
    beta : float
        Rise of the cutoff with speed, in hertz per (length unit per second), so per length unit
        (>= 0, finite): it depends on the scale of the points. 0 gives a plain first-order low-pass.
    d_cutoff : float, optional
        Cutoff of the low-pass of the derivative, in hertz (> 0, finite; 1 Hz as in the paper).
    fps : float, optional
        Frames per second of the capture (> 0, finite), which converts the cutoffs to frames.

    Returns
    -------
    (T, n, 3) float64
    """
    min_cutoff = _number("min_cutoff", min_cutoff, "Hz")
    beta = _number("beta", beta, "Hz per length unit per second", zero=True)
    d_cutoff = _number("d_cutoff", d_cutoff, "Hz")
    fps = _number("fps", fps, "frames per second")
    points = _frames(points)

    def alpha(frequency):
        return 1.0 / (1.0 + fps / (2.0 * np.pi * frequency))

    out = np.empty_like(points)
    value = out[0] = points[0]
    derivative = np.zeros_like(points[0])
    alpha_d = alpha(d_cutoff)
    for t in range(1, len(points)):
        derivative = derivative + alpha_d * ((points[t] - value) * fps - derivative)
        weight = alpha(min_cutoff + beta * np.linalg.norm(derivative, axis=1))
        value = out[t] = value + weight[:, None] * (points[t] - value)
    return out


def bilateral_filter(points: np.ndarray, *, sigma_t: float, sigma_r: float) -> np.ndarray:
    """Temporal bilateral filter of each vertex trajectory (as Vlasic et al. 2008 smoothed captures).

    Every vertex position is replaced by a weighted mean of its own positions at the frames
    around it::

        y_i(t) = sum_s w(t, s) p_i(s) / sum_s w(t, s),
        w(t, s) = exp(-(t - s)^2 / (2 sigma_t^2)) * exp(-|p_i(t) - p_i(s)|^2 / (2 sigma_r^2))

    over ``|t - s| <= ceil(3 sigma_t)``. The range weight keeps a vertex from being averaged
    with positions far from its own (a fast move or a step is smoothed less than jitter).
    At the ends the window is truncated to the frames that exist and the weights renormalized.
    A huge ``sigma_r`` gives that truncated Gaussian average; constant motion passes unchanged.

    Parameters
    ----------
    points : (T, n, 3) float array
        The frames, ``T >= 1``.
    sigma_t : float
        Temporal standard deviation in frames (> 0, finite); the window reaches ``ceil(3 sigma_t)``.
    sigma_r : float
        Range standard deviation in the length unit of the points (> 0; ``inf`` allowed, the
        plain Gaussian): positions farther apart than about ``2 sigma_r`` barely mix.

    Returns
    -------
    (T, n, 3) float64
    """
    sigma_t = _number("sigma_t", sigma_t, "frames")
    sigma_r = _number("sigma_r", sigma_r, "length units", infinite=True)
    points = _frames(points)
    total = points.copy()
    weights = np.ones(points.shape[:2])
    for k in range(1, min(math.ceil(3.0 * sigma_t), len(points) - 1) + 1):
        # The weight of the pair (t, t + k) serves both frames: the kernel is symmetric.
        before, after = points[:-k], points[k:]
        distance = np.sum((after - before) ** 2, axis=2)
        w = math.exp(-(k**2) / (2.0 * sigma_t**2)) * np.exp(-distance / (2.0 * sigma_r**2))
        total[:-k] += w[..., None] * after
        weights[:-k] += w
        total[k:] += w[..., None] * before
        weights[k:] += w
    return total / weights[..., None]


#: Filter name -> function, for tools that sweep or choose filters by name.
FILTERS = {
    "gaussian": gaussian_filter,
    "savitzky_golay": savitzky_golay_filter,
    "butterworth": butterworth_filter,
    "one_euro": one_euro_filter,
    "bilateral": bilateral_filter,
}
