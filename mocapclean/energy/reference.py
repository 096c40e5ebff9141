r"""A slow, obviously correct Discrete Shells energy: the oracle of the vectorized one.

Everything here is plain Python over one frame: loops over edges, triangles and hinges, ``math``
on floats, its own edge and hinge extraction from the face list (a dict of edges) and its own
flooring of rest quantities. It imports nothing from the vectorized core, so that a shared mistake
is unlikely; it is written from the definition

.. math::

    E(\tilde x, x) = k_L \sum_e \frac{(|e| - |\tilde e|)^2}{|\tilde e|}
                   + k_A \sum_t \frac{(A_t - \tilde A_t)^2}{\tilde A_t}
                   + k_B \sum_{e\ \mathrm{interior}} (\theta_e - \tilde\theta_e)^2
                     \frac{3 |\tilde e|^2}{\tilde A_1 + \tilde A_2},

where the divisors :math:`|\tilde e|`, :math:`\tilde A_t` and :math:`\tilde A_1 + \tilde A_2` are
raised to at least ``floor`` times their mean over the mesh (over all edges, all triangles and all
hinges respectively).

Derivatives are taken by the complex step, :math:`f'(x) = \operatorname{Im} f(x + i h) / h` with
:math:`h = 10^{-30}`: it has no subtractive cancellation, so it is exact to rounding, and it needs
no derivative formula that could share a mistake with the closed forms of the vectorized code.
The deformed-shape gradient is summed element by element (each element's energy depends only on
its own deformed vertices); the rest-shape gradient steps the whole energy, since the floors
couple every rest vertex through the means. Hessians are central differences of the exact
element gradients.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ReferenceMesh",
    "reference_mesh",
    "reference_energy",
    "reference_gradient",
    "reference_rest_gradient",
    "reference_hessian",
]

# Complex step: small enough that h^2 vanishes next to any value, large enough not to underflow.
_STEP = 1e-30


@dataclass(frozen=True)
class ReferenceMesh:
    """Elements of a triangle mesh, extracted independently of :mod:`mocapclean.energy.topology`.

    Attributes
    ----------
    triangles : list of (i, j, k)
    edges : list of (i, j) with i < j
    hinges : list of (i, j, k, l)
        Interior manifold edge ``(i, j)`` as it runs in triangle ``(i, j, k)``; ``l`` is the
        vertex opposite it in the edge's other triangle.
    nonmanifold : list of (i, j)
        Edges with more than two triangles (no hinge).
    boundary : list of (i, j)
        Edges with one triangle (no hinge).
    """

    triangles: list
    edges: list
    hinges: list
    nonmanifold: list
    boundary: list


def reference_mesh(triangles) -> ReferenceMesh:
    """Edges, hinges, boundary and non-manifold edges of a list of triangles."""
    triangles = [tuple(int(v) for v in t) for t in triangles]
    around = {}  # undirected edge -> list of (i, j, opposite) as the edge runs in each triangle
    for a, b, c in triangles:
        for i, j, k in ((a, b, c), (b, c, a), (c, a, b)):
            around.setdefault((min(i, j), max(i, j)), []).append((i, j, k))
    hinges, nonmanifold, boundary = [], [], []
    for edge, sides in around.items():
        if len(sides) == 2:
            (i, j, k), (_, _, l) = sides
            hinges.append((i, j, k, l))
        elif len(sides) == 1:
            boundary.append(edge)
        else:
            nonmanifold.append(edge)
    return ReferenceMesh(triangles, sorted(around), hinges, sorted(nonmanifold), sorted(boundary))


# Vector arithmetic on 3-tuples, valid for floats and complex numbers alike.


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _sqrt(z):
    return cmath.sqrt(z) if isinstance(z, complex) else math.sqrt(z)


def _atan2(y, x):
    """``atan2`` extended to complex-step arguments by its first-order expansion."""
    if not isinstance(y, complex) and not isinstance(x, complex):
        return math.atan2(y, x)
    y, x = complex(y), complex(x)
    r2 = x.real**2 + y.real**2
    slope = (x.real * y.imag - y.real * x.imag) / r2 if r2 > 0.0 else 0.0
    return complex(math.atan2(y.real, x.real), slope)


def _at_least(value, limit):
    """``max(value, limit)``, comparing real parts so that complex steps pass through."""
    return value if value.real >= limit.real else limit


def _length(p, q):
    return _sqrt(_dot(_sub(q, p), _sub(q, p)))


def _area(p, q, r):
    n = _cross(_sub(q, p), _sub(r, p))
    return 0.5 * _sqrt(_dot(n, n))


def _angle(xi, xj, xk, xl):
    """Signed dihedral angle; zero for a hinge collapsed onto a point, which has no normals."""
    e = _sub(xj, xi)
    length = _sqrt(_dot(e, e))
    if length == 0:
        return 0.0
    n1 = _cross(e, _sub(xk, xi))
    n2 = _cross(_sub(xl, xi), e)
    return _atan2(_dot(_cross(n1, n2), e) / length, _dot(n1, n2))


@dataclass(frozen=True)
class _Terms:
    """Per-element ``(vertices, stiffness, target)`` of the three sums, and the floored count."""

    edges: list
    triangles: list
    hinges: list
    floored: int


def _terms(rest, mesh: ReferenceMesh, k_length, k_area, k_bending, floor) -> _Terms:
    lengths = [_length(rest[i], rest[j]) for i, j in mesh.edges]
    areas = [_area(rest[i], rest[j], rest[k]) for i, j, k in mesh.triangles]
    area_sums = [_area(rest[i], rest[j], rest[k]) + _area(rest[j], rest[i], rest[l]) for i, j, k, l in mesh.hinges]
    floored = 0
    divisors = []
    for values in (lengths, areas, area_sums):
        limit = floor * sum(values) / len(values) if values else 0.0
        floored += sum(1 for v in values if v.real < limit.real)
        divisors.append([_at_least(v, limit) for v in values])
    edge_terms = [(e, k_length / d, v) for e, v, d in zip(mesh.edges, lengths, divisors[0])]
    triangle_terms = [(t, k_area / d, v) for t, v, d in zip(mesh.triangles, areas, divisors[1])]
    hinge_terms = []
    for h, d in zip(mesh.hinges, divisors[2]):
        i, j, k, l = h
        stiffness = k_bending * 3.0 * _length(rest[i], rest[j]) ** 2 / d
        hinge_terms.append((h, stiffness, _angle(rest[i], rest[j], rest[k], rest[l])))
    return _Terms(edge_terms, triangle_terms, hinge_terms, floored)


_FEATURE = {2: _length, 3: _area, 4: _angle}


def _element_energy(points, stiffness, target):
    difference = _FEATURE[len(points)](*points) - target
    if len(points) == 4:
        # Angles differ modulo a full turn: take the difference nearest zero (a real shift, so
        # complex steps pass through).
        difference = difference - 2.0 * math.pi * math.floor(difference.real / (2.0 * math.pi) + 0.5)
    return stiffness * difference**2


def _points(X):
    return [tuple(float(c) for c in row) for row in np.asarray(X, dtype=np.float64)]


def _all_terms(terms: _Terms):
    return terms.edges + terms.triangles + terms.hinges


def _energy_of(rest, deformed, mesh, material):
    terms = _terms(rest, mesh, *material)
    total = 0.0
    for vertices, stiffness, target in _all_terms(terms):
        total = total + _element_energy([deformed[v] for v in vertices], stiffness, target)
    return total, terms.floored


def _material(material):
    if material is None:
        return (0.5, 0.5, 1.0, 1e-3)
    return (material.k_length, material.k_area, material.k_bending, material.floor)


def reference_energy(rest, deformed, triangles, material=None):
    """Discrete Shells energy of one frame and the number of floored rest quantities.

    Parameters
    ----------
    rest, deformed : (n, 3) array_like
    triangles : (m, 3) array_like of int
    material : object with ``k_length, k_area, k_bending, floor``, optional
        The paper's ``(1/2, 1/2, 1, 1e-3)`` by default.

    Returns
    -------
    energy : float
    floored : int
    """
    mesh = reference_mesh(triangles)
    return _energy_of(_points(rest), _points(deformed), mesh, _material(material))


def _element_gradient(points, stiffness, target):
    """Complex-step gradient ``[(d/dx, d/dy, d/dz) per vertex]`` of one element's energy."""
    grad = []
    for a in range(len(points)):
        row = []
        for c in range(3):
            moved = list(points)
            bumped = list(points[a])
            bumped[c] = complex(bumped[c], _STEP)
            moved[a] = tuple(bumped)
            row.append(_element_energy(moved, stiffness, target).imag / _STEP)
        grad.append(row)
    return grad


def reference_gradient(rest, deformed, triangles, material=None):
    """Energy and its gradient ``d2 E`` ``(n, 3)`` by the deformed shape, summed element by element."""
    mesh = reference_mesh(triangles)
    x = _points(deformed)
    terms = _terms(_points(rest), mesh, *_material(material))
    grad = [[0.0, 0.0, 0.0] for _ in x]
    energy = 0.0
    for vertices, stiffness, target in _all_terms(terms):
        points = [x[v] for v in vertices]
        energy += _element_energy(points, stiffness, target)
        for v, row in zip(vertices, _element_gradient(points, stiffness, target)):
            for c in range(3):
                grad[v][c] += row[c]
    return energy, np.array(grad)


def reference_rest_gradient(rest, deformed, triangles, material=None):
    """Gradient ``d1 E`` ``(n, 3)`` by the rest shape: a complex step of the whole energy per coordinate."""
    mesh = reference_mesh(triangles)
    x_rest, x = _points(rest), _points(deformed)
    material = _material(material)
    grad = np.zeros((len(x_rest), 3))
    for v in range(len(x_rest)):
        for c in range(3):
            moved = list(x_rest)
            bumped = list(moved[v])
            bumped[c] = complex(bumped[c], _STEP)
            moved[v] = tuple(bumped)
            grad[v, c] = _energy_of(moved, x, mesh, material)[0].imag / _STEP
    return grad


def reference_hessian(rest, deformed, triangles, material=None, step=1e-5):
    """Dense Hessian ``d2 d2 E`` ``(3n, 3n)``: per element, central differences of its exact gradient.

    ``step`` is relative to the element's size; the error is ``O(step^2)`` relative.
    """
    mesh = reference_mesh(triangles)
    x = _points(deformed)
    terms = _terms(_points(rest), mesh, *_material(material))
    H = np.zeros((3 * len(x), 3 * len(x)))
    for vertices, stiffness, target in _all_terms(terms):
        points = [x[v] for v in vertices]
        h = step * max(_length(points[0], p) for p in points[1:])
        for a, va in enumerate(vertices):
            for c in range(3):
                sides = []
                for sign in (1.0, -1.0):
                    moved = list(points)
                    bumped = list(points[a])
                    bumped[c] += sign * h
                    moved[a] = tuple(bumped)
                    sides.append(_element_gradient(moved, stiffness, target))
                for b, vb in enumerate(vertices):
                    for d in range(3):
                        H[3 * vb + d, 3 * va + c] += (sides[0][b][d] - sides[1][b][d]) / (2.0 * h)
    return H
