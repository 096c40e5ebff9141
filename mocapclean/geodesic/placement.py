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
"""

from __future__ import annotations

import numpy as np

from mocapclean.geodesic.blend import blend_path
from mocapclean.geodesic.subspace import rigid_fit

__all__ = ["placed_inbetweens"]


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
    spread = np.linalg.norm(last - first, axis=1)
    floor = max(0.1 * np.median(spread), 1e-12 * np.linalg.norm(np.ptp(first, axis=0)))
    if floor == 0.0:
        return points
    weights = masses / (spread**2 + floor**2)
    t = np.arange(1, len(points) - 1) / (len(points) - 1)
    R, shift = rigid_fit(points[1:-1], blend_path(first, last, t, weights), weights)
    points[1:-1] = np.einsum("tab,tnb->tna", R, points[1:-1]) + shift[:, None, :]
    return points
