r"""Rigid placement of a geodesic's in-between shapes.

Discrete Shells is invariant under a rigid motion of either of its arguments, so (4), the
averagings (1) and (10) and their fixed points leave every in-between's rigid placement free: a
solver's is whatever its iteration drifted to: a part that the two poses share (a finger's base)
swings in the in-betweens, and two solves of a Bezier curve differ by degrees (docs/method.md).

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
each vertex's spread over the control poses. The placed centroids are then evenly spaced between
the ends' and the rotations maximize :math:`\sum_i \operatorname{tr}(R_{i+1}^T R_i C_i^T)`, with
:math:`C_i` the weighted 3x3 cross-moment of shapes :math:`i + 1` and :math:`i` about their
centroids: Newton's method on the rotations (:math:`R_i \leftarrow R_i \exp(\hat\delta_i)`), a
block-tridiagonal system of 3x3 blocks per step, shifted where it is not positive definite and
backtracking on the energy (5 steps for 512 shapes, where red-black sweeps of Kabsch fits had not
converged after 2,000: the shared base of a bent block still 0.2 off).
"""

from __future__ import annotations

import numpy as np

from mocapclean.geodesic.blend import blend_path, rotation_matrix
from mocapclean.linalg import block_tridiagonal_solve, rigid_fit

__all__ = ["placed_curve", "placed_inbetweens"]

#: Most Newton steps of :func:`placed_curve`, and the largest rotation (radians) of a step that ends them.
_STEPS, _SETTLED = 100, 1e-10

#: The generators of rotations ``e_k^`` (``e_k^ v = e_k x v``) and their symmetrized products.
_GENERATORS = np.array(
    [[[0, 0, 0], [0, 0, -1], [0, 1, 0]], [[0, 0, 1], [0, 0, 0], [-1, 0, 0]], [[0, -1, 0], [1, 0, 0], [0, 0, 0]]],
    dtype=np.float64,
)
_PRODUCTS = 0.5 * (
    np.einsum("kab,lbc->klac", _GENERATORS, _GENERATORS) + np.einsum("lab,kbc->klac", _GENERATORS, _GENERATORS)
)


def _weights(masses: np.ndarray, poses: np.ndarray):
    """``m_v / (s_v^2 + eps^2)`` ``(n,)``, ``s_v`` the largest distance of vertex ``v`` from its mean
    over ``poses``; None if nothing moves."""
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
    # cross[i] = sum_v w_v (x_{i+1} - c_{i+1}) (x_i - c_i)^T
    cross = np.einsum("n,tna,tnb->tab", w, y[1:], y[:-1])
    R = _least_kinetic_rotations(np.swapaxes(cross, -1, -2))
    centroids = c[0] + np.linspace(0.0, 1.0, N)[1:-1, None] * (c[-1] - c[0])
    points[1:-1] = np.einsum("tab,tnb->tna", R[1:-1], y[1:-1]) + centroids[:, None, :]
    return points


def _least_kinetic_rotations(X: np.ndarray) -> np.ndarray:
    """Rotations ``(N, 3, 3)``, the ends the identity, maximizing ``sum_i tr(R_{i+1}^T R_i X_i)`` for
    ``X`` ``(N - 1, 3, 3)``.

    With ``A_i = R_{i+1}^T R_i`` a term is ``h = tr(exp(-b^) A exp(a^) X)`` for the steps ``a`` of
    ``R_i`` and ``b`` of ``R_{i+1}``; at zero its derivatives are ``tr(E_k X A)``, ``-tr(E_k A X)``,
    ``tr(S_kl X A)``, ``tr(S_kl A X)`` and ``-tr(E_l A E_k X)`` (``E`` the generators, ``S`` their
    symmetrized products).
    """
    N = len(X) + 1
    R = np.tile(np.eye(3), (N, 1, 1))
    current, damping = _kinetic_energy(R, X), 0.0
    for _ in range(_STEPS):
        gradient, diagonal, upper = _kinetic_derivatives(R, X)
        scale = np.abs(np.einsum("tii->t", diagonal)).max() + np.finfo(float).tiny
        for _ in range(60):
            shifted = diagonal + damping * scale * np.eye(3)
            step = block_tridiagonal_solve(shifted[None], upper[None], -gradient[None])[0]
            slope = np.einsum("tk,tk->", gradient, step)
            trial = R.copy()
            trial[1:-1] = R[1:-1] @ rotation_matrix(step)
            value = _kinetic_energy(trial, X)
            # Far from the optimum the Hessian can be indefinite: more shift until the step descends.
            if slope < 0.0 and np.isfinite(value) and value <= current + 1e-4 * slope:
                break
            damping = max(10.0 * damping, 1e-10)
        else:
            return R
        R, current, damping = trial, value, 0.1 * damping if damping > 1e-10 else 0.0
        if np.abs(step).max() < _SETTLED:
            break
    return R


def _kinetic_energy(R: np.ndarray, X: np.ndarray) -> float:
    """``-sum_i tr(R_{i+1}^T R_i X_i)``, the rotations' part of the kinetic energy up to a constant."""
    return -float(np.einsum("tba,tbc,tca->", R[1:], R[:-1], X))


def _kinetic_derivatives(R: np.ndarray, X: np.ndarray):
    """Gradient ``(N - 2, 3)``, diagonal ``(N - 2, 3, 3)`` and upper ``(N - 3, 3, 3)`` Hessian blocks
    of :func:`_kinetic_energy`.

    By the steps ``R_j <- R_j exp(delta_j^)`` of the interior rotations, at zero (shape ``j`` is
    the ``a`` of term ``j`` and the ``b`` of term ``j - 1``; see :func:`_least_kinetic_rotations`).
    """
    A = np.swapaxes(R[1:], -1, -2) @ R[:-1]
    AX, XA = A @ X, X @ A
    gradient = -(np.einsum("kab,tba->tk", _GENERATORS, XA)[1:] - np.einsum("kab,tba->tk", _GENERATORS, AX)[:-1])
    diagonal = -(np.einsum("klab,tba->tkl", _PRODUCTS, XA)[1:] + np.einsum("klab,tba->tkl", _PRODUCTS, AX)[:-1])
    upper = np.einsum("lab,tbc,kcd,tda->tkl", _GENERATORS, A, _GENERATORS, X)[1:-1]
    return gradient, diagonal, upper
