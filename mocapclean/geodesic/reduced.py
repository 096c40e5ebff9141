r"""Curves of shapes in a reduced space: both flows' residuals and the exact Jacobian of the asymmetric one, fast.

Shapes are :math:`x = x_\sigma + U q` (``r`` reduced coordinates), evaluated through the
reduced-order core :mod:`mocapclean.reduce.kernel`, as the flow's averaging solver is: every
feature of the Discrete Shells energy depends on a shape only through a few *edge vectors* of its
element (an edge's ``x_j - x_i``, a triangle's two sides from its first corner, a hinge's edge and
its two opposite corners from the edge's first vertex), each affine in ``q``,
:math:`v = v_\sigma + D_v q` with a constant ``3 x r`` matrix :math:`D_v` (the difference of the
basis rows of the two vertices), so

* all edge vectors of all shapes are one matrix product ``q @ D^T`` (no positions are formed);
* a reduced force :math:`\sum_k w_k \nabla_q f_k` is one product of the weighted feature
  derivatives by the edge vectors with ``D`` (no scatter to vertices);
* per-element reduced gradients :math:`D_v^T u` are batched ``r x 3`` products.

The asymmetric residual (the fixed-point equation of the flow with the averaging (10)) of interior
shape ``i`` is :math:`F_i = \sum_{j = i \pm 1} \partial_2 E(x_j, x_i) = \sum_k c_{ik} \nabla_q f_k(x_i)`
with :math:`c_{ik} = \sum_j 2 a_k(x_j) (f_k(x_i) - f_k(x_j))` (``a`` the rest shape's stiffness,
``f`` the length, area or dihedral angle). Its Jacobian is block tridiagonal:

* :math:`\partial F_i / \partial q_i = \sum_k A_{ik} g_k g_k^T + c_{ik} H_k` with
  :math:`A_{ik} = \sum_j 2 a_k(x_j)`, ``g_k`` the reduced feature gradient and ``H_k`` the
  reduced feature Hessian at :math:`x_i`;
* :math:`\partial F_i / \partial q_j = \sum_k g_k(x_i)
  [2 (f_k(x_i) - f_k(x_j)) \nabla a_k(x_j) - 2 a_k(x_j) g_k(x_j)]^T`.

The symmetric residual (averaging (1)) is the reduced gradient of (4),
:math:`E = \sum_t \sum_k (a_k(x_t) + a_k(x_{t+1})) (f_k(x_{t+1}) - f_k(x_t))^2`:
:math:`\sum_k c_{ik} \nabla_q f_k(x_i) + s_{ik} \nabla_q a_k(x_i)` with
:math:`c_{ik} = 2 (a_k(x_{i-1}) + a_k(x_i)) (f_k(x_i) - f_k(x_{i-1}))
- 2 (a_k(x_i) + a_k(x_{i+1})) (f_k(x_{i+1}) - f_k(x_i))`
and :math:`s_{ik} = (f_k(x_i) - f_k(x_{i-1}))^2 + (f_k(x_{i+1}) - f_k(x_i))^2`; a stiffness
depends on its divisor (length, area, a hinge's area sum; floored ones through the mean of their
set) and, for a hinge, on its edge's length. Its Hessian is approximated by ``J + J^T``
(:mod:`mocapclean.geodesic.newton`).

The reduced Hessians are exact and never form the ``3p x 3p`` element Hessians. With the edge
vectors affine in ``q``, each ``H_k`` is a sum of outer products of per-element reduced vectors
(``D_v^T u`` for current vectors ``u``) and of linear combinations, with current coefficients, of
constant per-element symmetric matrices (Gram matrices :math:`D_u^T D_v` and the cross-product
tensors :math:`\mathrm{sym}(D_{u,a} \times D_{v,b})`), precomputed once per basis. The weighted
sums over elements are then matrix products:

* edge length :math:`L = |e|`: :math:`H = (D_e^T D_e - g g^T) / L`;
* triangle area :math:`A = |n| / 2`, :math:`n = e_1 \times e_2`, :math:`N = \partial n / \partial q`:
  :math:`H = (N^T N - 4 g g^T) / (2 |n|) + \hat n \cdot \mathrm{sym}(D_1 \times D_2)`, with
  :math:`N^T N` expanded by :math:`(a \times b) \cdot (c \times d) = (a \cdot c)(b \cdot d) - (a \cdot d)(b \cdot c)`;
* dihedral angle: its gradient is :math:`(b_2 n_1 + b_3 n_2)` at the edge's second vertex,
  :math:`s_2 n_1` and :math:`s_3 n_2` at the opposite ones (Wardetzky et al. 2007), so
  :math:`g = (b_2 D_e + s_2 D_2)^T n_1 + (b_3 D_e + s_3 D_3)^T n_2`; its derivative is four
  outer products with the reduced gradients of the scalars ``b, s`` and two cross-product terms
  :math:`-(b_2 e + s_2 d_2) \cdot \mathrm{sym}(D_e \times D_2) + (b_3 e + s_3 d_3) \cdot \mathrm{sym}(D_e \times D_3)`
  (the antisymmetric parts cancel in the symmetric Hessian).

Rest quantities below ``material.floor`` times their mean are floored as in
:mod:`mocapclean.energy.shells`; the Jacobian takes floored stiffnesses as constants.

The Jacobian's element arrays and sums are in single precision (its entries to about 1e-7; the
residuals, the stopping rule and so the solution stay in double precision), with every product
row by row so that a curve's Jacobian is the same in any batch (:func:`_single`, :func:`_rows`).
"""

from __future__ import annotations

import numpy as np

from mocapclean.energy import DEFAULT_MATERIAL, KINDS, ElementSet, ShellsMaterial
from mocapclean.energy.geometry import TINY, cross, dot
from mocapclean.energy.shells import divisor_derivative, floored_divisors
from mocapclean.geodesic.newton import one_average
from mocapclean.parallel import thread_map
from mocapclean.reduce.kernel import GROUPS, ElementVectors, feature_gradients, features
from mocapclean.reduce.subspace import Subspace

__all__ = ["ReducedCurveSpace", "JACOBIAN_ELEMENTS"]

#: Elements per kind on which the Jacobian is evaluated (a strided, reweighted subset beyond).
JACOBIAN_ELEMENTS = 1 << 14
#: Element kind of each geometry entry and edge-vector group.
_KIND_OF = dict(
    edge="edges",
    side1="faces",
    side2="faces",
    hinge="hinges",
    opposite2="hinges",
    opposite3="hinges",
    L="edges",
    aL="edges",
    L_div="edges",
    L_low="edges",
    n="faces",
    nn="faces",
    A="faces",
    aA="faces",
    A_div="faces",
    A_low="faces",
    **{
        key: "hinges"
        for key in (
            "theta",
            "aB",
            "n1",
            "n2",
            "l",
            "ll",
            "m1",
            "m2",
            "r1",
            "r2",
            "S_div",
            "S_low",
            "s2",
            "s3",
            "t2",
            "t3",
            "b2",
            "b3",
            "inv_ll",
        )
    },
)


def _strided(elements: ElementSet, budget: int) -> ElementSet:
    """At most ``budget`` elements of each kind, every ``s``-th, weighted by ``s`` (the mesh itself when small)."""
    counts = [len(kind.index(elements)) for kind in KINDS]
    if max(counts) <= budget:
        return elements
    picks, weights = [], []
    for kind, count in zip(KINDS, counts):
        step = -(-count // budget)
        pick = np.arange(0, count, step)
        picks.append(pick)
        # Weighted so that the subset's sum estimates the whole set's.
        weights.append(kind.element_weights(elements)[pick] * (count / len(pick)))
    return elements.subset(
        picks[0], picks[1], picks[2], edge_weights=weights[0], face_weights=weights[1], hinge_weights=weights[2]
    )


#: Element evaluations (elements x shapes x reduced coordinates) per chunk of the Jacobian: in
#: single precision twice as many fit the same cache as in double.
_JACOBIAN_CHUNK = 1 << 17
#: Fewest elements per chunk of the Jacobian (many curves: per-chunk overhead would win).
_CHUNK_ELEMENTS = 256
#: Element evaluations (elements x shapes) per group of curves of a residual evaluation.
_EVALUATION_CHUNK = 1 << 15


class _Kernel(ElementVectors):
    """The edge-vector maps of one element set (:class:`~mocapclean.reduce.kernel.ElementVectors`)
    and the per-shape geometry on it, each shape a rest shape too (its stiffnesses)."""

    def __init__(self, elements: ElementSet, U: np.ndarray, X0: np.ndarray, material: ShellsMaterial):
        super().__init__(elements, U, X0)
        self.material = material
        self.weights = {kind.name: kind.element_weights(elements) for kind in KINDS}
        # Single precision: only the Jacobian reads D (see _single).
        self.single = {name: D.astype(np.float32) for name, D in self.D.items()}
        self._constants = None
        self._last_geometry = None

    # -- geometry -------------------------------------------------------------------------

    def geometry(self, q: np.ndarray) -> dict:
        """Features (lengths, areas, angles), stiffnesses and derivative ingredients of states ``(B, r)``.

        The last states' geometry is kept: a Jacobian is built at the states just evaluated (an
        accepted step), and reads it, never writes it.
        """
        last = self._last_geometry
        if last is not None and last[0].shape == q.shape and np.array_equal(last[0], q):
            return last[1]
        g = self._geometry(q)
        self._last_geometry = (np.array(q), g)
        return g

    def _geometry(self, q: np.ndarray) -> dict:
        m = self.material
        V = self.vectors(q)
        g = features(V)
        g["V"] = V
        L_div, low = floored_divisors(g["L"], m.floor)
        g["aL"], g["L_div"], g["L_low"] = m.k_length * self.weights["edges"] / L_div, L_div, low
        A_div, low = floored_divisors(g["A"], m.floor)
        g["aA"], g["A_div"], g["A_low"] = m.k_area * self.weights["faces"] / A_div, A_div, low
        r1, r2 = np.sqrt(g["m1"]), np.sqrt(g["m2"])
        S_div, low = floored_divisors(0.5 * (r1 + r2), m.floor)
        g["aB"] = m.k_bending * self.weights["hinges"] * 3.0 * g["ll"] / S_div
        g.update(r1=r1, r2=r2, S_div=S_div, S_low=low)
        return g

    def forces(self, geometry: dict, take, c: dict, stiffness: dict | None = None) -> np.ndarray:
        r"""Reduced forces :math:`\sum_k c_k \nabla_q f_k + s_k \nabla_q a_k` ``(b, r)`` of shapes
        ``take`` of a geometry.

        ``c`` ``(b, k)`` per kind weights the features' gradients; ``stiffness`` (optional, the
        same shapes) the stiffnesses' gradients, through their divisors (floored ones by the mean
        of their set, as in :func:`~mocapclean.energy.shells.shells_rest_gradient`) and, for the
        hinges, the hinge edge's length.
        """
        V = geometry["V"]
        hinge_length = hinge_area = None
        if stiffness is not None:
            m = self.material
            c = dict(c)
            for kind, a, divisor, low in (("edges", "aL", "L_div", "L_low"), ("faces", "aA", "A_div", "A_low")):
                # a = k w / divisor
                through = -stiffness[kind] * geometry[a][take] / geometry[divisor][take]
                c[kind] = c[kind] + divisor_derivative(geometry[low][take], through, m.floor)
            # a = 3 k w l^2 / S, S the hinge's area sum (floored)
            aB, S_div = geometry["aB"][take], geometry["S_div"][take]
            hinge_length = 2.0 * stiffness["hinges"] * aB / np.maximum(geometry["l"][take], TINY)
            hinge_area = divisor_derivative(geometry["S_low"][take], -stiffness["hinges"] * aB / S_div, m.floor)
        b = len(c["edges"])
        W = np.empty((b, self.matrix.shape[0]))
        shapes = {name: V[name][:, take] for name in ("edge", "side1", "side2")}
        picked = {key: geometry[key][..., take, :] for key in ("L", "n", "nn", "n1", "n2", "b2", "b3", "s2", "s3")}
        gradients = feature_gradients(shapes, picked, c)
        if hinge_length is not None:
            # dl = e . de / l; S = (|n1| + |n2|) / 2 with n1 = e x d2, n2 = d3 x e:
            # d|n1| = (d2 x n1^) . de + (n1^ x e) . dd2, d|n2| = (e x n2^) . dd3 + (n2^ x d3) . de
            he, d2, d3 = V["hinge"][:, take], V["opposite2"][:, take], V["opposite3"][:, take]
            u1 = picked["n1"] * (0.5 * hinge_area / np.maximum(geometry["r1"][take], TINY))
            u2 = picked["n2"] * (0.5 * hinge_area / np.maximum(geometry["r2"][take], TINY))
            gradients["hinge"] += he * (hinge_length / np.maximum(geometry["l"][take], TINY))
            gradients["hinge"] += np.stack(cross(d2, u1)) + np.stack(cross(u2, d3))
            gradients["opposite2"] += np.stack(cross(u1, he))
            gradients["opposite3"] += np.stack(cross(he, u2))
        for name, (start, k) in self.slices.items():
            W[:, start : start + 3 * k].reshape(b, 3, k)[...] = gradients[name].transpose(1, 0, 2)
        return W @ self.matrix

    # -- Jacobian -------------------------------------------------------------------------

    def constants(self, threads: int | None = None):
        """Per-element packed symmetric matrices of the reduced Hessians (computed on first use, on ``threads``)."""
        if self._constants is None:
            d = self.dim
            rows, cols = np.triu_indices(d)  # the packed upper triangle, as flat indices of d x d
            upper, lower = rows * d + cols, cols * d + rows

            def gram(A, B):  # sym(A^T B) packed, (k, P)
                G = np.matmul(A.transpose(0, 2, 1), B).reshape(len(A), d * d)
                return G[:, upper] if A is B else 0.5 * (G[:, upper] + G[:, lower])

            def crossed(A, B):  # sym(A_a x B_b) packed, components first: (3, k, P)
                out = np.empty((3, len(A), len(upper)), dtype=A.dtype)
                for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
                    # (A_a x B_b)_c = A_a[i] B_b[j] - A_a[j] B_b[i], all pairs (a, b) as outer products
                    P = np.matmul(A[:, i, :, None], B[:, j, None, :]) - np.matmul(A[:, j, :, None], B[:, i, None, :])
                    P = P.reshape(len(A), d * d)
                    out[c] = 0.5 * (P[:, upper] + P[:, lower])
                return out

            D = self.single
            # Largest first, so the threads finish together.
            tasks = [
                (crossed, "hinge", "opposite2"),
                (crossed, "hinge", "opposite3"),
                (crossed, "side1", "side2"),
                (gram, "edge", "edge"),
                (gram, "side1", "side1"),
                (gram, "side2", "side2"),
                (gram, "side1", "side2"),
            ]
            values = thread_map(lambda task: task[0](D[task[1]], D[task[2]]), tasks, threads=threads)
            hinge2, hinge3, face_cross, edge, side1, side2, sides = values
            self._constants = {
                "edge_gram": edge,
                "face_grams": np.stack([side1, side2, 2.0 * sides]),
                "face_cross": face_cross,
                "hinge_cross": np.stack([hinge2, hinge3]),
            }
        return self._constants


def _single(values: dict) -> dict:
    """``values`` (nested one level) in single precision: the Jacobian's inputs.

    The Jacobian is the Newton matrix, not the residual (evaluated in double precision, so the
    stopping rule and the solution are untouched): entries to about 1e-7 (tested against central
    differences) cost no iterations, and its element arrays, which memory bandwidth bounds, take
    about half the time (docs/method.md).
    """
    return {
        key: _single(value)
        if isinstance(value, dict)
        else value.astype(np.float32, copy=False)
        if value.dtype == np.float64
        else value
        for key, value in values.items()
    }


def _reduced(D: np.ndarray, vectors: list) -> list:
    """Per-element reduced vectors ``D_v^T u`` ``(k, B, r)`` for constant ``D`` ``(k, 3, r)`` and
    vectors ``u`` ``(3, B, k)``.

    Element-major, so that the products with ``D`` are one batched ``(m B, 3) x (3, r)`` product
    per element and every result is a contiguous ``(B, r)`` block per element.
    """
    B, k = vectors[0].shape[1:]
    m = len(vectors)
    columns = np.empty((k, m, B, 3), dtype=vectors[0].dtype)
    for j, v in enumerate(vectors):
        columns[:, j] = v.transpose(2, 1, 0)
    out = np.matmul(columns.reshape(k, m * B, 3), D)  # (k, m B, r)
    return [out[:, j * B : (j + 1) * B] for j in range(m)]


def _rows(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` row by row (one product per row of ``A``): a row's result does not depend on how many rows there are.

    A matrix product may round a row differently with more rows (another blocking); in single
    precision that reaches 2e-7, which a batch of curves would otherwise see as its own.
    """
    return np.matmul(A[:, None, :], B)[:, 0]


def _outer_sum(left: list, right: list) -> np.ndarray:
    """``sum over pairs and elements of left[p][k, b] right[p][k, b]^T`` ``(b, r, r)`` of element-major arrays."""
    total = 0.0
    for L, R in zip(left, right):
        total = total + np.matmul(L.transpose(1, 2, 0), R.transpose(1, 0, 2))
    return total


# -- the terms of one chunk of the Jacobian (ReducedCurveSpace._jacobian_part) ---------------
# Per-element scalars ``(b, k)`` and vectors ``(3, b, k)`` of the ``b`` interior shapes of a chunk's
# curves; per-element reduced vectors element-major ``(k, b, r)`` (:func:`_reduced`).


def _columns(scalars: np.ndarray) -> np.ndarray:
    """Per-element scalars ``(b, k)`` element-major ``(k, b, 1)``, against the reduced vectors."""
    return scalars.T[:, :, None]


def _flat(vectors: np.ndarray) -> np.ndarray:
    """Per-element vectors ``(3, b, k)`` as rows ``(b, 3k)``."""
    return vectors.transpose(1, 0, 2).reshape(vectors.shape[1], 3 * vectors.shape[-1])


def _edge_terms(V: dict, geo: dict, Dm: dict, tiny: float) -> dict:
    """The edges' lengths ``L`` ``(b, k)`` (floored at ``tiny``) and their reduced gradients ``g``."""
    L = np.maximum(geo["L"], tiny)
    (g,) = _reduced(Dm["edge"], [V["edge"] / L])
    return {"L": L, "g": g}


def _face_terms(V: dict, geo: dict, Dm: dict, tiny: float) -> dict:
    r"""The faces' normal lengths ``nn`` (floored), unit normals ``nhat``, reduced area gradients ``g`` and the
    reduced sides :math:`D_1^T e_1, D_1^T e_2, D_2^T e_1, D_2^T e_2` (``p1`` to ``p4``) of :math:`N^T N`."""
    e1, e2, nn = V["side1"], V["side2"], np.maximum(geo["nn"], tiny)
    nhat = geo["n"] / nn
    a1, p1, p2 = _reduced(Dm["side1"], [np.stack(cross(e2, nhat)), e1, e2])
    a2, p3, p4 = _reduced(Dm["side2"], [np.stack(cross(nhat, e1)), e1, e2])
    return {"nn": nn, "nhat": nhat, "g": 0.5 * (a1 + a2), "p1": p1, "p2": p2, "p3": p3, "p4": p4}


def _hinge_terms(V: dict, geo: dict, Dm: dict, tiny: float) -> dict:
    r"""The hinges' reduced angle gradients ``g``, hinge-edge lengths ``l`` ``(k, b, 1)`` (floored) and the
    reduced gradients of ``l`` and of the squared normal lengths ``m1, m2`` (``dl, dm1, dm2``), with the reduced
    vectors the angle's derivative reads: ``D_e^T`` of ``n1, n2, d2, d3`` (``En1, En2, Ed2, Ed3``),
    ``D_2^T`` of ``n1, e`` (``Dn1, De2``) and ``D_3^T`` of ``n2, e`` (``Fn2, De3``)."""
    he, d2, d3, n1, n2 = V["hinge"], V["opposite2"], V["opposite3"], geo["n1"], geo["n2"]
    En1, En2, Ee, Ed2, Ed3, Ed2n1, En2d3 = _reduced(
        Dm["hinge"], [n1, n2, he, d2, d3, np.stack(cross(d2, n1)), np.stack(cross(n2, d3))]
    )
    Dn1, De2, Dn1e = _reduced(Dm["opposite2"], [n1, he, np.stack(cross(n1, he))])
    Fn2, De3, Fen2 = _reduced(Dm["opposite3"], [n2, he, np.stack(cross(he, n2))])
    g = _columns(geo["b2"]) * En1 + _columns(geo["s2"]) * Dn1 + _columns(geo["b3"]) * En2 + _columns(geo["s3"]) * Fn2
    l = _columns(np.maximum(geo["l"], tiny))
    return {
        "g": g,
        "l": l,
        "dl": Ee / l,
        "dm1": 2.0 * (Ed2n1 + Dn1e),
        "dm2": 2.0 * (Fen2 + En2d3),
        "En1": En1,
        "En2": En2,
        "Ed2": Ed2,
        "Ed3": Ed3,
        "Dn1": Dn1,
        "De2": De2,
        "Fn2": Fn2,
        "De3": De3,
    }


def _stiffness_gradients(geo: dict, edges: dict, faces: dict, hinges: dict, tiny: float) -> tuple:
    """Reduced gradients of the edges', faces' and hinges' stiffnesses (floored divisors: constant, zero gradient)."""
    daL = -_columns(geo["aL"] / edges["L"]) * edges["g"]
    daA = -_columns(geo["aA"] / np.maximum(geo["A_div"], tiny)) * faces["g"]
    inv_r1 = _columns(1.0 / np.maximum(geo["r1"], tiny))
    inv_r2 = _columns(1.0 / np.maximum(geo["r2"], tiny))
    aB, l = _columns(geo["aB"]), hinges["l"]
    daB = (2.0 * aB / l) * hinges["dl"] - (0.25 * aB / _columns(np.maximum(geo["S_div"], tiny))) * (
        hinges["dm1"] * inv_r1 + hinges["dm2"] * inv_r2
    )
    for da, low in ((daL, "L_low"), (daA, "A_low"), (daB, "S_low")):
        if geo[low].any():
            da[geo[low].T] = 0.0
    return daL, daA, daB


def _gauss_newton_blocks(full: dict, gradients: tuple, stiffness: tuple, G: int, T: int) -> tuple:
    """Gauss-Newton part of the diagonal blocks ``(b, r, r)`` and the neighbour blocks (0.0 when ``T < 4``).

    On ``(k, G, T - 2, r)`` views of the interior shapes: neighbours are slices, not gathers. Shape
    ``j`` of a curve is interior position ``j - 1``; ``later``/``earlier`` pair interior shapes with
    their interior predecessors/successors. ``full`` holds the features and stiffnesses of all
    ``G T`` shapes.
    """

    def k_of(a):
        """Element-major, by curve."""
        return a.reshape((a.shape[0], G, T - 2) + a.shape[2:])

    def col(a, part):
        """Scalars of shapes ``part`` of each curve, element-major."""
        return a.reshape(G, T, a.shape[-1])[:, part].transpose(2, 0, 1)[..., None]

    def flat4(a):
        # Explicit sizes: a chunk may hold no element of a kind.
        return a.reshape(a.shape[0], int(np.prod(a.shape[1:-1])), a.shape[-1])

    left, right, lower_l, lower_r, upper_l, upper_r = [], [], [], [], [], []
    later, earlier = slice(2, -1), slice(1, -2)  # shapes 2..T-2 and 1..T-3
    for kind, g, da, f, a in zip(KINDS, gradients, stiffness, ("L", "A", "theta"), ("aL", "aA", "aB")):
        f, a = full[f], full[a]
        g4, da4 = k_of(g), k_of(da)
        left.append(flat4((2.0 * (col(a, slice(None, -2)) + col(a, slice(2, None)))) * g4))
        right.append(flat4(g4))
        if T < 4:
            continue
        fv = f.reshape(G, T, f.shape[-1])
        step = kind.residual(fv[:, later], fv[:, earlier])
        twice = (2.0 * step).transpose(2, 0, 1)[..., None]
        # dF_i / dq_{i-1} (i = 2..T-2) and dF_i / dq_{i+1} (i = 1..T-3).
        lower_l.append(flat4(g4[:, :, 1:]))
        lower_r.append(flat4(twice * da4[:, :, :-1] - (2.0 * col(a, earlier)) * g4[:, :, :-1]))
        upper_l.append(flat4(g4[:, :, :-1]))
        upper_r.append(flat4(-twice * da4[:, :, 1:] - (2.0 * col(a, later)) * g4[:, :, 1:]))
    diagonal = _outer_sum(left, right)
    lower = _outer_sum(lower_l, lower_r) if T >= 4 else 0.0
    upper = _outer_sum(upper_l, upper_r) if T >= 4 else 0.0
    return diagonal, lower, upper


def _curvature(geo: dict, V: dict, c: dict, C: dict, edges: dict, faces: dict, hinges: dict, r: int, tiny: float):
    r"""Curvature :math:`\sum_k c_k H_k` ``(b, r, r)`` at the interior shapes, unsymmetrized: outer products of
    reduced vectors, plus the packed terms of the constant per-element matrices on the upper triangle and,
    mirrored, the lower."""
    ce, cf, ch = c["edges"], c["faces"], c["hinges"]
    L, gL, gA = edges["L"], edges["g"], faces["g"]
    p1, p2, p3, p4 = (faces[name] for name in ("p1", "p2", "p3", "p4"))
    beta = cf / (2.0 * faces["nn"])
    packed = _packed_curvature(geo, V, c, C, L, beta, faces["nhat"])
    db2, db3, ds2, ds3 = _hinge_scalar_gradients(geo, hinges, tiny)
    bf = beta.T[:, :, None]
    cl = (ce / L).T[:, :, None]
    chh = ch.T[:, :, None]
    curvature = _outer_sum(
        [
            -cl * gL,
            -bf * p2,
            -bf * p3,
            bf * p1,
            bf * p4,
            (-4.0 * bf) * gA,
            chh * hinges["En1"],
            chh * hinges["En2"],
            chh * hinges["Dn1"],
            chh * hinges["Fn2"],
        ],
        [gL, p2, p3, p4, p1, gA, db2, db3, ds2, ds3],
    )
    rows, cols = np.triu_indices(r)
    curvature[:, rows, cols] += packed
    curvature[:, cols, rows] += np.where(rows == cols, 0.0, packed)
    return curvature


def _packed_curvature(geo: dict, V: dict, c: dict, C: dict, L: np.ndarray, beta: np.ndarray, nhat: np.ndarray):
    """The curvature's terms of constant per-element matrices (Gram and cross-product ones, :meth:`_Kernel.constants`)
    with current coefficients, as packed upper triangles ``(b, P)``."""
    e1, e2, he, d2, d3 = V["side1"], V["side2"], V["hinge"], V["opposite2"], V["opposite3"]
    ch = c["hinges"]
    packed = _rows(c["edges"] / L, C["edge_gram"])
    coefficients = np.concatenate([beta * dot(e2, e2), beta * dot(e1, e1), -beta * dot(e1, e2)], axis=1)
    P = C["edge_gram"].shape[-1]
    packed += _rows(coefficients, C["face_grams"].reshape(-1, P))
    packed += _rows(_flat(c["faces"] * nhat), C["face_cross"].reshape(-1, P))
    w2 = -(geo["b2"] * he + geo["s2"] * d2)
    w3 = geo["b3"] * he + geo["s3"] * d3
    packed += _rows(np.concatenate([_flat(ch * w2), _flat(ch * w3)], axis=1), C["hinge_cross"].reshape(-1, P))
    return packed


def _hinge_scalar_gradients(geo: dict, hinges: dict, tiny: float) -> tuple:
    """Reduced gradients of the hinge scalars ``b2, b3, s2, s3`` of the angle's gradient (``m1, m2`` floored)."""
    l, dl = hinges["l"], hinges["dl"]
    m1 = _columns(np.maximum(geo["m1"], tiny))
    m2 = _columns(np.maximum(geo["m2"], tiny))
    ds2 = -dl / m1 + (l / m1**2) * hinges["dm1"]
    ds3 = -dl / m2 + (l / m2**2) * hinges["dm2"]
    inv_ll = _columns(geo["inv_ll"])
    t2, t3, s2, s3 = (_columns(geo[name]) for name in ("t2", "t3", "s2", "s3"))
    dt2 = (hinges["De2"] + hinges["Ed2"]) * inv_ll - (2.0 * t2 / l) * dl
    dt3 = (hinges["De3"] + hinges["Ed3"]) * inv_ll - (2.0 * t3 / l) * dl
    db2 = -s2 * dt2 - t2 * ds2
    db3 = -s3 * dt3 - t3 * ds3
    return db2, db3, ds2, ds3


class ReducedCurveSpace:
    """Curves ``(G, T, r)`` of reduced states on an element set: energy (4), both residuals, the
    asymmetric one's exact Jacobian.

    Parameters
    ----------
    elements : ElementSet
        Elements over ``m`` evaluation vertices (all of a mesh's, or a cubature subset).
    vertices : (m,) int array
        Fine index of every evaluation vertex.
    subspace : Subspace
        The states' space: shapes ``x_sigma + U q`` on the fine mesh.
    material : ShellsMaterial, optional
    jacobian_elements : int
        Most elements per kind for the Jacobian (a strided subset, reweighted, beyond; the
        residual always uses all).
    threads : int, optional
        Threads over chunks of elements for the Jacobian (default: one per CPU).
    """

    full_order = False

    def __init__(
        self,
        elements: ElementSet,
        vertices: np.ndarray,
        subspace: Subspace,
        *,
        material: ShellsMaterial = DEFAULT_MATERIAL,
        jacobian_elements: int = JACOBIAN_ELEMENTS,
        threads: int | None = None,
    ):
        n, d = subspace.reference.shape[0], subspace.dim
        vertices = np.asarray(vertices, dtype=np.int64)
        U = subspace.basis.reshape(n, 3, d)[vertices]
        X0 = subspace.reference[vertices]
        self.dim = d
        self.kernel = _Kernel(elements, U, X0, material)
        self.threads = threads
        metric = _strided(elements, jacobian_elements)
        self.metric = self.kernel if metric is elements else _Kernel(metric, U, X0, material)

    # -- residual -------------------------------------------------------------------------

    def _curve_terms(self, geometry: dict, G: int, T: int, symmetric: bool = False):
        """Energy (4) per curve, the residual's feature weights ``c`` and (symmetric) stiffness weights
        of the interior shapes, and (asymmetric, one interior shape) its averaging energy
        ``E(x_0, x_1) + E(x_2, x_1)`` per curve (else zeros)."""
        energy, averaging = np.zeros(G), np.zeros(G)
        weights, stiffness = {}, {}
        for kind, f, a in zip(KINDS, ("L", "A", "theta"), ("aL", "aA", "aB")):
            value = geometry[f].reshape(G, T, geometry[f].shape[-1])
            stiff = geometry[a].reshape(G, T, geometry[a].shape[-1])
            step = kind.residual(value[:, 1:], value[:, :-1])
            # E(x_t, x_{t+1}) + E(x_{t+1}, x_t) = (a_t + a_{t+1}) (f_{t+1} - f_t)^2
            energy += ((stiff[:, :-1] + stiff[:, 1:]) * step**2).sum(axis=(1, 2))
            before, after = step[:, :-1], step[:, 1:]
            if symmetric:
                # The gradient of (4) by x_i: c_i = 2 (a_{i-1} + a_i) (f_i - f_{i-1}) - 2 (a_i + a_{i+1})
                # (f_{i+1} - f_i) on the feature, (f_i - f_{i-1})^2 + (f_{i+1} - f_i)^2 on a_i.
                c = 2.0 * ((stiff[:, :-2] + stiff[:, 1:-1]) * before - (stiff[:, 1:-1] + stiff[:, 2:]) * after)
                stiffness[kind.name] = (before**2 + after**2).reshape(G * (T - 2), value.shape[-1])
            else:
                # c_i = 2 a_{i-1} (f_i - f_{i-1}) - 2 a_{i+1} (f_{i+1} - f_i)
                c = 2.0 * (stiff[:, :-2] * before - stiff[:, 2:] * after)
                if T == 3:  # the merit only then (ReducedCurveSpace.evaluate)
                    averaging += (stiff[:, :-2] * before**2 + stiff[:, 2:] * after**2).sum(axis=(1, 2))
            weights[kind.name] = c.reshape(G * (T - 2), value.shape[-1])
        return energy, weights, stiffness or None, averaging

    def evaluate(self, states: np.ndarray, symmetric: bool = False):
        """Merit, energy (4) and residual ``(G, T - 2, r)`` of curves ``(G, T, r)``.

        Asymmetric (10): the residual ``F`` and the merit ``|F|^2`` (with one interior shape, the
        averaging energy ``E(x_0, x_1) + E(x_2, x_1)`` whose gradient ``F`` is); symmetric (1): the
        reduced gradient of (4) and the merit (4), as :meth:`CurveSpace.evaluate`.
        """
        G, T, r = states.shape
        # Many curves: groups of them on threads, each group's temporaries in cache.
        per_group = max(1, _EVALUATION_CHUNK // (T * max(self.kernel.counts.values(), default=1)))
        if G > per_group:
            parts = thread_map(
                lambda g: self._evaluate(states[g : g + per_group], symmetric),
                range(0, G, per_group),
                threads=self.threads,
            )
            energy, F, averaging = (np.concatenate([part[k] for part in parts]) for k in range(3))
        else:
            energy, F, averaging = self._evaluate(states, symmetric)
        if symmetric:
            merit = energy.copy()
        else:
            merit = averaging if one_average(T) else np.einsum("gir,gir->g", F, F)
        return merit, energy, F

    def _evaluate(self, states, symmetric):
        """Energy (4) ``(G,)``, residual ``(G, T - 2, r)`` and averaging energy ``(G,)`` (see
        ``_curve_terms``) of one group of curves."""
        G, T, r = states.shape
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            geometry = self.kernel.geometry(states.reshape(G * T, r))
            energy, weights, stiffness, averaging = self._curve_terms(geometry, G, T, symmetric)
            take = (np.arange(G)[:, None] * T + np.arange(1, T - 1)).ravel()
            return energy, self.kernel.forces(geometry, take, weights, stiffness).reshape(G, T - 2, r), averaging

    # -- Jacobian -------------------------------------------------------------------------

    def jacobian(self, states: np.ndarray, *, curvature: bool = True, definite: bool = True):
        """Blocks ``(diagonal, lower, upper)`` ``(G, T - 2, r, r)`` of the Jacobian of ``F`` (module docstring).

        ``lower[:, 0]`` and ``upper[:, -1]``, the derivatives by the fixed ends, are zero.

        Exact (to single precision) with ``curvature`` and ``definite=False``. ``definite=True``
        keeps a diagonal block's curvature terms only where the block stays positive definite with them (far from the
        solution an indefinite block steers the iteration toward other zeros of ``|F|^2``);
        ``curvature=False`` leaves them out (Gauss-Newton diagonal blocks).
        """
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._jacobian(states, curvature, definite)

    def _jacobian(self, states, use_curvature=True, definite=True):
        G, T, r = states.shape
        K = self.metric
        C = K.constants(self.threads)
        geometry = K.geometry(states.reshape(G * T, r))
        _, weights, _, _ = self._curve_terms(geometry, G, T)
        # The blocks are sums over elements, per curve: tasks of a group of curves and a chunk of
        # elements keep the (k, B, r) temporaries in cache (and many tasks balance the threads).
        most = max(K.counts.values())
        # The chunks do not depend on the number of curves: a curve's sums, added in single
        # precision chunk by chunk, come out the same in any batch.
        chunks = max(1, min(-(-most * (T - 2) * r // _JACOBIAN_CHUNK), most // _CHUNK_ELEMENTS))
        per_group = max(1, _JACOBIAN_CHUNK // (-(-most // chunks) * (T - 2) * r))
        groups = [(g, min(G, g + per_group)) for g in range(0, G, per_group)]

        def part(task):
            (g0, g1), chunk = task
            parts = {
                kind: slice(chunk * count // chunks, (chunk + 1) * count // chunks) for kind, count in K.counts.items()
            }
            rows, inner = slice(g0 * T, g1 * T), slice(g0 * (T - 2), g1 * (T - 2))
            geo = {key: value[..., rows, parts[_KIND_OF[key]]] for key, value in geometry.items() if key != "V"}
            geo["V"] = {name: value[..., rows, parts[_KIND_OF[name]]] for name, value in geometry["V"].items()}
            c = {kind: value[inner, parts[kind]] for kind, value in weights.items()}
            D = {name: K.single[name][parts[_KIND_OF[name]]] for name in GROUPS}
            constants = {
                "edge_gram": C["edge_gram"][parts["edges"]],
                "face_grams": C["face_grams"][:, parts["faces"]],
                "face_cross": C["face_cross"][:, parts["faces"]],
                "hinge_cross": C["hinge_cross"][:, :, parts["hinges"]],
            }
            out = self._jacobian_part(_single(geo), _single(c), D, constants, g1 - g0, T, r, use_curvature)
            return tuple(x.astype(np.float64) if np.ndim(x) else x for x in out)

        results = thread_map(
            part, [(group, chunk) for group in groups for chunk in range(chunks)], threads=self.threads
        )
        sums = []
        for g in range(len(groups)):
            total = results[g * chunks]
            for blocks in results[g * chunks + 1 : (g + 1) * chunks]:
                total = tuple(x + y for x, y in zip(total, blocks))
            sums.append(total)
        # Without neighbour blocks (T < 4) or curvature, a part is the scalar 0.
        total = [np.concatenate(column) if np.ndim(column[0]) else 0.0 for column in zip(*sums)]
        diagonal, coupled_lower, coupled_upper, curvature = total
        shape = (G, T - 2, r, r)
        # The blocks by the fixed ends stay zero.
        lower, upper = np.zeros(shape), np.zeros(shape)
        if T >= 4:
            lower[:, 1:] = np.reshape(coupled_lower, (G, T - 3, r, r))
            upper[:, :-1] = np.reshape(coupled_upper, (G, T - 3, r, r))
        if use_curvature:
            curvature = 0.5 * (curvature + curvature.transpose(0, 2, 1))
            if definite:
                keep = np.linalg.eigvalsh(diagonal + curvature)[:, 0] > 0.0
                curvature = np.where(keep[:, None, None], curvature, 0.0)
            diagonal = diagonal + curvature
        return diagonal.reshape(shape), lower, upper

    def _jacobian_part(self, geo, c, Dm, C, G, T, r, use_curvature):
        """Gauss-Newton diagonal, neighbour blocks and (unsymmetrized) curvature of one chunk of elements.

        Per-element reduced vectors are formed at the interior shapes only: the blocks by the fixed
        ends are not needed (the ends are no unknowns), so the neighbour blocks couple interior
        shapes, ``G (T - 3)`` of each.
        """
        i = (np.arange(G)[:, None] * T + np.arange(1, T - 1)).ravel()
        tiny = np.finfo(geo["L"].dtype).tiny  # the floor of divisors, in single precision (see _single)
        full = geo
        # Scalars are (B, k), vectors (3, B, k).
        geo = {key: value[:, i] if value.ndim == 3 else value[i] for key, value in full.items() if key != "V"}
        V = {name: value[:, i] for name, value in full["V"].items()}
        edges = _edge_terms(V, geo, Dm, tiny)
        faces = _face_terms(V, geo, Dm, tiny)
        hinges = _hinge_terms(V, geo, Dm, tiny)
        stiffness = _stiffness_gradients(geo, edges, faces, hinges, tiny)
        diagonal, lower, upper = _gauss_newton_blocks(full, (edges["g"], faces["g"], hinges["g"]), stiffness, G, T)
        if not use_curvature:
            return diagonal, lower, upper, 0.0
        return diagonal, lower, upper, _curvature(geo, V, c, C, edges, faces, hinges, r, tiny)
