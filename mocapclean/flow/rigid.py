"""Rigid motion as a channel of its own: split, smooth and recombine.

The Discrete Shells energy is invariant under rigid motions, so the shape-space flow can neither
remove whole-body jitter (the capture shaking as a whole) nor pin where a frame sits. Every frame
``x_t`` is therefore split into its best-fit rigid transform onto a reference shape and the
remaining (registered) shape::

    x_t = shapes_t @ R_t.T + t_t          (row vectors, one row per vertex)

where ``R_t`` is the mass-weighted Kabsch rotation and ``t_t`` the mass-weighted centroid of
``x_t``. The shapes go through the flow; the rigid trajectory ``(R_t, t_t)`` is smoothed on
SO(3) x R^3 by :func:`smooth_rigid` and the two are recombined by :func:`combine_rigid`.

Gauge: the reference is centred at its mass-weighted centroid, so the shapes are centred at the
origin and the translations are exactly the centroids of the frames. Processing a capture in
windows must use one reference for all windows (e.g. the first frame of the capture) so that the
rotations of different windows are expressed in the same gauge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mocapclean.linalg import nearest_rotation

__all__ = ["RigidSplit", "split_rigid", "smooth_rigid", "combine_rigid"]

#: Gaussian kernels are cut at this many standard deviations (weight < 1.2e-4 of the centre).
_TRUNCATE = 4.0
#: Pairs of frame and neighbour smoothed at once (about 20 MB of rotations and tangents).
_PAIRS_PER_CHUNK = 1 << 16


@dataclass(frozen=True, eq=False)
class RigidSplit:
    """A motion split into a rigid trajectory and registered shapes.

    Attributes
    ----------
    rotations : (T, 3, 3) float64
        Proper rotations ``R_t`` (det +1) taking the reference frame to frame ``t``.
    translations : (T, 3) float64
        Mass-weighted centroids ``t_t`` of the input frames.
    shapes : (T, n, 3) float64
        The frames registered onto the reference by the inverse rigid transform,
        ``(x_t - t_t) @ R_t``; centred at the origin (mass-weighted).
    reference : (n, 3) float64
        The reference shape, centred at its mass-weighted centroid.
    """

    rotations: np.ndarray
    translations: np.ndarray
    shapes: np.ndarray
    reference: np.ndarray


def split_rigid(points, *, masses=None, reference=None):
    """Split every frame into its best-fit rigid transform and the registered shape.

    The rotation of frame ``t`` minimises ``sum_i m_i |R a_i - b_i|^2`` over proper rotations,
    with ``a`` the centred reference and ``b`` the centred frame (Kabsch with a reflection
    correction), computed for all frames at once with one batched SVD.

    Parameters
    ----------
    points : (T, n, 3) array_like of float
        The frames of the motion.
    masses : (n,) array_like of float, optional
        Non-negative vertex weights with a positive sum, e.g. the lumped areas of
        :func:`mocapclean.energy.geometry.vertex_masses`.
        Uniform weights when omitted.
    reference : (n, 3) array_like of float, optional
        The shape the frames are registered onto; the first frame when omitted.
        Only its shape matters: it is centred before use.

    Returns
    -------
    RigidSplit
        ``combine_rigid(split.shapes, split.rotations, split.translations)`` gives back
        ``points`` to rounding.
    """
    points = _as_frames(points, "points")
    n = points.shape[1]
    weights = _normalized_masses(masses, n)
    reference = points[0] if reference is None else np.asarray(reference, dtype=np.float64)
    if reference.shape != (n, 3):
        raise ValueError(f"reference must have shape ({n}, 3), got {reference.shape}")
    if not np.all(np.isfinite(reference)):
        raise ValueError("reference contains non-finite coordinates")
    return _split_rigid(points, weights, reference)


def _split_rigid(points, weights, reference):
    reference = reference - weights @ reference
    translations = np.einsum("i,tij->tj", weights, points)
    centred = points - translations[:, None, :]
    # Cross-covariance C_t = sum_i w_i b_i a_i^T of the frame's and the reference's points.
    rotations = nearest_rotation(np.einsum("i,tij,ik->tjk", weights, centred, reference))
    shapes = centred @ rotations
    return RigidSplit(rotations=rotations, translations=translations, shapes=shapes, reference=reference)


def combine_rigid(shapes, rotations, translations):
    """Apply a rigid trajectory to shapes: ``shapes_t @ R_t.T + t_t``.

    Parameters
    ----------
    shapes : (T, n, 3) array_like of float
        Registered shapes (as in :class:`RigidSplit`).
    rotations : (T, 3, 3) array_like of float
        Rotation matrices.
    translations : (T, 3) array_like of float
        Translations.

    Returns
    -------
    points : (T, n, 3) float64
    """
    shapes = _as_frames(shapes, "shapes")
    rotations, translations = _as_trajectory(rotations, translations, len(shapes))
    return shapes @ np.swapaxes(rotations, 1, 2) + translations[:, None, :]


def smooth_rigid(rotations, translations, *, strength, iterations=8, degree=1, share=1.0):
    """Smooth a rigid trajectory with a Gaussian temporal kernel, rotations on SO(3).

    Each frame's rotation is replaced by a weighted local mean of its neighbours computed in
    the tangent space: the neighbours are mapped by the logarithm about the current estimate
    ``B_t`` (``log(B_t^T R_s)``), averaged, and the estimate moved by the exponential of the
    average; this is iterated (a Karcher-style fixed point), so the result does not depend on
    the gauge of the reference (the mean is bi-invariant).

    The average is a local *linear* kernel regression with Gaussian weights: in the interior
    it is the plain Gaussian mean, near the first and last frames its weights are corrected
    so that motion at constant velocity (a constant angular velocity about a fixed axis, a
    constant linear velocity) passes unchanged instead of being pulled toward the interior.
    Translations are smoothed with the same weights.

    Parameters
    ----------
    rotations : (T, 3, 3) array_like of float
        Rotation matrices.
    translations : (T, 3) array_like of float
        Translations.
    strength : float
        Standard deviation of the Gaussian kernel in frames; 0 returns the input unchanged.
        Jitter faster than about ``strength`` frames is removed.
    iterations : int, optional
        Maximum number of tangent-space iterations; stops earlier once the update is below
        1e-12 radians.
    degree : int, optional
        Degree of the local polynomial regression (1: local linear; 2 also passes constant
        acceleration).
    share : float in [0, 1], optional
        How much of the smoothing is applied: the kernel is ``share`` times the Gaussian's plus
        ``1 - share`` times the identity's (0 returns the input unchanged).

    Returns
    -------
    rotations : (T, 3, 3) float64
    translations : (T, 3) float64
    """
    rotations, translations = _as_trajectory(rotations, translations, None)
    strength = float(strength)
    if not np.isfinite(strength) or strength < 0.0:
        raise ValueError(f"strength must be a finite number >= 0, got {strength}")
    if int(iterations) < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    share = float(share)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"share must be in [0, 1], got {share}")
    if strength == 0.0 or share == 0.0 or len(rotations) < 2:
        return rotations.copy(), translations.copy()
    return _smooth_rigid(rotations, translations, strength, int(iterations), int(degree), share)


def _local_polynomial_weights(n_frames, sigma, degree, frames=None):
    """Neighbour indices (B, K) and equivalent-kernel weights (B, K) of a Gaussian local-polynomial fit at ``frames``.

    Degree 1 is :func:`_local_linear_weights`; a higher degree also passes constant acceleration
    (degree 2) unchanged, so a wider kernel removes shake with less lag of the motion. ``frames``
    default all.
    """
    frames = np.arange(n_frames) if frames is None else np.asarray(frames)
    if degree <= 1:
        return _local_linear_weights(n_frames, sigma, frames)
    radius = max(min(degree, n_frames - 1), _radius(n_frames, sigma))
    offsets = np.arange(-radius, radius + 1)
    index = frames[:, None] + offsets[None, :]
    inside = (index >= 0) & (index < n_frames)
    gauss = np.exp(-0.5 * (offsets / sigma) ** 2)[None, :] * inside
    powers = (offsets[:, None] / max(sigma, 1.0)) ** np.arange(degree + 1)[None, :]  # (K, p+1), scaled
    moments = np.einsum("tk,ki,kj->tij", gauss, powers, powers)
    # The intercept's row of the weighted least-squares solve; pinv where the fit is degenerate.
    first = np.linalg.pinv(moments)[:, 0, :]
    weights = np.einsum("ti,ki,tk->tk", first, powers, gauss)
    return np.clip(index, 0, n_frames - 1), weights


def _radius(n_frames, sigma):
    # Offsets beyond the capture weigh no frame: the kernel is never wider than the capture.
    return max(1, min(int(np.ceil(_TRUNCATE * sigma)), n_frames - 1))


def _local_linear_weights(n_frames, sigma, frames):
    """Neighbour indices (B, K) and equivalent-kernel weights (B, K) of a Gaussian local-linear fit at
    ``frames`` (B,)."""
    radius = _radius(n_frames, sigma)
    offsets = np.arange(-radius, radius + 1)
    index = frames[:, None] + offsets[None, :]
    inside = (index >= 0) & (index < n_frames)
    gauss = np.exp(-0.5 * (offsets / sigma) ** 2)[None, :] * inside
    s0 = gauss.sum(axis=1, keepdims=True)
    s1 = (gauss * offsets).sum(axis=1, keepdims=True)
    s2 = (gauss * offsets**2).sum(axis=1, keepdims=True)
    # Weights of the intercept of a weighted least-squares line through the neighbours: they sum
    # to 1 and annihilate a linear trend; in the interior s1 = 0 and they reduce to gauss / s0.
    # For a kernel so narrow that the neighbours' weights underflow the fit is degenerate, and the
    # plain (then one-hot) Gaussian mean is the answer.
    det = s0 * s2 - s1**2
    linear = np.divide(gauss * (s2 - s1 * offsets), det, out=np.zeros_like(gauss), where=det > 0.0)
    weights = np.where(det > 0.0, linear, gauss / s0)
    return np.clip(index, 0, n_frames - 1), weights


def _smooth_rigid(rotations, translations, sigma, iterations, degree=1, share=1.0):
    # Each frame's mean depends only on the input, so chunks of frames bound the memory of a wide kernel.
    T = len(rotations)
    size = max(1, _PAIRS_PER_CHUNK // (2 * _radius(T, sigma) + 1))
    out_r, out_t = np.empty_like(rotations), np.empty_like(translations)
    for start in range(0, T, size):
        frames = np.arange(start, min(start + size, T))
        index, weights = _local_polynomial_weights(T, sigma, degree, frames)
        # The kernels are centred: the middle column is each frame itself.
        weights = share * weights
        weights[:, weights.shape[1] // 2] += 1.0 - share
        neighbours = Rotation.from_matrix(rotations[index.ravel()])
        estimate = Rotation.from_matrix(rotations[frames])
        k = index.shape[1]
        for _ in range(iterations):
            base = Rotation.from_quat(np.repeat(estimate.as_quat(), k, axis=0))
            tangent = (base.inv() * neighbours).as_rotvec().reshape(*index.shape, 3)
            step = np.einsum("tk,tkj->tj", weights, tangent)
            estimate = estimate * Rotation.from_rotvec(step)
            if np.max(np.linalg.norm(step, axis=1)) < 1e-12:
                break
        out_r[frames] = estimate.as_matrix()
        out_t[frames] = np.einsum("tk,tkj->tj", weights, translations[index])
    return out_r, out_t


def _as_frames(points, name):
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[0] < 1 or points.shape[1] < 1:
        raise ValueError(f"{name} must have shape (T, n, 3) with T, n >= 1, got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{name} contains non-finite coordinates")
    return points


def _as_trajectory(rotations, translations, n_frames):
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.asarray(translations, dtype=np.float64)
    if rotations.ndim != 3 or rotations.shape[1:] != (3, 3):
        raise ValueError(f"rotations must have shape (T, 3, 3), got {rotations.shape}")
    if translations.shape != (len(rotations), 3):
        raise ValueError(f"translations must have shape ({len(rotations)}, 3), got {translations.shape}")
    if n_frames is not None and len(rotations) != n_frames:
        raise ValueError(f"expected {n_frames} rotations (one per frame), got {len(rotations)}")
    if not (np.all(np.isfinite(rotations)) and np.all(np.isfinite(translations))):
        raise ValueError("rigid trajectory contains non-finite values")
    return rotations, translations


def _normalized_masses(masses, n):
    if masses is None:
        return np.full(n, 1.0 / n)
    masses = np.asarray(masses, dtype=np.float64)
    if masses.shape != (n,):
        raise ValueError(f"masses must have shape ({n},), got {masses.shape}")
    if not np.all(np.isfinite(masses)) or np.any(masses < 0.0) or masses.sum() <= 0.0:
        raise ValueError("masses must be finite, non-negative and have a positive sum")
    return masses / masses.sum()
