r"""The reduced-order core: a reduced space restricted to an element set, and the element features on it.

Shapes are :math:`x = x_\sigma + U q` (``d`` reduced coordinates), optionally with one per-frame
direction ``e_t`` more (a flow window's augmentation, :mod:`mocapclean.reduce.subspace`):
:math:`x = x_\sigma + U q_U + e_t q_e`. Every feature of the Discrete Shells energy depends on a
shape only through a few *edge vectors* of its element (translation invariance): an edge's
``x_1 - x_0``, a triangle's two sides from its first corner, a hinge's edge and its two opposite
corners from the edge's first vertex (the groups :data:`GROUPS`). Each is affine in the
coordinates, :math:`v = v_\sigma + D_v q_U + (e_{t,j} - e_{t,i}) q_e` with a constant ``3 x d``
matrix :math:`D_v` (the difference of the basis rows of its two vertices), so

* all edge vectors of all shapes are one matrix product (:meth:`ElementVectors.vectors`; no
  positions are formed, no corners gathered);
* a feature's reduced gradient is :math:`\sum_v D_v^T \nabla_v f` of its gradients by the edge
  vectors (:func:`feature_gradients`), with :math:`D_v` stacked per kind in
  :attr:`ElementVectors.jacobians` ``(k, 3 q, d)`` (``q`` edge vectors per element);
* a dihedral angle's Hessian by its three edge vectors is a closed-form ``9 x 9`` block
  (:func:`angle_hessians`).

The flow's averaging solver (:class:`~mocapclean.reduce.solver.ReducedSolver`) and the geodesic's
curve space (:class:`~mocapclean.geodesic.reduced.ReducedCurveSpace`) both evaluate the energy
through this module: the same edge vectors, feature values and feature gradients.
"""

from __future__ import annotations

import functools

import numpy as np

from mocapclean.energy import KINDS, ElementSet
from mocapclean.energy.geometry import TINY, cross, dot

__all__ = ["GROUPS", "KIND_GROUPS", "ElementVectors", "features", "feature_gradients", "angle_hessians"]

#: Edge-vector groups, in the order of the rows of :attr:`ElementVectors.matrix`.
GROUPS = ("edge", "side1", "side2", "hinge", "opposite2", "opposite3")
#: The groups of each element kind.
KIND_GROUPS = {"edges": ("edge",), "faces": ("side1", "side2"), "hinges": ("hinge", "opposite2", "opposite3")}
#: The corners ``(i, j)`` of each group's vector ``x_j - x_i``.
_CORNERS = {"edge": (0, 1), "side1": (0, 1), "side2": (0, 2), "hinge": (0, 1), "opposite2": (0, 2), "opposite3": (0, 3)}
#: The feature value of each kind in :func:`features`.
VALUES = {"edges": "L", "faces": "A", "hinges": "theta"}
#: Squared lengths (edge, twice the areas) below which a hinge is degenerate: no second derivative.
_DEGENERATE = 1e-100


class ElementVectors:
    """A reduced space restricted to an element set: its edge vectors as affine maps of the coordinates.

    Parameters
    ----------
    elements : ElementSet
        Elements over ``m`` evaluation vertices.
    basis : (m, 3, d) float64 array
        The basis ``U`` at the evaluation vertices.
    reference : (m, 3) float64 array
        ``x_sigma`` at the evaluation vertices.
    augmentation : (T, m, 3) float64 array, optional
        Per-frame directions ``e_t`` at the evaluation vertices (a last coordinate of every state).

    Attributes
    ----------
    dim : int
        ``d``.
    counts : dict
        Elements ``k`` of each kind.
    D : dict
        Per group the constant maps ``D_v`` ``(k, 3, d)``.
    matrix : (3 K, d) float64 array
        All groups' maps, rows (group, coordinate, element): every group's components contiguous.
    slices : dict
        Per group its first row in :attr:`matrix` and its number of elements.
    """

    def __init__(
        self,
        elements: ElementSet,
        basis: np.ndarray,
        reference: np.ndarray,
        augmentation: np.ndarray | None = None,
    ):
        self.dim = d = basis.shape[-1]
        self.counts = {kind.name: len(kind.index(elements)) for kind in KINDS}
        self.D, self.slices = {}, {}
        blocks, bases, shifts = [], [], []
        offset = 0
        for kind in KINDS:
            index = kind.index(elements)
            for name in KIND_GROUPS[kind.name]:
                i, j = (index[:, c] for c in _CORNERS[name])
                D = basis[j] - basis[i]  # (k, 3, d)
                self.D[name] = D
                blocks.append(D.transpose(1, 0, 2).reshape(-1, d))
                bases.append((reference[j] - reference[i]).T.reshape(-1))
                if augmentation is not None:
                    shifts.append(
                        (augmentation[:, j] - augmentation[:, i]).transpose(2, 1, 0).reshape(-1, len(augmentation))
                    )
                self.slices[name] = (offset, len(i))
                offset += 3 * len(i)
        self.matrix = np.ascontiguousarray(np.concatenate(blocks)) if blocks else np.zeros((0, d))
        self._transposed = np.ascontiguousarray(self.matrix.T)
        self.base = np.concatenate(bases)
        self._shift = None if augmentation is None else np.ascontiguousarray(np.concatenate(shifts))

    @functools.cached_property
    def jacobians(self) -> dict:
        """Per kind the maps of its groups stacked ``(k, 3 q, d)``, rows (vector, coordinate)."""
        return {kind: np.concatenate([self.D[name] for name in groups], axis=1) for kind, groups in KIND_GROUPS.items()}

    @functools.cached_property
    def augmentation_jacobians(self) -> dict | None:
        """Per kind the augmentation's differences ``(k, T, 3 q)`` (None without augmentation)."""
        if self._shift is None:
            return None
        T = self._shift.shape[1]
        return {
            kind: np.concatenate(
                [self._group(self._shift, name).reshape(3, -1, T).transpose(1, 2, 0) for name in groups], axis=2
            )
            for kind, groups in KIND_GROUPS.items()
        }

    def _group(self, rows: np.ndarray, name: str) -> np.ndarray:
        start, k = self.slices[name]
        return rows[start : start + 3 * k]

    def vectors(self, states: np.ndarray, frames=slice(None), *, by_element: bool = False) -> dict:
        """Edge vectors of every group for states ``(B, r)``: components first, ``(3, B, k)``
        (``(3, k, B)`` ``by_element``).

        ``frames`` picks the augmentation's rows of the states (with augmentation, ``r = d + 1``).
        """
        d, B = self.dim, len(states)
        if by_element:
            V = self.matrix @ states[:, :d].T
            V += self.base[:, None]
            if self._shift is not None:
                V += self._shift[:, frames] * states[:, d]
            return {name: self._group(V, name).reshape(3, -1, B) for name in GROUPS}
        V = states[:, :d] @ self._transposed
        V += self.base
        if self._shift is not None:
            V += states[:, d, None] * self._shift[:, frames].T
        return {
            name: V[:, start : start + 3 * k].reshape(B, 3, k).transpose(1, 0, 2)
            for name, (start, k) in self.slices.items()
        }


def features(V: dict, *, derivatives: bool = True) -> dict:
    """Feature values of edge vectors ``V`` (group -> ``(3, ...)`` arrays) and what their derivatives need.

    Returns
    -------
    dict
        ``L``, ``A``, ``theta``: edge lengths, triangle areas, dihedral angles ``(...)``, and ``n1``,
        ``n2`` (a hinge's normals ``e x d_2``, ``d_3 x e``); with ``derivatives``, also ``n``, ``nn``
        (a triangle's normal ``e_1 x e_2`` and its length), ``l``, ``ll``, ``m1``, ``m2``
        (the hinge edge's length and its square, the normals' squared lengths), ``inv_ll`` and the
        angle's gradient coefficients ``s2, s3, t2, t3, b2, b3`` (Wardetzky et al. 2007): its
        gradient by the opposite corners is ``s_2 n_1``, ``s_3 n_2``, by the edge
        ``b_2 n_1 + b_3 n_2``, ``t_f`` where corner ``f`` projects onto the edge.
    """
    e = V["edge"]
    g = {"L": np.sqrt(dot(e, e))}
    n = np.stack(cross(V["side1"], V["side2"]))
    nn = np.sqrt(dot(n, n))
    g["A"] = 0.5 * nn
    he, d2, d3 = V["hinge"], V["opposite2"], V["opposite3"]
    n1, n2 = np.stack(cross(he, d2)), np.stack(cross(d3, he))
    ll = dot(he, he)
    l = np.sqrt(ll)
    sine = dot(cross(n1, n2), he) / np.maximum(l, TINY)
    g["theta"] = np.arctan2(sine, dot(n1, n2))
    g.update(n1=n1, n2=n2)
    if not derivatives:
        return g
    m1, m2 = dot(n1, n1), dot(n2, n2)
    inv_ll = 1.0 / np.maximum(ll, TINY)
    s2 = -l / np.maximum(m1, TINY)
    s3 = -l / np.maximum(m2, TINY)
    t2 = dot(d2, he) * inv_ll
    t3 = dot(d3, he) * inv_ll
    g.update(n=n, nn=nn, l=l, ll=ll, m1=m1, m2=m2, inv_ll=inv_ll)
    g.update(s2=s2, s3=s3, t2=t2, t3=t3, b2=-t2 * s2, b3=-t3 * s3)
    return g


def feature_gradients(V: dict, geometry: dict, weights: dict | None = None) -> dict:
    """Gradients by the edge vectors ``(3, ...)`` of every group of the features, each times its weight.

    ``geometry`` is :func:`features` of ``V``, ``weights`` (optional, per kind, the features'
    shape) scale each element's gradients (default one); both may be a selection of the shapes of
    ``V`` (then ``V`` indexed alike).
    """
    w = weights or {}
    e = V["edge"]
    out = {"edge": e * (w.get("edges", 1.0) / np.maximum(geometry["L"], TINY))}
    # dA = (e2 x nhat) . de1 / 2 + (nhat x e1) . de2 / 2
    nh = geometry["n"] * (0.5 * w.get("faces", 1.0) / np.maximum(geometry["nn"], TINY))
    out["side1"] = np.stack(cross(V["side2"], nh))
    out["side2"] = np.stack(cross(nh, V["side1"]))
    c = w.get("hinges", 1.0)
    n1, n2 = geometry["n1"], geometry["n2"]
    out["hinge"] = (c * geometry["b2"]) * n1 + (c * geometry["b3"]) * n2
    out["opposite2"] = (c * geometry["s2"]) * n1
    out["opposite3"] = (c * geometry["s3"]) * n2
    return out


def angle_hessians(e: np.ndarray, a2: np.ndarray, a3: np.ndarray) -> np.ndarray:
    """Hessians of dihedral angles by their edge vectors ``(e, a_2, a_3)``, ``(k, 9, 9, b)``.

    The vectors ``(k, 3, b)`` are a hinge's edge ``x_1 - x_0`` and its opposite corners from the
    edge's first vertex, ``x_f - x_0`` (the groups ``hinge``, ``opposite2``, ``opposite3``). Closed
    form, by differentiating the gradient of
    :func:`~mocapclean.energy.geometry.dihedral_angle_gradients`: with normals ``n_2 = e x a_2``,
    ``n_3 = a_3 x e``, the angle's gradient is ``g_f = -|e| n_f / |n_f|^2`` by ``a_f`` and
    ``-(t_2 g_2 + t_3 g_3)`` by ``e``, where ``t_f = a_f . e / |e|^2``. Rows and columns are
    (vector, coordinate); the last axis runs over the pairs' second index (frames), so that every
    entry is contiguous. Hinges with a degenerate edge or triangle get zeros.
    """
    n2, n3 = _vector_cross(e, a2), _vector_cross(a3, e)
    ee, m2, m3 = (np.einsum("kcb,kcb->kb", v, v) for v in (e, n2, n3))
    ok = (ee > _DEGENERATE) & (m2 > _DEGENERATE) & (m3 > _DEGENERATE)
    ee, m2, m3 = (np.where(ok, v, 1.0) for v in (ee, m2, m3))
    length = np.sqrt(ee)
    t2 = (np.einsum("kcb,kcb->kb", a2, e) / ee)[:, None]
    t3 = (np.einsum("kcb,kcb->kb", a3, e) / ee)[:, None]
    s2, s3 = np.where(ok, length / m2, 0.0)[:, None], np.where(ok, length / m3, 0.0)[:, None]
    g2, g3 = -s2 * n2, -s3 * n3
    # Gradients of s_f = |e| / |n_f|^2 by e and by a_f.
    q2, q3 = (2.0 * length / m2**2)[:, None], (2.0 * length / m3**2)[:, None]
    ds2_e = e / (length * m2)[:, None] - q2 * _vector_cross(a2, n2)
    ds3_e = e / (length * m3)[:, None] + q3 * _vector_cross(a3, n3)
    ds2_a, ds3_a = q2 * _vector_cross(e, n2), -q3 * _vector_cross(e, n3)
    k, b = ee.shape
    H = np.zeros((k, 3, 3, 3, 3, b))  # (hinge, row vector, coordinate, column vector, coordinate, pair)
    s2, s3 = s2[:, None], s3[:, None]
    H[:, 1, :, 0] = s2 * _cross_matrix(a2) - _outer(n2, ds2_e)
    H[:, 1, :, 1] = -s2 * _cross_matrix(e) - _outer(n2, ds2_a)
    H[:, 2, :, 0] = -s3 * _cross_matrix(a3) - _outer(n3, ds3_e)
    H[:, 2, :, 2] = s3 * _cross_matrix(e) - _outer(n3, ds3_a)
    # The gradient by e is -(t_2 g_2 + t_3 g_3): product rule with the gradients of t_f.
    np.multiply(t2[:, :, None, None], H[:, 1], out=H[:, 0])
    H[:, 0] += t3[:, :, None, None] * H[:, 2]
    H[:, 0, :, 0] += _outer(g2, (a2 - 2.0 * t2 * e) / ee[:, None]) + _outer(g3, (a3 - 2.0 * t3 * e) / ee[:, None])
    H[:, 0, :, 1] += _outer(g2, e / ee[:, None])
    H[:, 0, :, 2] += _outer(g3, e / ee[:, None])
    H[:, 0] *= -1.0
    return H.reshape(k, 9, 9, b)


def _vector_cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross products of vectors ``(k, 3, b)`` (coordinates on axis 1)."""
    return np.stack(
        [
            u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
            u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
            u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
        ],
        axis=1,
    )


def _outer(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Outer products ``(k, 3, 3, b)`` of vectors ``(k, 3, b)``."""
    return u[:, :, None] * v[:, None]


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    """Matrices ``(k, 3, 3, b)`` of ``w -> v x w`` of vectors ``(k, 3, b)``."""
    out = np.zeros((v.shape[0], 3, 3, v.shape[2]))
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    out[:, 0, 1], out[:, 0, 2] = -z, y
    out[:, 1, 0], out[:, 1, 2] = z, -x
    out[:, 2, 0], out[:, 2, 1] = -y, x
    return out
