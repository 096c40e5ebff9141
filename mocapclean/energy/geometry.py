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
    "TINY",
    "dot",
    "cross",
    "angle_difference",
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
#: Floor of the squared norms and lengths that divide (degenerate below it).
TINY = 1e-300
# Hessians take inverse powers up to 3/2 of squared norms, which overflow long before TINY: below
# this a squared norm counts as degenerate there, and its terms of the Hessian are zero.
_HESSIAN_TINY = 1e-100
# Elements per chunk of the forward-mode Hessians, whose dual temporaries hold 3p values per element.
_HESSIAN_CHUNK = 2048


def angle_difference(theta: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``theta - target`` wrapped to ``[-pi, pi)``.

    Dihedral angles live on a circle: a nearly folded hinge (``|theta|`` near ``pi``, as at the
    tip of a horn or an ear of a scanned mesh) crosses from ``pi`` to ``-pi`` under a small
    deformation, and the plain difference would jump by ``2 pi``. Bending energies use this
    difference, which is continuous for every deformation of less than half a turn.
    """
    difference = np.asarray(np.subtract(theta, target))
    # Almost every difference is already in range; wrap only those that are not (np.remainder
    # over all of them cost as much as the rest of an energy evaluation).
    outside = (difference < -np.pi) | (difference >= np.pi)
    if outside.any():
        difference[outside] = np.remainder(difference[outside] + np.pi, 2.0 * np.pi) - np.pi
    return difference


def _coordinates(X: np.ndarray) -> np.ndarray:
    """Components-first copy ``(3, ..., n)`` of positions ``(..., n, 3)``.

    Each coordinate is then one contiguous array, so that gathers and every later operation stream
    unit-stride ``(..., k)`` arrays instead of stride-3 views of ``(..., k, 3)`` temporaries.
    """
    return np.ascontiguousarray(np.moveaxis(X, -1, 0))


def _corners(C: np.ndarray, index: np.ndarray) -> list[tuple]:
    """Per vertex slot of ``index`` ``(k, p)``, its coordinates: ``p`` tuples of three ``(..., k)`` arrays."""
    return [tuple(C[..., index[:, a]]) for a in range(index.shape[1])]


def _element_corners(X: np.ndarray, index: np.ndarray) -> list[tuple]:
    """:func:`_corners` of positions ``(..., n, 3)``, transposing whichever is smaller."""
    if index.size >= X.shape[-2]:
        return _corners(_coordinates(X), index)
    # Few elements of a large mesh: gather their vertices first and transpose only those.
    C = np.ascontiguousarray(np.moveaxis(X[..., index.T, :], -1, 0))  # (3, ..., p, k)
    return [tuple(C[..., a, :]) for a in range(index.shape[1])]


def _stack(rows: list[tuple]) -> np.ndarray:
    """Local gradients ``(..., k, p, 3)`` from ``p`` tuples of three ``(..., k)`` arrays, in one stack."""
    flat = np.stack([c for row in rows for c in row], axis=-1)
    return flat.reshape(flat.shape[:-1] + (len(rows), 3))


# Vector arithmetic on coordinate tuples ``(x, y, z)`` of arrays, which broadcast.


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def dot(a, b):
    """Dot products of component-first vectors ``(3, ...)`` (or 3-tuples of arrays)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    """Cross products, a 3-tuple of arrays, of component-first vectors ``(3, ...)``."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _normal(x0, x1, x2):
    """Normal of a triangle, of length twice its area."""
    return cross(_sub(x1, x0), _sub(x2, x0))


def _hinge_frame(corners):
    x0, x1, x2, x3 = corners
    e = _sub(x1, x0)
    n1 = cross(e, _sub(x2, x0))
    n2 = cross(_sub(x3, x0), e)
    return x0, x2, x3, e, n1, n2


def _angle(e, n1, n2, length: np.ndarray) -> np.ndarray:
    sine = dot(cross(n1, n2), e) / np.maximum(length, TINY)
    return np.arctan2(sine, dot(n1, n2))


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
    return _lengths(_element_corners(X, edges))


def triangle_areas(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas of triangles ``(..., k)`` from positions ``(..., n, 3)`` and ``faces`` ``(k, 3)``."""
    return _areas(_element_corners(X, faces))


def dihedral_angles(X: np.ndarray, hinges: np.ndarray) -> np.ndarray:
    """Signed dihedral angles ``(..., k)`` of hinges ``(k, 4)`` = ``(i, j, k, l)``.

    The angle is between the normals of the triangles ``(i, j, k)`` and ``(j, i, l)``, measured
    about the edge direction ``x_j - x_i``; zero when the hinge is flat.
    """
    return _angles(_element_corners(X, hinges))


# Values and gradients of elements given by their corners (see _corners), for callers that gather
# several kinds of elements from one components-first copy of the positions.


def _lengths(corners) -> np.ndarray:
    x0, x1 = corners
    d = _sub(x1, x0)
    return np.sqrt(dot(d, d))


def _areas(corners) -> np.ndarray:
    n = _normal(*corners)
    return 0.5 * np.sqrt(dot(n, n))


def _angles(corners) -> np.ndarray:
    _, _, _, e, n1, n2 = _hinge_frame(corners)
    return _angle(e, n1, n2, np.sqrt(dot(e, e)))


def _hinge_rest(corners):
    """Angles, edge lengths and sums of the two triangle areas of hinges, from one gather."""
    _, _, _, e, n1, n2 = _hinge_frame(corners)
    length = np.sqrt(dot(e, e))
    # The hinge normals are the triangles' normals, of lengths twice their areas.
    area_sum = 0.5 * (np.sqrt(dot(n1, n1)) + np.sqrt(dot(n2, n2)))
    return _angle(e, n1, n2, length), length, area_sum


def _edge_length_rows(corners):
    """Lengths and their gradients as coordinate tuples per vertex slot (see :func:`_stack`)."""
    x0, x1 = corners
    d = _sub(x1, x0)
    L = np.sqrt(dot(d, d))
    unit = _scale(1.0 / np.maximum(L, TINY), d)
    return L, [(-unit[0], -unit[1], -unit[2]), unit]


def _triangle_area_rows(corners):
    """Areas and their gradients as coordinate tuples per vertex slot (see :func:`_stack`)."""
    x0, x1, x2 = corners
    n = _normal(x0, x1, x2)
    twice_area = np.sqrt(dot(n, n))
    # The half of dA = 0.5 * nhat x (opposite edge) is folded into the normal.
    half_nhat = _scale(0.5 / np.maximum(twice_area, TINY), n)
    rows = [cross(half_nhat, _sub(x2, x1)), cross(half_nhat, _sub(x0, x2)), cross(half_nhat, _sub(x1, x0))]
    return 0.5 * twice_area, rows


def _dihedral_angle_rows(corners):
    """Angles and their closed-form gradients (Wardetzky et al. 2007; Tamstorf & Grinspun 2013)
    as coordinate tuples per vertex slot (see :func:`_stack`)."""
    x0, x2, x3, e, n1, n2 = _hinge_frame(corners)
    ee = dot(e, e)
    length = np.sqrt(ee)
    theta = _angle(e, n1, n2, length)
    inv_ee = 1.0 / np.maximum(ee, TINY)
    s2 = -length / np.maximum(dot(n1, n1), TINY)
    s3 = -length / np.maximum(dot(n2, n2), TINY)
    # Each opposite vertex's gradient is shared between the edge's ends by where it projects onto the edge.
    t2 = dot(_sub(x2, x0), e) * inv_ee
    t3 = dot(_sub(x3, x0), e) * inv_ee
    a2, a3 = (t2 - 1.0) * s2, (t3 - 1.0) * s3
    b2, b3 = -t2 * s2, -t3 * s3
    rows = [
        tuple(a2 * n1[c] + a3 * n2[c] for c in range(3)),
        tuple(b2 * n1[c] + b3 * n2[c] for c in range(3)),
        _scale(s2, n1),
        _scale(s3, n2),
    ]
    return theta, rows


def _values_and_gradients(element_rows, X: np.ndarray, index: np.ndarray):
    """``element_rows`` of the corners of ``index`` in ``X``, with its rows stacked to ``(..., k, p, 3)``."""
    values, rows = element_rows(_element_corners(X, index))
    return values, _stack(rows)


def edge_length_gradients(X: np.ndarray, edges: np.ndarray):
    """Lengths ``(..., k)`` of edges and their gradients ``(..., k, 2, 3)`` by the edges' two vertices.

    ``dL[..., e, a, :]`` is the derivative of ``L[..., e]`` by the position of ``edges[e, a]``.
    """
    return _values_and_gradients(_edge_length_rows, X, edges)


def triangle_area_gradients(X: np.ndarray, faces: np.ndarray):
    """Areas ``(..., k)`` of triangles and their gradients ``(..., k, 3, 3)`` by their three vertices.

    ``dA[..., t, c, :] = 0.5 * nhat x (x_{c+2} - x_{c+1})`` (indices mod 3).
    """
    return _values_and_gradients(_triangle_area_rows, X, faces)


def dihedral_angle_gradients(X: np.ndarray, hinges: np.ndarray):
    """Dihedral angles ``(..., k)`` and their gradients ``(..., k, 4, 3)`` by the hinges' four vertices.

    Rows in the order of the hinge's vertices ``(i, j, k, l)``.
    """
    return _values_and_gradients(_dihedral_angle_rows, X, hinges)


def edge_length_hessians(X: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Hessians ``(..., k, 6, 6)`` of edge lengths by the edges' two vertices (``[x_i, x_j]`` order)."""
    x0, x1 = _element_corners(X, edges)
    d = _sub(x1, x0)
    dd = dot(d, d)
    degenerate = dd < _HESSIAN_TINY
    inv_L = np.where(degenerate, 0.0, 1.0 / np.sqrt(np.where(degenerate, 1.0, dd)))
    unit = _scale(inv_L, d)
    block = np.stack([float(a == b) * inv_L - unit[a] * unit[b] * inv_L for a in range(3) for b in range(3)], axis=-1)
    block = block.reshape(block.shape[:-1] + (3, 3))
    top = np.concatenate([block, -block], axis=-1)
    return np.concatenate([top, -top], axis=-2)


# Second derivatives of areas and angles are obtained by forward-mode differentiation of the
# closed-form gradients: each intermediate carries its value and its derivatives in the 3p
# directions of the element's vertex coordinates, which is exact and avoids transcribing the long
# closed-form hinge Hessian. Like the gradients they work on coordinate tuples: a vector's value is
# three ``(..., k)`` arrays and its derivative three ``(3p, ..., k)`` arrays (a scalar's: one each).
# The seeds' derivatives are constants ``(3p, 1, ..., 1)`` that broadcast, so differences of
# positions cost nothing until the first product.


class _Dual:
    """A value (vector: a coordinate tuple; scalar: an array) with its derivatives along a leading axis."""

    __slots__ = ("v", "d")

    def __init__(self, v, d):
        self.v = v
        self.d = d

    def __sub__(self, other: _Dual) -> _Dual:
        return _Dual(_sub(self.v, other.v), _sub(self.d, other.d))

    def __add__(self, other: _Dual) -> _Dual:
        return _Dual(tuple(a + b for a, b in zip(self.v, other.v)), tuple(a + b for a, b in zip(self.d, other.d)))

    def __neg__(self) -> _Dual:
        return _Dual(tuple(-a for a in self.v), tuple(-a for a in self.d))


def _seed(points: list[tuple]) -> list[_Dual]:
    p = len(points)
    eye = np.eye(3 * p).reshape((3 * p, p, 3) + (1,) * points[0][0].ndim)
    return [_Dual(x, tuple(eye[:, a, c] for c in range(3))) for a, x in enumerate(points)]


def _vcross(a: _Dual, b: _Dual) -> _Dual:
    return _Dual(cross(a.v, b.v), tuple(u + w for u, w in zip(cross(a.d, b.v), cross(a.v, b.d))))


def _vdot(a: _Dual, b: _Dual) -> _Dual:
    return _Dual(dot(a.v, b.v), dot(a.d, b.v) + dot(a.v, b.d))


def _smul(s: _Dual, a: _Dual) -> _Dual:
    """Scalar times vector."""
    return _Dual(_scale(s.v, a.v), tuple(s.d * x + s.v * dx for x, dx in zip(a.v, a.d)))


def _sfun(s: _Dual, value: np.ndarray, derivative: np.ndarray) -> _Dual:
    """A function of a scalar, given its value and derivative at ``s.v``."""
    return _Dual(value, derivative * s.d)


def _guarded_power(s: _Dual, power: float, scale: float = 1.0) -> _Dual:
    """``scale * s ** power`` of a squared norm ``s``, zero (with its derivative) where it is degenerate."""
    ok = s.v >= _HESSIAN_TINY
    base = np.where(ok, s.v, 1.0)
    return _sfun(s, np.where(ok, scale * base**power, 0.0), np.where(ok, scale * power * base ** (power - 1.0), 0.0))


def _smulsc(a: _Dual, b: _Dual) -> _Dual:
    return _Dual(a.v * b.v, a.d * b.v + a.v * b.d)


def _stack_hessian(grads: list[_Dual]) -> np.ndarray:
    """Hessian ``(..., k, 3p, 3p)`` from the duals of the ``p`` vertex gradients."""
    H = np.stack([d for g in grads for d in g.d], axis=-1)  # (D, ..., k, 3p)
    H = np.moveaxis(H, 0, -2)  # (..., k, D, 3p)
    out = np.add(H, np.swapaxes(H, -1, -2), out=np.empty(H.shape))
    out *= 0.5
    return out


def _by_element_chunks(hessians, X: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``hessians(X, index)`` over chunks of elements: the duals' temporaries of a chunk stay in cache."""
    if len(index) <= _HESSIAN_CHUNK:
        return hessians(X, index)
    return np.concatenate(
        [hessians(X, index[start : start + _HESSIAN_CHUNK]) for start in range(0, len(index), _HESSIAN_CHUNK)], axis=-3
    )


def triangle_area_hessians(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Hessians ``(..., k, 9, 9)`` of triangle areas by their three vertices."""
    return _by_element_chunks(_triangle_area_hessians, X, faces)


def _triangle_area_hessians(X: np.ndarray, faces: np.ndarray) -> np.ndarray:
    x0, x1, x2 = _seed(_element_corners(X, faces))
    n = _vcross(x1 - x0, x2 - x0)
    nhat_half = _smul(_guarded_power(_vdot(n, n), -0.5, 0.5), n)
    grads = [_vcross(nhat_half, x2 - x1), _vcross(nhat_half, x0 - x2), _vcross(nhat_half, x1 - x0)]
    return _stack_hessian(grads)


def dihedral_angle_hessians(X: np.ndarray, hinges: np.ndarray) -> np.ndarray:
    """Hessians ``(..., k, 12, 12)`` of dihedral angles by the hinges' four vertices."""
    return _by_element_chunks(_dihedral_angle_hessians, X, hinges)


def _dihedral_angle_hessians(X: np.ndarray, hinges: np.ndarray) -> np.ndarray:
    x0, x1, x2, x3 = _seed(_element_corners(X, hinges))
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
