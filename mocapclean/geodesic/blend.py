r"""The rotation-aware blend of two shapes: initial in-between shapes of a geodesic and cubature training shapes.

:math:`x(t) = c(t) + (1 - t) R_{t\omega}(x_0 - c_0) + t R_{(t - 1)\omega}(x_1 - c_1)`, with
``omega`` the rotation vector of the best (mass-weighted) rigid fit of ``x_1`` to ``x_0`` and
``c`` the linearly interpolated centroids: both shapes are rotated towards each other about the fit's
axis before they are averaged, so a bending or turning motion does not shrink the shape in
between as the chord does. Kept free of scipy so that the geodesic command imports it cheaply.
"""

from __future__ import annotations

import numpy as np

from mocapclean.geodesic.subspace import rotation_vector
from mocapclean.linalg import rigid_fit

__all__ = ["blend_path", "rotation_matrix"]


def rotation_matrix(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (Rodrigues)."""
    angle = np.linalg.norm(omega, axis=-1)[..., None, None]
    axis = omega / np.where(angle[..., 0] > 0, angle[..., 0], 1.0)
    K = np.zeros(omega.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def blend_path(first: np.ndarray, last: np.ndarray, t: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """Shapes ``(len(t), n, 3)`` of the rotation-aware blend from ``first`` to ``last`` (module docstring)."""
    R, _ = rigid_fit(first, last, masses)
    omega = rotation_vector(R)
    w = masses / masses.sum()
    c0, c1 = w @ first, w @ last
    t = np.asarray(t, dtype=np.float64)[:, None, None]
    from_first = (rotation_matrix(t[:, 0] * omega) @ (first - c0).T).transpose(0, 2, 1)
    from_last = (rotation_matrix((t[:, 0] - 1.0) * omega) @ (last - c1).T).transpose(0, 2, 1)
    return (1.0 - t) * (c0 + from_first) + t * (c1 + from_last)
