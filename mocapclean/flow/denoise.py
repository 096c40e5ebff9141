r"""What the flow averages: a capture's noise level, its denoised frames, pops, and the strengths.

The flow (2) averages shapes, so it removes noise *between* frames; it cannot remove noise that
every frame carries in its own surface. Averaged features of noisy shapes are biased (every edge of
a jittered mesh is longer than the clean one), and their elastic average is a frustrated, wrinkled
shape whose wrinkles land differently from frame to frame. So the shapes the flow averages (its
initial curve and the restoring force's originals, section 7) are the capture's frames with the
noise that the capture's own principal components can tell apart taken out:

1. **Noise level** :math:`\sigma` (per coordinate): the lesser of two estimates, each of which can
   only read motion as noise, never noise as motion: the fourth temporal differences of the
   registered frames (variance :math:`70 \sigma^2` for noise independent between frames, nearly
   nothing for slow motion; their median absolute value is robust to pops), and the median
   singular value of the frames against the Marchenko-Pastur law (blind to the motion's speed,
   where its rank stays below half the frames). Where the two disagree (fast motion of many
   dimensions in few frames, a galloping horse's short clip: both read it as noise), only the
   noise that is rough in space is trusted: the one-ring Laplacian of the fourth differences,
   which motion (moving neighbouring vertices together) nearly cancels.
2. **Low-rank frames.** The principal components of the frames about their mean whose singular
   values stand above the noise's bulk carry the motion, each shrunk by the optimal shrinker of
   Gavish & Donoho (2017) for a ``T x 3n`` matrix with noise :math:`\sigma` (continuous in the
   data: a component near the noise is shrunk, not cut); each frame is projected onto them and
   keeps the rest of its displacement shrunk by the positive-part James-Stein factor
   :math:`\max(0, 1 - (3n - k) \sigma^2 / |r_t|^2)`, so detail the components miss survives where
   it stands above the noise, and white noise (which spreads over all ``3n`` directions, ``k`` of
   which are kept) goes. On a clean animation :math:`\sigma \approx 0` and every frame is kept.
3. **Pops**: single frames far off both neighbours (their second difference well above the noise
   and twice that of either neighbour) get no restoring force, so the flow replaces them by the
   elastic average of their neighbours, and start from the neighbours' mean.
4. **Strengths from the data.** The flow's restoring force and the rigid channel's Gaussian are
   chosen by Stein's unbiased risk estimate (SURE) of a linear proxy: the flow's own linearization
   on the frames' principal coordinates, a Gaussian local-linear kernel on the rigid trajectory.
   With no noise (below a millionth of the mesh's size), the input is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = [
    "FrameSpectrum",
    "LowRankFrames",
    "RESTORE_CANDIDATES",
    "RIGID_CANDIDATES",
    "choose_restore",
    "choose_rigid_strength",
    "find_pops",
    "flow_transfer",
    "noise_level",
    "periodogram_noise_level",
    "smoothing_share",
    "rough_noise",
    "spatial_noise_level",
    "spectral_noise_level",
    "estimates_agree",
    "motion_fills_frames",
]

#: Variance of the fourth difference x_{t-2} - 4 x_{t-1} + 6 x_t - 4 x_{t+1} + x_{t+2} of white noise.
_FOURTH_DIFFERENCE_VARIANCE = 70.0
#: Median absolute deviation of a standard normal variable.
_MAD_NORMAL = 0.6744897501960817
#: Restoring forces the flow may choose from (1 is no flow).
RESTORE_CANDIDATES = (1.0, 0.6, 0.4, 0.3, 0.2, 0.14, 0.1, 0.07, 0.05, 0.035, 0.025, 0.015)
#: Gaussian standard deviations (frames) the rigid channel may choose from (0 is no smoothing).
RIGID_CANDIDATES = (0.0, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)
#: Shares of a rigid trajectory's estimated risk that its best smoother removes, below which the
#: trajectory is kept and above which it is smoothed in full (:func:`smoothing_share`).
_RIGID_GAIN = (0.40, 0.48)
#: A series whose periodogram estimate is below this share of its fourth-difference one is periodic.
_LINE_SPECTRUM = 0.5
#: Degree of the local polynomial that smooths a rigid trajectory chosen from the data: a
#: quadratic passes constant acceleration, so shake goes with less lag of the motion.
RIGID_DEGREE = 2
#: A pop's second difference is this many times the noise's expected one, and twice its neighbours'.
_POP_NOISE_FACTOR = 3.0
_POP_NEIGHBOUR_FACTOR = 2.0
#: ... and this many times the median second difference of the run.
_POP_MOTION_FACTOR = 10.0


#: Share of a motion's fourth differences that their one-ring Laplacian keeps on a coarse mesh
#: (0.03 for the galloping horse): spatial roughness below it may be the motion's own.
_MOTION_ROUGHNESS = 0.1
#: Ratios of the temporal and spectral noise estimates below which they agree, above which the
#: lesser is not trusted (:func:`estimates_agree`).
_AGREEMENT = (1.25, 1.5)
#: Quantile over vertices of their own noise estimates: a part that moves fast (a galloping leg)
#: reads its motion as noise, the rest of the body does not; capture noise is on every vertex.
_VERTEX_QUANTILE = 0.5


def _fourth_differences(runs) -> list[np.ndarray]:
    parts = [np.asarray(r, dtype=np.float64) for r in runs]
    return [r[:-4] - 4 * r[1:-3] + 6 * r[2:-2] - 4 * r[3:-1] + r[4:] for r in parts if len(r) >= 5]


def noise_level(runs) -> float:
    """Noise per coordinate, from the fourth temporal differences of runs of consecutive frames.

    Parameters
    ----------
    runs : sequence of (T_r, ...) float arrays
        Runs of consecutive frames: ``(T_r, n, 3)`` points, or ``(T_r,)`` / ``(T_r, k)`` series;
        runs of fewer than 5 frames add nothing.

    Returns
    -------
    float
        ``median |d4| / (0.6745 sqrt(70))``, the standard deviation of noise independent between
        frames (0 when there are no differences). For points the median is taken per vertex and
        the median of the vertices' values returned.
    """
    parts = _fourth_differences(runs)
    if not parts:
        return 0.0
    scale = _MAD_NORMAL * np.sqrt(_FOURTH_DIFFERENCE_VARIANCE)
    if parts[0].ndim == 3:
        d4 = np.concatenate([np.abs(p).transpose(1, 0, 2).reshape(p.shape[1], -1) for p in parts], axis=1)
        return float(np.quantile(np.median(d4, axis=1), _VERTEX_QUANTILE) / scale)
    return float(np.median(np.abs(np.concatenate([p.reshape(-1) for p in parts]))) / scale)


def periodogram_noise_level(series: np.ndarray) -> float:
    """Noise of a 1-D series from the median of its tapered periodogram's upper half band.

    White noise has a flat spectrum; a periodic motion (a gait, a sway) puts its power in a few
    lines, which the median over the frequencies from a quarter cycle per frame up passes over,
    where the fourth differences of :func:`noise_level` read a fast periodic motion as noise. The
    series is detrended (a line) and Hann-tapered so that slow motion does not leak upward; the
    periodogram of white noise of variance ``s^2`` is exponential with mean ``s^2`` per frequency.

    Returns
    -------
    float
        ``sqrt(median P / ln 2)`` (0 for fewer than 8 frames).
    """
    x = np.asarray(series, dtype=np.float64)
    T = len(x)
    if T < 8:
        return 0.0
    t = np.arange(T, dtype=np.float64)
    A = np.stack([np.ones(T), t], axis=1)
    x = x - A @ np.linalg.lstsq(A, x, rcond=None)[0]
    taper = np.hanning(T)
    power = np.abs(np.fft.rfft(taper * x)) ** 2 / np.sum(taper**2)
    upper = power[np.fft.rfftfreq(T) >= 0.25]
    return float(np.sqrt(np.median(upper) / np.log(2.0)))


def _marchenko_pastur_median(beta: float) -> float:
    """Median of the Marchenko-Pastur law of aspect ratio ``beta`` in (0, 1] (unit variance)."""
    low, high = (1 - np.sqrt(beta)) ** 2, (1 + np.sqrt(beta)) ** 2
    x = np.linspace(low, high, 4097)
    density = np.sqrt(np.maximum((high - x) * (x - low), 0.0)) / (
        2 * np.pi * beta * np.maximum(x, np.finfo(float).tiny)
    )
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(x))])
    return float(np.interp(0.5 * cumulative[-1], cumulative, x))


@dataclass(frozen=True, eq=False)
class FrameSpectrum:
    """The eigenvalues of the centred frames' Gram matrix, for the estimates that read them.

    Attributes
    ----------
    eigenvalues : (S - 1,) float64
        Ascending, without the one that centring removes (squared singular values of the
        centred ``S x 3n`` frame matrix).
    width : int
        ``3n``, the frame matrix's other dimension.
    """

    eigenvalues: np.ndarray
    width: int

    @classmethod
    def of(cls, frames: np.ndarray) -> FrameSpectrum:
        """The spectrum of frames ``(S, n, 3)`` (``S >= 3`` for any estimate to read it)."""
        frames = np.asarray(frames, dtype=np.float64)
        S = len(frames)
        C = (frames - frames.mean(axis=0)).reshape(S, -1)
        w = np.sort(np.maximum(np.linalg.eigvalsh(C @ C.T), 0.0))[1:] if S >= 3 else np.zeros(0)
        return cls(w, int(C.shape[1]))

    def _shape(self) -> tuple[float, int]:
        count = len(self.eigenvalues)
        return min(count, self.width) / max(count, self.width), max(count, self.width)

    def noise_level(self) -> float:
        """See :func:`spectral_noise_level`."""
        if len(self.eigenvalues) < 2:
            return 0.0
        # Centring removes one dimension: the noise bulk has S - 1 values of aspect (S - 1) / 3n.
        beta, large = self._shape()
        return float(np.sqrt(np.median(self.eigenvalues) / (large * _marchenko_pastur_median(beta))))

    def motion_fills(self, sigma: float) -> bool:
        """See :func:`motion_fills_frames`."""
        if len(self.eigenvalues) < 2 or not sigma > 0:
            return False
        beta, large = self._shape()
        edge = (1.0 + np.sqrt(beta)) * sigma * np.sqrt(large)
        return int(np.sum(np.sqrt(self.eigenvalues) > edge)) > len(self.eigenvalues) / 2


def spectral_noise_level(frames: np.ndarray) -> float:
    """Noise per coordinate from the bulk of the frames' singular values (Gavish & Donoho 2014).

    The median singular value of the centred ``S x 3n`` frame matrix, over that of pure noise
    (the Marchenko-Pastur median): blind to how fast the motion is, where the temporal estimate
    of :func:`noise_level` reads fast motion as noise; it needs the motion's rank to stay below
    half the frames.
    """
    return FrameSpectrum.of(frames).noise_level()


def spatial_noise_level(runs, edges: np.ndarray, n_vertices: int) -> float:
    """Noise per coordinate that is rough in space: the fourth temporal differences' one-ring Laplacian.

    Motion (even fast motion, which :func:`noise_level` reads as noise) moves neighbouring
    vertices together, so the uniform Laplacian ``x_i - mean of its neighbours`` of its temporal
    differences nearly vanishes, while noise independent between vertices keeps a variance of
    ``70 sigma^2 (1 + 1 / deg_i)``. Noise smooth in space (regional jitter, shake) is not seen:
    this estimate can only read noise as motion, never motion as noise.

    Parameters
    ----------
    runs : sequence of (T_r, n, 3) float arrays
    edges : (e, 2) int array
        The mesh's edges.
    n_vertices : int

    Returns
    -------
    float
        The median over vertices with neighbours of their median absolute normalized value.
    """
    parts = _fourth_differences(runs)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if not parts or edges.size == 0:
        return 0.0
    adjacency = sp.coo_matrix(
        (np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n_vertices, n_vertices)
    ).tocsr()
    adjacency.data[:] = 1.0  # an edge listed twice is one neighbour
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    inside = degree > 0
    values = []
    for d4 in parts:
        columns = d4.transpose(1, 0, 2).reshape(n_vertices, -1)  # (n, T 3)
        laplacian = columns[inside] - (adjacency @ columns)[inside] / degree[inside, None]
        values.append(np.abs(laplacian))
    spread = np.median(np.concatenate(values, axis=1), axis=1) / np.sqrt(1.0 + 1.0 / degree[inside])
    return float(np.median(spread) / (_MAD_NORMAL * np.sqrt(_FOURTH_DIFFERENCE_VARIANCE)))


def rough_noise(rough: float, temporal: float) -> float:
    """The noise in a :func:`spatial_noise_level` ``rough`` beyond what motion of a :func:`noise_level`
    ``temporal`` leaves in it (:data:`_MOTION_ROUGHNESS`), in quadrature."""
    return float(np.sqrt(max(rough**2 - (_MOTION_ROUGHNESS * temporal) ** 2, 0.0)))


def estimates_agree(temporal: float, spectral: float) -> float:
    """Trust in ``[0, 1]`` of the lesser of :func:`noise_level` and :func:`spectral_noise_level`.

    Both measure the same noise where there is noise to measure (white and regional noise,
    3 % apart on the benchmark's meshes); each reads a different kind of motion as noise (fast
    motion, motion of many dimensions), and where they disagree by more than
    :data:`_AGREEMENT` the lesser may be motion too. Between the two bounds the trust falls
    linearly, so that shots sampled differently do not jump between the two readings.
    """
    low, high = _AGREEMENT
    if not (temporal > 0 and spectral > 0):
        return 0.0
    ratio = max(temporal, spectral) / min(temporal, spectral)
    return float(np.clip((high - ratio) / (high - low), 0.0, 1.0))


def motion_fills_frames(frames: np.ndarray, sigma: float) -> bool:
    """Whether more than half of the frames' singular values stand above the bulk of noise ``sigma``.

    Then :func:`spectral_noise_level` (the bulk's median) measures motion, not noise.
    """
    return FrameSpectrum.of(frames).motion_fills(sigma)


def _shrinkage(singular: np.ndarray, sigma: float, shape: tuple[int, int]) -> np.ndarray:
    """Gains ``(k,)`` of singular values: Gavish & Donoho's optimal shrinker for the Frobenius loss.

    In units of the noise bulk's edge scale ``y = s / (sigma sqrt(large))``, a singular value
    ``y > 1 + sqrt(beta)`` becomes ``sqrt((y^2 - beta - 1)^2 - 4 beta) / y``, and the rest 0;
    the gain is that over ``y``. Continuous in the data: a component near the noise is shrunk,
    not cut, so that shots of the same capture sampled differently agree.
    """
    small, large = min(shape), max(shape)
    beta = small / large
    if not sigma > 0:
        return (singular > 0).astype(np.float64)
    y = singular / (sigma * np.sqrt(large))
    edge = 1.0 + np.sqrt(beta)
    with np.errstate(invalid="ignore", divide="ignore"):
        shrunk = np.sqrt(np.maximum((y**2 - beta - 1.0) ** 2 - 4.0 * beta, 0.0)) / y
    return np.where(y > edge, shrunk / np.where(y > 0, y, 1.0), 0.0)


@dataclass(frozen=True, eq=False)
class LowRankFrames:
    """The capture's principal components above its noise, and the denoising of frames with them.

    Attributes
    ----------
    mean : (n, 3) float64
        Mean of the sampled (registered) frames.
    basis : (3n, k) float64
        Orthonormal principal directions whose singular values stand above the noise's bulk.
    gains : (k,) float64
        How much of each direction's coordinate is kept (:func:`_shrinkage`), in (0, 1].
    sigma : float
        Noise per coordinate.
    max_rank : int
        The cap on ``k`` it was fitted with.
    """

    mean: np.ndarray
    basis: np.ndarray
    gains: np.ndarray
    sigma: float
    max_rank: int

    @property
    def rank(self) -> int:
        return int(self.basis.shape[1])

    @classmethod
    def fit(cls, frames: np.ndarray, sigma: float, *, max_rank: int) -> LowRankFrames:
        """Principal components of ``frames`` ``(S, n, 3)`` above the noise ``sigma``, at most ``max_rank``."""
        frames = np.asarray(frames, dtype=np.float64)
        S, n = frames.shape[:2]
        mean = frames.mean(axis=0)
        C = (frames - mean).reshape(S, -1)
        # Thin SVD through the (S, S) Gram matrix: the cost is linear in the mesh size.
        w, V = np.linalg.eigh(C @ C.T)
        order = np.argsort(w)[::-1]
        w, V = np.maximum(w[order], 0.0), V[:, order]
        singular = np.sqrt(w)
        gains = _shrinkage(singular, sigma, (S, 3 * n))
        keep = (gains > 0) & (singular > (singular[0] * 1e-12 if singular.size else 0.0))
        k = min(int(keep.sum()), int(max_rank), S - 1 if S > 1 else 0)
        basis = (C.T @ V[:, :k]) / singular[:k]
        # One re-orthonormalization pass (Gram-Schmidt keeps the columns' order, so their gains):
        # the Gram route loses orthogonality for small singular values.
        basis, _ = np.linalg.qr(basis)
        return cls(mean, basis, gains[:k].copy(), float(sigma), int(max_rank))

    def denoise(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frames ``(T, n, 3)`` projected onto the components (their coordinates shrunk by the gains),
        with their residuals shrunk.

        Returns
        -------
        frames : (T, n, 3) float64
        kept : (T,) float64
            The James-Stein factor of each frame's residual (1 keeps it whole).
        """
        frames = np.asarray(frames, dtype=np.float64)
        T, n = frames.shape[:2]
        D = (frames - self.mean).reshape(T, -1)
        coordinates = D @ self.basis
        projected = (coordinates * self.gains) @ self.basis.T
        residual = D - coordinates @ self.basis.T
        energy = np.einsum("ti,ti->t", residual, residual)
        noise = self.sigma**2 * (3 * n - self.rank)
        kept = np.clip(1.0 - noise / np.maximum(energy, np.finfo(float).tiny), 0.0, 1.0)
        kept[energy == 0.0] = 1.0
        out = self.mean + (projected + kept[:, None] * residual).reshape(T, n, 3)
        return out, kept

    def coordinates(self, frames: np.ndarray) -> np.ndarray:
        """Principal coordinates ``(T, k)`` of frames ``(T, n, 3)``."""
        frames = np.asarray(frames, dtype=np.float64)
        return (frames - self.mean).reshape(len(frames), -1) @ self.basis


def find_pops(frames: np.ndarray, sigma: float) -> np.ndarray:
    """Interior frames of a run that are single-frame pops.

    A pop at ``t`` has a second difference ``|x_{t-1} - 2 x_t + x_{t+1}|^2`` (mean per coordinate)
    above three times the noise's expected ``6 sigma^2`` and ten times the run's median, and at
    least twice that
    of each neighbour (for a pop of energy ``p`` they are about ``4p`` and ``p``; for fast but
    smooth motion neighbouring frames are alike).

    Parameters
    ----------
    frames : (T, ...) float array
        Consecutive frames (points or coordinates).
    sigma : float
        Noise per coordinate.

    Returns
    -------
    (P,) int64
        Indices of the pops, ascending.
    """
    frames = np.asarray(frames, dtype=np.float64)
    T = len(frames)
    if T < 5:
        return np.zeros(0, dtype=np.int64)
    flat = frames.reshape(T, -1)
    second = np.full(T, np.nan)
    second[1:-1] = np.mean((flat[:-2] - 2 * flat[1:-1] + flat[2:]) ** 2, axis=1)
    t = np.arange(2, T - 2)
    # Above the noise, and well above the motion's typical acceleration (a capture of no noise).
    loud = second[t] > max(_POP_NOISE_FACTOR * 6.0 * sigma**2, _POP_MOTION_FACTOR * np.median(second[t]))
    lonely = (second[t] > _POP_NEIGHBOUR_FACTOR * second[t - 1]) & (second[t] > _POP_NEIGHBOUR_FACTOR * second[t + 1])
    return t[loud & lonely].astype(np.int64)


def flow_transfer(n_frames: int, *, steps: int, tau: float, restore: float) -> np.ndarray:
    """The flow's linearization: ``(T, T)`` matrix taking the originals to the result of ``steps`` steps.

    On a curve that is a straight line in shape space the averages are linear in the frames,
    so each step is ``y <- (1 - rho) ((1 - tau) y + tau/2 (y_- + y_+)) + rho x`` with free ends
    (averaged with their one neighbour, as :func:`mocapclean.flow.flow.flow_weights`).
    """
    T = int(n_frames)
    step = np.zeros((T, T))
    i = np.arange(T)
    step[i, i] = 1.0 - tau
    step[i[1:], i[:-1]] = tau / 2
    step[i[:-1], i[1:]] = tau / 2
    step[[0, -1], [0, -1]] = 1.0 - tau / 2
    step *= 1.0 - restore
    H = np.eye(T)
    for _ in range(int(steps)):
        H = step @ H
        H[i, i] += restore
    return H


#: Noise below this fraction of the scale is the motion's own rounding, not noise to remove.
NOISE_FLOOR = 1e-6


def _sure(series_runs, sigmas, transfers) -> float:
    """Stein's unbiased estimate of ``sum |H y - truth|^2`` over runs, with per-column noise ``sigmas``."""
    risk = 0.0
    for y, H in zip(series_runs, transfers):
        fitted = H @ y
        variance = sigmas**2
        risk += float(np.sum((fitted - y) ** 2) - len(y) * variance.sum() + 2 * np.trace(H) * variance.sum())
    return risk


def choose_restore(
    series_runs,
    *,
    steps: int,
    tau: float,
    scale: float,
    noise_share: float = 1.0,
    noise_cap: float = np.inf,
    candidates=RESTORE_CANDIDATES,
) -> tuple[float, np.ndarray]:
    """The restoring force of least estimated risk for the flow's linearization on coordinate series.

    Parameters
    ----------
    series_runs : sequence of (T_r, k) float arrays
        Principal coordinates of runs of consecutive (denoised) frames.
    steps : int
    tau : float
    scale : float
        Size of the mesh (its diagonal): noise below :data:`NOISE_FLOOR` of it is none.
    noise_share : float in [0, 1]
        The share of the coordinates' temporal noise estimates that is noise: fourth differences
        read fast motion as noise, so where the frames' spectrum shows less noise than their
        temporal differences (a clean galloping horse), each coordinate's estimate is scaled by
        their ratio (:func:`spectral_noise_level` over :func:`noise_level`).
    noise_cap : float
        Largest noise per coordinate: where only noise rough in space could be measured
        (:func:`spatial_noise_level`), each coordinate carries at most that noise's share.
    candidates : sequence of float in (0, 1]

    Returns
    -------
    restore : float
        The chosen restoring force (1: the flow would not lower the risk, or there is no noise).
    risks : (len(candidates),) float64
        SURE of each candidate.
    """
    runs = [np.asarray(r, dtype=np.float64) for r in series_runs if len(r) >= 5]
    if not runs or runs[0].shape[1] == 0 or steps == 0:
        return 1.0, np.zeros(len(candidates))
    sigmas = noise_share * np.array([noise_level([r[:, j] for r in runs]) for j in range(runs[0].shape[1])])
    sigmas = np.minimum(sigmas, noise_cap)
    if np.all(sigmas <= NOISE_FLOOR * scale):
        return 1.0, np.zeros(len(candidates))
    risks = np.array(
        [
            _sure(runs, sigmas, [flow_transfer(len(r), steps=steps, tau=tau, restore=rho) for r in runs])
            for rho in candidates
        ]
    )
    return float(candidates[int(np.argmin(risks))]), risks


def choose_rigid_strength(
    rotations: np.ndarray,
    translations: np.ndarray,
    *,
    radius: float,
    noise_share: float = 1.0,
    candidates=RIGID_CANDIDATES,
    degree: int = RIGID_DEGREE,
) -> tuple[float, np.ndarray]:
    """The Gaussian width (frames) of least estimated risk for the rigid trajectory.

    The rotations' matrix entries (times the body's ``radius``, so that they are lengths) and the
    translations are filtered by the local-polynomial Gaussian kernel of
    :func:`mocapclean.flow.rigid.smooth_rigid` of ``degree``; SURE is exact for that linear smoother.
    Each series' noise is its :func:`noise_level`, or its :func:`periodogram_noise_level` where
    that is less than half of it (a periodic motion), times ``noise_share`` (as in :func:`choose_restore`:
    where the shapes' temporal differences are mostly fast motion, so are the rigid trajectory's).

    Returns
    -------
    strength : float
    risks : (len(candidates),) float64
        ``risks[0]`` is the identity's (candidate 0); see :func:`smoothing_share`.
    """
    from mocapclean.flow.rigid import _local_polynomial_weights

    T = len(rotations)
    series = np.concatenate([radius * np.asarray(rotations).reshape(T, 9), np.asarray(translations)], axis=1)
    if T < 5:
        return 0.0, np.zeros(len(candidates))
    temporal = np.array([noise_level([series[:, j]]) for j in range(series.shape[1])])
    spectral = np.array([periodogram_noise_level(series[:, j]) for j in range(series.shape[1])])
    # A periodogram far below the fourth differences is a line spectrum: periodic motion, not noise
    # (the periodogram's median is a noisier estimate, so it is used only where it differs that much).
    sigmas = noise_share * np.where(spectral < _LINE_SPECTRUM * temporal, spectral, temporal)
    if np.all(sigmas <= NOISE_FLOOR * radius):
        return 0.0, np.zeros(len(candidates))
    variance = float(np.sum(sigmas**2))
    risks = []
    for sigma in candidates:
        if sigma == 0:
            # The identity: no residual, trace T.
            risks.append(T * variance)
            continue
        # The kernel as (T, K) weights, never a (T, T) matrix: a long capture's trajectory is long.
        index, weights = _local_polynomial_weights(T, sigma, degree)
        fitted = np.einsum("tk,tkc->tc", weights, series[index])
        trace = float(np.sum(weights * (index == np.arange(T)[:, None])))
        risks.append(float(np.sum((fitted - series) ** 2)) - T * variance + 2 * trace * variance)
    risks = np.asarray(risks)
    return float(candidates[int(np.argmin(risks))]), risks


def smoothing_share(risks: np.ndarray) -> float:
    """How much of the chosen smoothing to apply, from the risks of :func:`choose_rigid_strength`.

    The share of the identity's estimated risk (``risks[0]``) that the best candidate removes is
    large for noise on a smooth trajectory (a Gaussian of a frame halves white noise) and small
    for fast motion that fourth differences read as noise (a gallop's bob, which a smoother
    cannot tell apart from noise). Below :data:`_RIGID_GAIN` the trajectory is kept, above it
    smoothed in full, and in between in part, so that neighbouring shots do not jump between the two.

    Returns
    -------
    float in [0, 1]
    """
    risks = np.asarray(risks, dtype=np.float64)
    if risks.size == 0 or not risks[0] > 0:
        return 1.0
    gain = 1.0 - risks.min() / risks[0]
    low, high = _RIGID_GAIN
    return float(np.clip((gain - low) / (high - low), 0.0, 1.0))
