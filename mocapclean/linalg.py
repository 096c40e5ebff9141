"""Small batched linear algebra shared by the layers: rigid fits and block-tridiagonal solves.

Plain functions on stacks of small matrices (any leading batch axes), at the bottom of the
package so that the flow, the rigid channel and the geodesic solvers import them downward.
"""

from __future__ import annotations

import numpy as np

__all__ = ["block_tridiagonal_solve", "nearest_rotation", "rigid_fit"]


def nearest_rotation(C: np.ndarray) -> np.ndarray:
    """The proper rotations ``(..., 3, 3)`` maximizing ``trace(R^T C)`` for covariances ``C``
    ``(..., 3, 3)`` (Kabsch with a reflection correction).

    ``C = sum_i w_i b_i a_i^T`` gives the rotation minimizing ``sum_i w_i |R a_i - b_i|^2``.
    """
    u, _, vt = np.linalg.svd(C)
    # Flip the last axis where the best orthogonal fit is a reflection; a degenerate (planar)
    # configuration can give det 0, where either sign is optimal: keep +1.
    sign = np.sign(np.linalg.det(u @ vt))
    sign = np.where(sign == 0.0, 1.0, sign)
    u = u * np.concatenate([np.ones(sign.shape + (2,)), sign[..., None]], axis=-1)[..., None, :]
    return u @ vt


def rigid_fit(source: np.ndarray, target: np.ndarray, masses: np.ndarray):
    """Best mass-weighted rigid motion ``target ~ R source + t`` (Kabsch).

    Parameters
    ----------
    source, target : (..., n, 3) float64 arrays
        Broadcast against each other (one reference against many frames, say).
    masses : (n,) float64 array
        Non-negative vertex weights with a positive sum.

    Returns
    -------
    R : (..., 3, 3) float64 array
        Proper rotations.
    t : (..., 3) float64 array
    """
    w = masses / masses.sum()
    cs = np.einsum("n,...nc->...c", w, source)
    ct = np.einsum("n,...nc->...c", w, target)
    C = np.einsum("n,...na,...nb->...ab", w, target - ct[..., None, :], source - cs[..., None, :])
    R = nearest_rotation(C)
    return R, ct - np.einsum("...ab,...b->...a", R, cs)


def block_tridiagonal_solve(
    diagonal: np.ndarray, upper: np.ndarray, rhs: np.ndarray, *, lower: np.ndarray | None = None
) -> np.ndarray:
    """Solve block-tridiagonal systems by block elimination (block Thomas), batched.

    Parameters
    ----------
    diagonal : (G, J, r, r) float64 array
        Diagonal blocks (no pivoting between blocks: for positive definite or block diagonally
        dominant systems).
    upper : (G, J - 1, r, r) float64 array
        Block ``(j, j + 1)``.
    rhs : (G, J, r) float64 array
    lower : (G, J - 1, r, r) float64 array, optional
        Block ``(j + 1, j)``; default the transpose of ``upper`` (a symmetric system).

    Returns
    -------
    (G, J, r) float64 array
    """
    J, r = diagonal.shape[1], diagonal.shape[-1]
    S = diagonal.copy()
    y = rhs.copy()
    if lower is None:
        lower = np.swapaxes(upper, -1, -2)
    for j in range(1, J):
        Z = np.linalg.solve(S[:, j - 1], np.concatenate([upper[:, j - 1], y[:, j - 1, :, None]], axis=-1))
        S[:, j] -= lower[:, j - 1] @ Z[..., :r]
        y[:, j] -= (lower[:, j - 1] @ Z[..., r:])[..., 0]
    x = np.empty_like(y)
    x[:, -1] = np.linalg.solve(S[:, -1], y[:, -1, :, None])[..., 0]
    for j in range(J - 2, -1, -1):
        x[:, j] = np.linalg.solve(S[:, j], (y[:, j] - (upper[:, j] @ x[:, j + 1, :, None])[..., 0])[..., None])[..., 0]
    return x
