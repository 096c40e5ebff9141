r"""Rigid placement of a geodesic's in-between shapes.

Discrete Shells is invariant under a rigid motion of either of its arguments, so (4), the
averagings (1) and (10) and their fixed points leave every in-between's rigid placement free: a
solver's is whatever its iteration drifted to. On the finger's geodesic the base, which the two
poses share (its vertices move 0.03 between them), swings by up to 0.27 (5% of the finger) in the
in-betweens, and two solves of a Bezier curve differ by several degrees.

:func:`placed_inbetweens` fixes the placement without changing any shape: each in-between is
moved by its best rigid fit onto the rotation-aware blend of the two ends
(:func:`~mocapclean.geodesic.blend.blend_path`) at its parameter, both the fit and the blend
weighted by :math:`m_v / (s_v^2 + \epsilon^2)`, with :math:`m_v` the vertex masses, :math:`s_v`
the distance a vertex moves between the ends and :math:`\epsilon` a tenth of the median of
:math:`s`. What does not move between the poses stays where it is (the weighted fit of the ends
is the identity on it), and a rigid motion between the poses becomes a uniform rotation (the
weighted fit of two rigid copies is exact whatever the weights).

:func:`placed_curve` places the shapes of a curve through several poses (a Bezier curve), which
has no two poses to blend: the interior shapes' rigid motions minimize the curve's kinetic energy
:math:`\sum_i \sum_v w_v |y_{i+1, v} - y_{i, v}|^2` (ends fixed), with the same weights from
each vertex's spread over the control poses, by red-black sweeps of weighted Kabsch fits of each
shape onto its neighbours' midpoint (each sweep lowers the energy; the 3x3 cross-moments of
neighbours are computed once, so a sweep costs nothing per vertex).
"""

from __future__ import annotations

import numpy as np

from mocapclean.geodesic.blend import blend_path
from mocapclean.geodesic.subspace import nearest_rotation, rigid_fit

__all__ = ["placed_curve", "placed_inbetweens"]

#: Most red-black sweeps of :func:`placed_curve`, and the relative decrease of its energy below which it stops.
_SWEEPS, _SETTLED = 2000, 1e-6


def _weights(masses: np.ndarray, poses: np.ndarray):
    """``m_v / (s_v^2 + eps^2)`` ``(n,)``, ``s_v`` the largest distance of vertex ``v`` from its mean over ``poses``; None if nothing moves."""
    spread = np.linalg.norm(poses - poses.mean(axis=0), axis=-1).max(axis=0)
    floor = max(0.1 * np.median(spread), 1e-12 * np.linalg.norm(np.ptp(poses[0], axis=0)))
    return None if floor == 0.0 else masses / (spread**2 + floor**2)


def placed_inbetweens(points: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """The curve ``points`` ``(N, n, 3)`` with its interior shapes rigidly placed (module docstring).

    Parameters
    ----------
    points : (N, n, 3) float64 array
        A curve at uniform parameters ``t_i = i / (N - 1)``; its ends stay as they are.
    masses : (n,) float64 array
        Vertex masses.

    Returns
    -------
    (N, n, 3) float64 array
        Every shape is a rigid motion of the same shape of ``points``.
    """
    points = np.array(points, dtype=np.float64)
    if len(points) <= 2:
        return points
    first, last = points[0], points[-1]
    weights = _weights(masses, points[[0, -1]])
    if weights is None:
        return points
    t = np.arange(1, len(points) - 1) / (len(points) - 1)
    R, shift = rigid_fit(points[1:-1], blend_path(first, last, t, weights), weights)
    points[1:-1] = np.einsum("tab,tnb->tna", R, points[1:-1]) + shift[:, None, :]
    return points


def placed_curve(points: np.ndarray, masses: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """The curve ``points`` ``(N, n, 3)`` with its interior shapes rigidly placed by least weighted kinetic energy.

    Parameters
    ----------
    points : (N, n, 3) float64 array
        A curve; its ends stay as they are.
    masses : (n,) float64 array
        Vertex masses.
    controls : (K, n, 3) float64 array
        The poses the curve was made from: vertices that move little over them weigh more.

    Returns
    -------
    (N, n, 3) float64 array
        Every shape is a rigid motion of the same shape of ``points``.
    """
    points = np.array(points, dtype=np.float64)
    weights = None if len(points) <= 2 else _weights(masses, np.asarray(controls, dtype=np.float64))
    if weights is None:
        return points
    N, w = len(points), weights / weights.sum()
    c = np.einsum("n,tnc->tc", w, points)
    y = points - c[:, None]
    # cross[i] = sum_v w_v (x_{i+1} - c_{i+1}) (x_i - c_i)^T; a shape's placement is (R_i, t_i).
    cross = np.einsum("n,tna,tnb->tab", w, y[1:], y[:-1])
    spread = np.einsum("n,tna,tna->t", w, y, y)
    R, t = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))
    previous = np.inf
    for _ in range(_SWEEPS):
        for start in (1, 2):
            i = np.arange(start, N - 1, 2)
            R[i] = nearest_rotation(0.5 * (R[i - 1] @ np.swapaxes(cross[i - 1], -1, -2) + R[i + 1] @ cross[i]))
            target = 0.5 * (np.einsum("tab,tb->ta", R[i - 1], c[i - 1]) + t[i - 1] + np.einsum("tab,tb->ta", R[i + 1], c[i + 1])
                            + t[i + 1])
            t[i] = target - np.einsum("tab,tb->ta", R[i], c[i])
        # sum_i |y_{i+1} - y_i|^2_w from the moments: spreads, cross terms and centroid steps.
        g = np.einsum("tab,tb->ta", R, c) + t
        energy = (spread[1:] + spread[:-1]).sum() - 2.0 * np.einsum("tab,tab->", R[1:], R[:-1] @ np.swapaxes(cross, -1, -2))
        energy += ((g[1:] - g[:-1]) ** 2).sum()
        if previous - energy <= _SETTLED * abs(energy):
            break
        previous = energy
    return np.einsum("tab,tnb->tna", R, points) + t[:, None, :]

