"""Geometry of triangle meshes, shared by the rest and deformed states of every energy.

Three kinds of *element* carry the Discrete Shells energy (Grinspun et al. 2003):

* edges ``(i, j)`` with their lengths ``L``;
* triangles ``(i, j, k)`` with their areas ``A``;
* hinges ``(i, j, k, l)``: an interior edge ``(i, j)`` with the vertex ``k`` opposite it in one
  triangle and ``l`` opposite it in the other, with the signed dihedral angle ``theta``.

Every function here takes positions ``X`` of shape ``(..., n, 3)`` (any leading batch axes, e.g.
frames) and index arrays, and returns values of shape ``(..., k)`` for ``k`` elements, local
gradients ``(..., k, p, 3)`` for elements of ``p`` vertices and local Hessians
``(..., k, 3p, 3p)``. Index arrays may be any subset of a mesh's elements (a cubature set, say),
so the same code evaluates the fine mesh, a ghost mesh or a handful of sample elements.

The dihedral angle uses ``atan2`` of the sine and cosine of the angle between the two
(area-weighted) triangle normals, which is accurate near flat hinges where ``acos`` of a dot product
has an unbounded derivative. It is zero for a flat hinge and lies in ``(-pi, pi]``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "edge_lengths",
    "triangle_areas",
    "dihedral_angles",
    "edge_length_gradients",
    "triangle_area_gradients",
    "dihedral_angle_gradients",
    "edge_length_hessians",
    "triangle_area_hessians",
    "dihedral_angle_hessians",
    "vertex_masses",
]

# Squared norms below this (relative to nothing: they are squared lengths of cross products) are
# treated as a degenerate triangle, whose normal and angle derivatives are taken to be zero rather
# than inf/NaN; the line searches of the solvers step back from such configurations.
_TINY = 1e-300
# Hessians take inverse powers up to 3/2 of squared norms, which overflow long before _TINY: below
# this a squared norm counts as degenerate there, and its terms of the Hessian are zero.
_HESSIAN_TINY = 1e-100


def _gather(X: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Positions of the vertices of each element: ``(..., k, p, 3)`` from ``(..., n, 3)`` and ``(k, p)``."""
    return X[..., index, :]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(axis=-1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting), several times faster than ``np.cross``."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def edge_lengths(X: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Lengths of edges.

    Parameters
    ----------
    X : (..., n, 3) float64 array
        Vertex positions.
    edges : (k, 2) int array
        Vertex indices of the edges.

    Returns
    -------
    (..., k) float64 array
    """
    d = X[..., edges[:, 1], :] - X[..., edges[:, 0], :]
    return np.sqrt(_dot(d, d))


def triangle_areas(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas of triangles ``(..., k)`` from positions ``(..., n, 3)`` and ``faces`` ``(k, 3)``."""
    x0, x1, x2 = (X[..., faces[:, c], :] for c in range(3))
    n = _cross(x1 - x0, x2 - x0)
    return 0.5 * np.sqrt(_dot(n, n))


def _hinge_frame(X: np.ndarray, hinges: np.ndarray):
    x0, x1, x2, x3 = (X[..., hinges[:, c], :] for c in range(4))
    e = x1 - x0
    n1 = _cross(e, x2 - x0)
    n2 = _cross(x3 - x0, e)
    return x0, x1, x2, x3, e, n1, n2


def _angle(e: np.ndarray, n1: np.ndarray, n2: np.ndarray) -> np.ndarray:
    length = np.sqrt(_dot(e, e))
    sine = _dot(_cross(n1, n2), e) / np.maximum(length, _TINY)
    return np.arctan2(sine, _dot(n1, n2))


def dihedral_angles(X: np.ndarray, hinges: np.ndarray) -> np.ndarray:
    """Signed dihedral angles ``(..., k)`` of hinges ``(k, 4)`` = ``(i, j, k, l)``.

    The angle is between the normals of the triangles ``(i, j, k)`` and ``(j, i, l)``, measured
    about the edge direction ``x_j - x_i``; zero when the hinge is flat.
    """
    _, _, _, _, e, n1, n2 = _hinge_frame(X, hinges)
    return _angle(e, n1, n2)


def edge_length_gradients(X: np.ndarray, edges: np.ndarray):
    """Lengths and their gradients with respect to the two vertices of each edge.

    Returns
    -------
    L : (..., k) float64 array
    dL : (..., k, 2, 3) float64 array
        ``dL[..., e, a, :]`` is the derivative of ``L[..., e]`` by the position of ``edges[e, a]``.
    """
    d = X[..., edges[:, 1], :] - X[..., edges[:, 0], :]
    L = np.sqrt(_dot(d, d))
    unit = d / np.maximum(L, _TINY)[..., None]
    return L, np.stack([-unit, unit], axis=-2)


def triangle_area_gradients(X: np.ndarray, faces: np.ndarray):
    """Areas and their gradients with respect to the three vertices of each triangle.

    Returns
    -------
    A : (..., k) float64 array
    dA : (..., k, 3, 3) float64 array
        ``dA[..., t, c, :] = 0.5 * nhat x (x_{c+2} - x_{c+1})`` (indices mod 3).
    """
    x0, x1, x2 = (X[..., faces[:, c], :] for c in range(3))
    n = _cross(x1 - x0, x2 - x0)
    twice_area = np.sqrt(_dot(n, n))
    nhat = n / np.maximum(twice_area, _TINY)[..., None]
    grads = np.stack(
        [_cross(nhat, x2 - x1), _cross(nhat, x0 - x2), _cross(nhat, x1 - x0)], axis=-2
    )
    return 0.5 * twice_area, 0.5 * grads


def _angle_gradient(x0, x1, x2, x3, e, n1, n2):
    """Closed-form gradient of the dihedral angle (Wardetzky et al. 2007; Tamstorf & Grinspun 2013)."""
    ee = _dot(e, e)
    length = np.sqrt(ee)
    inv_ee = 1.0 / np.maximum(ee, _TINY)
    g2 = (-length / np.maximum(_dot(n1, n1), _TINY))[..., None] * n1
    g3 = (-length / np.maximum(_dot(n2, n2), _TINY))[..., None] * n2
    # Each opposite vertex's gradient is shared between the edge's ends by where it projects onto the edge.
    t2 = (_dot(x2 - x0, e) * inv_ee)[..., None]
    t3 = (_dot(x3 - x0, e) * inv_ee)[..., None]
    g0 = (t2 - 1.0) * g2 + (t3 - 1.0) * g3
    g1 = -t2 * g2 - t3 * g3
    return np.stack([g0, g1, g2, g3], axis=-2)


def dihedral_angle_gradients(X: np.ndarray, hinges: np.ndarray):
    """Dihedral angles and their gradients with respect to the four vertices of each hinge.

    Returns
    -------
    theta : (..., k) float64 array
    dtheta : (..., k, 4, 3) float64 array
        Rows in the order of the hinge's vertices ``(i, j, k, l)``.
    """
    x0, x1, x2, x3, e, n1, n2 = _hinge_frame(X, hinges)
    return _angle(e, n1, n2), _angle_gradient(x0, x1, x2, x3, e, n1, n2)


def edge_length_hessians(X: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Hessians ``(..., k, 6, 6)`` of edge lengths by the edges' two vertices (``[x_i, x_j]`` order)."""
    d = X[..., edges[:, 1], :] - X[..., edges[:, 0], :]
    dd = _dot(d, d)
    degenerate = dd < _HESSIAN_TINY
    L = np.sqrt(np.where(degenerate, 1.0, dd))
    unit = d / L[..., None]
    block = (np.eye(3) - unit[..., :, None] * unit[..., None, :]) / L[..., None, None]
    block = np.where(degenerate[..., None, None], 0.0, block)
    top = np.concatenate([block, -block], axis=-1)
    return np.concatenate([top, -top], axis=-2)


# Second derivatives of areas and angles are obtained by forward-mode differentiation of the
# closed-form gradients: each intermediate carries its value and its derivatives in the 3p
# directions of the element's vertex coordinates, which is exact and avoids transcribing the long
# closed-form hinge Hessian.


class _Dual:
    """A value ``(..., 3)`` or ``(...)`` with its derivatives ``(..., D, 3)`` or ``(..., D)``."""

    __slots__ = ("v", "d")

    def __init__(self, v: np.ndarray, d: np.ndarray):
        self.v = v
        self.d = d

    def __sub__(self, other: "_Dual") -> "_Dual":
        return _Dual(self.v - other.v, self.d - other.d)

    def __add__(self, other: "_Dual") -> "_Dual":
        return _Dual(self.v + other.v, self.d + other.d)

    def __neg__(self) -> "_Dual":
        return _Dual(-self.v, -self.d)


def _seed(points: list[np.ndarray]) -> list[_Dual]:
    p = len(points)
    eye = np.eye(3 * p).reshape(3 * p, p, 3)
    shape = points[0].shape[:-1] + (3 * p, 3)
    return [_Dual(x, np.broadcast_to(eye[:, a, :], shape)) for a, x in enumerate(points)]


def _vcross(a: _Dual, b: _Dual) -> _Dual:
    return _Dual(
        _cross(a.v, b.v),
        _cross(a.d, b.v[..., None, :]) + _cross(a.v[..., None, :], b.d),
    )


def _vdot(a: _Dual, b: _Dual) -> _Dual:
    return _Dual(
        _dot(a.v, b.v),
        np.einsum("...di,...i->...d", a.d, b.v) + np.einsum("...i,...di->...d", a.v, b.d),
    )


def _smul(s: _Dual, a: _Dual) -> _Dual:
    """Scalar times vector."""
    return _Dual(s.v[..., None] * a.v, s.d[..., None] * a.v[..., None, :] + s.v[..., None, None] * a.d)


def _sfun(s: _Dual, value: np.ndarray, derivative: np.ndarray) -> _Dual:
    """A function of a scalar, given its value and derivative at ``s.v``."""
    return _Dual(value, derivative[..., None] * s.d)


def _guarded_power(s: _Dual, power: float, scale: float = 1.0) -> _Dual:
    """``scale * s ** power`` of a squared norm ``s``, zero (with its derivative) where it is degenerate."""
    ok = s.v >= _HESSIAN_TINY
    base = np.where(ok, s.v, 1.0)
    return _sfun(s, np.where(ok, scale * base**power, 0.0), np.where(ok, scale * power * base ** (power - 1.0), 0.0))


def _smulsc(a: _Dual, b: _Dual) -> _Dual:
    return _Dual(a.v * b.v, a.d * b.v[..., None] + a.v[..., None] * b.d)


def _stack_hessian(grads: list[_Dual]) -> np.ndarray:
    """Hessian ``(..., 3p, 3p)`` from the duals of the ``p`` vertex gradients."""
    H = np.concatenate([g.d for g in grads], axis=-1)  # (..., D, 3p)
    return 0.5 * (H + np.swapaxes(H, -1, -2))


def triangle_area_hessians(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Hessians ``(..., k, 9, 9)`` of triangle areas by their three vertices."""
    x0, x1, x2 = _seed([X[..., faces[:, c], :] for c in range(3)])
    n = _vcross(x1 - x0, x2 - x0)
    nhat_half = _smul(_guarded_power(_vdot(n, n), -0.5, 0.5), n)
    grads = [_vcross(nhat_half, x2 - x1), _vcross(nhat_half, x0 - x2), _vcross(nhat_half, x1 - x0)]
    return _stack_hessian(grads)


def dihedral_angle_hessians(X: np.ndarray, hinges: np.ndarray) -> np.ndarray:
    """Hessians ``(..., k, 12, 12)`` of dihedral angles by the hinges' four vertices."""
    x0, x1, x2, x3 = _seed([X[..., hinges[:, c], :] for c in range(4)])
    e = x1 - x0
    n1 = _vcross(e, x2 - x0)
    n2 = _vcross(x3 - x0, e)
    ee = _vdot(e, e)
    minus_length = _guarded_power(ee, 0.5, -1.0)
    inv_ee = _guarded_power(ee, -1.0)
    g2 = _smul(_smulsc(minus_length, _guarded_power(_vdot(n1, n1), -1.0)), n1)
    g3 = _smul(_smulsc(minus_length, _guarded_power(_vdot(n2, n2), -1.0)), n2)
    t2 = _smulsc(_vdot(x2 - x0, e), inv_ee)
    t3 = _smulsc(_vdot(x3 - x0, e), inv_ee)
    share = _smul(t2, g2) + _smul(t3, g3)
    g1 = -share
    g0 = share - g2 - g3
    return _stack_hessian([g0, g1, g2, g3])


def vertex_masses(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Lumped (barycentric) vertex masses: a third of the area of each incident triangle.

    Parameters
    ----------
    X : (..., n, 3) float64 array
    faces : (m, 3) int array

    Returns
    -------
    (..., n) float64 array
    """
    n = X.shape[-2]
    thirds = (triangle_areas(X, faces) / 3.0).reshape(-1, faces.shape[0])
    batch = thirds.shape[0]
    slots = (np.arange(batch)[:, None] * n + faces.reshape(-1)[None, :]).ravel()
    masses = np.bincount(slots, weights=np.repeat(thirds, 3, axis=-1).ravel(), minlength=batch * n)
    return masses.reshape(X.shape[:-1])
