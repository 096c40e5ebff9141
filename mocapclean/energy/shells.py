r"""The Discrete Shells deformation energy (Grinspun et al. 2003) as the paper uses it.

For a rest shape :math:`\tilde x` and a deformed shape :math:`x` of the same mesh,

.. math::

    E(\tilde x, x) = k_L \sum_e \frac{(|e| - |\tilde e|)^2}{|\tilde e|}
                   + k_A \sum_t \frac{(A_t - \tilde A_t)^2}{\tilde A_t}
                   + k_B \sum_{e\ \mathrm{interior}} (\theta_e - \tilde\theta_e)^2
                     \frac{3 |\tilde e|^2}{\tilde A_1 + \tilde A_2}

with :math:`k_B = 1`, :math:`k_L = k_A = 1/2` (Brandt et al. 2016, section 7), :math:`\tilde A_1,
\tilde A_2` the rest areas of the edge's two triangles and :math:`\theta` the signed dihedral
angle. The factor 3 is Grinspun's (:math:`h_e = (A_1 + A_2) / (3 |e|)`).

The energy is quadratic in the deformed *features* (lengths, areas, angles) with stiffnesses and
targets that depend on the rest shape only. We keep it in that form, :class:`ElasticTargets`:

.. math::

    E(x) = \sum_k a_k (f_k(x) - f^*_k)^2 + c.

This shares the rest geometry between every energy a frame takes part in, and it collapses the
weighted sum of energies of an elastic average (paper, eq. (10)) into one energy of the same form,
since :math:`\sum_j w_j a_j (f - f_j)^2 = a (f - f^*)^2 + \mathrm{const}` with
:math:`a = \sum_j w_j a_j` and :math:`f^* = \sum_j w_j a_j f_j / a` (:func:`combine_targets`):
an average of four shapes costs one energy evaluation, not four.

Rest lengths, areas and the hinge area sums are floored at ``material.floor`` times their mean
over the mesh, so a triangle collapsed in some frame of a capture (a frame that serves as a rest
shape for its neighbours) gives large but finite stiffnesses instead of inf or NaN; the number of
floored rest quantities is returned in :attr:`ElasticTargets.floored` for the reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mocapclean.energy import geometry as geo
from mocapclean.energy.kinds import KINDS
from mocapclean.energy.topology import ElementSet

__all__ = [
    "ShellsMaterial",
    "ElasticTargets",
    "rest_targets",
    "combine_targets",
    "targets_energy",
    "features_energy",
    "targets_gradient",
    "targets_hessian",
    "shells_energy",
    "shells_gradient",
    "shells_rest_gradient",
    "shells_hessian",
    "floored_divisors",
    "divisor_derivative",
]


@dataclass(frozen=True)
class ShellsMaterial:
    """Discrete Shells stiffnesses and the floor of degenerate rest quantities.

    Attributes
    ----------
    k_length, k_area, k_bending : float
        Membrane (length, area) and bending stiffness; the paper's values by default.
    floor : float
        Rest lengths, areas and hinge area sums below ``floor`` times their mean are raised to it.
    """

    k_length: float = 0.5
    k_area: float = 0.5
    k_bending: float = 1.0
    floor: float = 1e-3


DEFAULT_MATERIAL = ShellsMaterial()


@dataclass(frozen=True, eq=False)
class ElasticTargets:
    """An energy ``sum_k a_k (f_k(x) - f*_k)^2 + c`` over the three feature kinds of an element set.

    All arrays share leading batch axes ``(...)`` (frames, or frames and examples).

    Attributes
    ----------
    length_stiffness, length_target : (..., ne) float64 arrays
    area_stiffness, area_target : (..., nf) float64 arrays
    bend_stiffness, bend_target : (..., nh) float64 arrays
    constant : (...) float64 array
        Value of the energy not carried by the quadratic terms (nonzero after combining).
    floored : (...) int64 array
        How many rest quantities were floored (see :class:`ShellsMaterial`).
    """

    length_stiffness: np.ndarray
    length_target: np.ndarray
    area_stiffness: np.ndarray
    area_target: np.ndarray
    bend_stiffness: np.ndarray
    bend_target: np.ndarray
    constant: np.ndarray
    floored: np.ndarray = field(default=None)

    @property
    def batch_shape(self) -> tuple:
        return self.constant.shape

    def take(self, index) -> ElasticTargets:
        """Select along the leading batch axis (e.g. a subset of frames); ``index`` may be any integer array."""
        return ElasticTargets(*(getattr(self, name)[index] for name in _FIELDS))

    @staticmethod
    def concatenate(parts: list[ElasticTargets], *, axis: int) -> ElasticTargets:
        """Join energies along a batch axis (e.g. neighbours' and originals' targets of each frame)."""
        return ElasticTargets(*(np.concatenate([getattr(p, name) for p in parts], axis=axis) for name in _FIELDS))


_FIELDS = (
    "length_stiffness",
    "length_target",
    "area_stiffness",
    "area_target",
    "bend_stiffness",
    "bend_target",
    "constant",
    "floored",
)


def floored_divisors(values: np.ndarray, floor: float):
    """``max(values, floor * mean)`` per batch entry, and the mask of raised entries."""
    if values.shape[-1] == 0:
        return values, np.zeros(values.shape, dtype=bool)
    limit = floor * values.mean(axis=-1, keepdims=True)
    low = values < limit
    return np.where(low, limit, values), low


# Frames per chunk of a batch are chosen so that a chunk evaluates about this many elements: its
# temporaries (tens of arrays of one value per element) then stay in cache, where a whole batch's
# run at memory speed.
_CHUNK_ELEMENTS = 1 << 16


def _chunks(elements: ElementSet, batch_shape: tuple) -> list:
    """Slices of the first batch axis for chunks of about ``_CHUNK_ELEMENTS`` element evaluations."""
    if len(batch_shape) == 0:
        return [slice(None)]
    per_entry = (len(elements.edges) + len(elements.faces) + len(elements.hinges)) * int(np.prod(batch_shape[1:]))
    step = max(1, _CHUNK_ELEMENTS // max(per_entry, 1))
    return [slice(start, start + step) for start in range(0, batch_shape[0], step)]


def _part(array: np.ndarray, ndim: int, chunk: slice) -> np.ndarray:
    """The chunk of an array that broadcasts against a batch: its own part if it has the batch's first
    axis (``ndim`` axes in all, not broadcast along the first), else the whole array."""
    return array[chunk] if array.ndim == ndim and array.shape[0] > 1 else array


def _targets_part(targets: ElasticTargets, batch_ndim: int, chunk: slice) -> ElasticTargets:
    return ElasticTargets(
        *(_part(getattr(targets, name), batch_ndim + 1, chunk) for name in _FIELDS[:6]),
        _part(targets.constant, batch_ndim, chunk),
        targets.floored,
    )


def rest_targets(rest: np.ndarray, elements: ElementSet, material: ShellsMaterial = DEFAULT_MATERIAL) -> ElasticTargets:
    """The Discrete Shells energy with rest shape(s) ``rest``, in feature form.

    Parameters
    ----------
    rest : (..., n, 3) float64 array
        Rest shapes (any batch axes).
    elements : ElementSet
        Elements of the energy (a mesh's ``topology.elements`` or a cubature subset).
    material : ShellsMaterial, optional

    Returns
    -------
    ElasticTargets
        With batch shape ``rest.shape[:-2]`` and zero constant.
    """
    rest = np.asarray(rest, dtype=np.float64)
    batch = rest.shape[:-2]
    parts = [_rest_targets(rest[chunk], elements, material) for chunk in _chunks(elements, batch)]
    return parts[0] if len(parts) == 1 else ElasticTargets.concatenate(parts, axis=0)


def _rest_targets(rest: np.ndarray, elements: ElementSet, material: ShellsMaterial) -> ElasticTargets:
    C = geo._coordinates(rest)
    lengths = geo._lengths(geo._corners(C, elements.edges))
    areas = geo._areas(geo._corners(C, elements.faces))
    theta, hinge_length, area_sum = geo._hinge_rest(geo._corners(C, elements.hinges))
    # Targets are the rest quantities as they are; only the divisors are floored.
    L_div, low_L = floored_divisors(lengths, material.floor)
    A_div, low_A = floored_divisors(areas, material.floor)
    area_sum, low_S = floored_divisors(area_sum, material.floor)
    floored = low_L.sum(-1) + low_A.sum(-1) + low_S.sum(-1)
    return ElasticTargets(
        length_stiffness=material.k_length * elements.edge_weights / L_div,
        length_target=lengths,
        area_stiffness=material.k_area * elements.face_weights / A_div,
        area_target=areas,
        bend_stiffness=material.k_bending * elements.hinge_weights * 3.0 * hinge_length**2 / area_sum,
        bend_target=theta,
        constant=np.zeros(rest.shape[:-2]),
        floored=np.asarray(floored, dtype=np.int64),
    )


def combine_targets(targets: ElasticTargets, weights: np.ndarray) -> ElasticTargets:
    """Collapse a weighted sum of energies over the last batch axis into one energy.

    ``sum_j w_j E_j(x)`` for energies ``E_j`` of batch shape ``(..., J)`` and weights ``(..., J)``
    is the energy of batch shape ``(...)`` returned (exactly, constant included).
    """
    w = np.asarray(weights, dtype=np.float64)

    def collapse(stiffness, target):
        ws = w[..., None] * stiffness
        total = ws.sum(axis=-2)
        moment = (ws * target).sum(axis=-2)
        mean = moment / np.where(total > 0, total, 1.0)
        leftover = (ws * target**2).sum(axis=-2) - total * mean**2
        return total, mean, leftover.sum(axis=-1)

    aL, tL, cL = collapse(targets.length_stiffness, targets.length_target)
    aA, tA, cA = collapse(targets.area_stiffness, targets.area_target)
    # Angles are averaged on the circle's cover nearest the first example's (see angle_difference).
    first = targets.bend_target[..., :1, :]
    aB, tB, cB = collapse(targets.bend_stiffness, first + geo.angle_difference(targets.bend_target, first))
    constant = (w * targets.constant).sum(axis=-1) + cL + cA + cB
    return ElasticTargets(aL, tL, aA, tA, aB, tB, constant, targets.floored.max(axis=-1))


def _features(X: np.ndarray, elements: ElementSet):
    """Lengths, areas and angles of shapes ``(..., n, 3)``, from one components-first copy."""
    C = geo._coordinates(X)
    return tuple(kind.values(geo._corners(C, kind.index(elements))) for kind in KINDS)


def _feature_rows(X: np.ndarray, elements: ElementSet):
    """``(value, rows)`` of lengths, areas and angles (see :func:`geometry._stack`), from one copy."""
    C = geo._coordinates(X)
    return tuple(kind.rows(geo._corners(C, kind.index(elements))) for kind in KINDS)


def _by_chunks(evaluate, X: np.ndarray, elements: ElementSet, targets: ElasticTargets):
    """``evaluate(X, targets)`` over chunks of the batch (see :data:`_CHUNK_ELEMENTS`), concatenated."""
    batch = np.broadcast_shapes(X.shape[:-2], targets.batch_shape)
    chunks = _chunks(elements, batch)
    if len(chunks) == 1:
        return evaluate(X, targets)
    ndim = len(batch)
    parts = [evaluate(_part(X, ndim + 2, chunk), _targets_part(targets, ndim, chunk)) for chunk in chunks]
    if isinstance(parts[0], tuple):
        return tuple(np.concatenate(values, axis=0) for values in zip(*parts))
    return np.concatenate(parts, axis=0)


def _energy(values, targets: ElasticTargets) -> np.ndarray:
    """Energy without its constant of the features ``values`` (one array per kind of :data:`KINDS`)."""
    return sum(
        (kind.stiffness(targets) * kind.residual(value, kind.target(targets)) ** 2).sum(-1)
        for kind, value in zip(KINDS, values)
    )


def targets_energy(
    X: np.ndarray, elements: ElementSet, targets: ElasticTargets, *, constant: bool = True
) -> np.ndarray:
    """Energy ``(...)`` of shapes ``X`` ``(..., n, 3)`` under ``targets`` of the same batch shape.

    ``constant=False`` leaves out the constant: differences of energies (line searches) are then
    free of the cancellation between a large constant and the varying part.
    """
    X = np.asarray(X, dtype=np.float64)
    value = _by_chunks(lambda x, t: _energy(_features(x, elements), t), X, elements, targets)
    return value + targets.constant if constant else value


def features_energy(targets: ElasticTargets, shapes: ElasticTargets) -> np.ndarray:
    """Energy ``(...)`` under ``targets`` of the shapes whose :func:`rest_targets` are ``shapes``.

    A shape's rest targets hold its own lengths, areas and angles, so the energy between two
    frames whose rest targets are known needs no geometry (the flow's curve energy (4), every step).
    """
    return _energy([kind.target(shapes) for kind in KINDS], targets) + targets.constant


def targets_gradient(
    X: np.ndarray, elements: ElementSet, targets: ElasticTargets, *, with_energy: bool = False, constant: bool = True
):
    """Gradient ``(..., n, 3)`` of :func:`targets_energy` by the shape (and the energy, if asked;
    ``constant`` as there)."""
    X = np.asarray(X, dtype=np.float64)
    energy, grad = _by_chunks(lambda x, t: _energy_gradient(x, elements, t), X, elements, targets)
    if not with_energy:
        return grad
    return (energy + targets.constant if constant else energy), grad


def _energy_gradient(X: np.ndarray, elements: ElementSet, targets: ElasticTargets):
    """Energy without its constant, and gradient, of one chunk."""
    energy = 0.0
    grad = None
    for kind, (value, rows) in zip(KINDS, _feature_rows(X, elements)):
        residual = kind.residual(value, kind.target(targets))
        weighted = kind.stiffness(targets) * residual
        energy = energy + (weighted * residual).sum(-1)
        local = geo._stack(rows)
        local *= (2.0 * weighted)[..., None, None]
        part = elements.scatter(kind.name, local)
        grad = part if grad is None else grad + part
    return energy, grad


@dataclass(frozen=True, eq=False)
class _HessianPattern:
    """CSR structure of the vertex-coordinate Hessian and where each local entry goes."""

    indptr: np.ndarray
    indices: np.ndarray
    slot: np.ndarray  # (total local entries,) position in CSR data
    size: int


def _hessian_pattern(elements: ElementSet) -> _HessianPattern:
    cache = elements._scatter
    if "hessian" not in cache:
        rows, cols = [], []
        for index in (kind.index(elements) for kind in KINDS):
            p = index.shape[1]
            dof = (3 * index[:, :, None] + np.arange(3)).reshape(len(index), 3 * p)
            rows.append(np.repeat(dof, 3 * p, axis=1).ravel())
            cols.append(np.tile(dof, (1, 3 * p)).ravel())
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        size = 3 * elements.n_vertices
        keys, slot = np.unique(rows * size + cols, return_inverse=True)
        indptr = np.searchsorted(keys // size, np.arange(size + 1))
        cache["hessian"] = _HessianPattern(indptr, keys % size, slot.ravel(), size)
    return cache["hessian"]


def _outer(g: np.ndarray) -> np.ndarray:
    flat = g.reshape(g.shape[:-2] + (-1,))
    return flat[..., :, None] * flat[..., None, :]


def targets_hessian(
    X: np.ndarray, elements: ElementSet, targets: ElasticTargets, *, gauss_newton: bool = False, projected: bool = False
) -> sp.csr_matrix:
    """Sparse Hessian of :func:`targets_energy` by the shape, for shapes ``(..., n, 3)``.

    Returns a ``(3 n B, 3 n B)`` CSR matrix for ``B`` shapes in the batch (block diagonal, blocks
    in batch order; coordinates ordered ``x0, y0, z0, x1, ...``). ``gauss_newton=True`` keeps only
    the positive semi-definite part ``2 a grad f grad f^T``; ``projected=True`` keeps the exact
    Hessian of every element but clamps its negative eigenvalues to zero (a positive semi-definite
    matrix that equals the Hessian wherever the elements are convex, as near a minimum).
    """
    X = np.asarray(X, dtype=np.float64)
    if gauss_newton:
        return _gauss_newton_hessian(X, elements, targets)
    pattern = _hessian_pattern(elements)
    parts = []
    for kind, (value, rows) in zip(KINDS, _feature_rows(X, elements)):
        stiffness, residual = kind.stiffness(targets), kind.residual(value, kind.target(targets))
        local = _outer(geo._stack(rows)) + residual[..., None, None] * kind.hessians(X, kind.index(elements))
        if projected:
            eigenvalues, vectors = np.linalg.eigh(local)
            local = (vectors * np.maximum(eigenvalues, 0.0)[..., None, :]) @ np.swapaxes(vectors, -1, -2)
        # The batch shape is that of the product: targets of one rest shape broadcast over many shapes.
        weighted = (2.0 * stiffness)[..., None, None] * local
        parts.append(weighted.reshape(weighted.shape[:-3] + (-1,)))
    values = np.concatenate(parts, axis=-1).reshape(-1, pattern.slot.size)
    batch = values.shape[0]
    nnz = pattern.indices.size
    data = np.bincount(
        (pattern.slot[None, :] + nnz * np.arange(batch)[:, None]).ravel(), weights=values.ravel(), minlength=nnz * batch
    )
    size = pattern.size
    indptr = np.append((pattern.indptr[:-1][None, :] + nnz * np.arange(batch)[:, None]).ravel(), batch * nnz)
    indices = (pattern.indices[None, :] + size * np.arange(batch)[:, None]).ravel()
    return sp.csr_matrix((data, indices, indptr), shape=(size * batch, size * batch))


def _gauss_newton_hessian(X: np.ndarray, elements: ElementSet, targets: ElasticTargets) -> sp.csr_matrix:
    r"""The Gauss-Newton Hessian :math:`\sum_{kinds} J^T \mathrm{diag}(2 a) J` of :func:`targets_hessian`.

    ``J`` holds the feature gradients, one sparse row per element and shape (columns offset by
    the shape's block): one sparse product per kind, several times faster than scattering the
    ``3p x 3p`` outer products into the pattern.
    """
    batch = np.broadcast_shapes(X.shape[:-2], targets.batch_shape)
    B, size = int(np.prod(batch)), 3 * X.shape[-2]
    total = sp.csr_matrix((size * B, size * B))
    for kind, (_, rows) in zip(KINDS, _feature_rows(X, elements)):
        stiffness, index = kind.stiffness(targets), kind.index(elements)
        k, p = index.shape
        if k == 0:
            continue
        local = np.broadcast_to(geo._stack(rows), batch + (k, p, 3)).reshape(B * k, 3 * p)
        columns = (3 * index[:, :, None] + np.arange(3)).reshape(1, k, 3 * p) + (size * np.arange(B))[:, None, None]
        J = sp.csr_matrix(
            (local.ravel(), columns.ravel(), np.arange(0, B * k * 3 * p + 1, 3 * p)), shape=(B * k, B * size)
        )
        total = total + J.T @ sp.diags(np.broadcast_to(2.0 * stiffness, batch + (k,)).ravel()) @ J
    return total.tocsr()


def shells_energy(
    rest: np.ndarray, deformed: np.ndarray, elements: ElementSet, material: ShellsMaterial = DEFAULT_MATERIAL
) -> np.ndarray:
    """Discrete Shells energy ``E(rest, deformed)`` ``(...)`` for shapes ``(..., n, 3)`` (broadcast)."""
    return targets_energy(np.asarray(deformed, dtype=np.float64), elements, rest_targets(rest, elements, material))


def shells_gradient(
    rest: np.ndarray, deformed: np.ndarray, elements: ElementSet, material: ShellsMaterial = DEFAULT_MATERIAL
) -> np.ndarray:
    """Gradient ``d2 E(rest, deformed)`` ``(..., n, 3)`` by the deformed shape."""
    return targets_gradient(np.asarray(deformed, dtype=np.float64), elements, rest_targets(rest, elements, material))


def shells_hessian(
    rest: np.ndarray,
    deformed: np.ndarray,
    elements: ElementSet,
    material: ShellsMaterial = DEFAULT_MATERIAL,
    *,
    gauss_newton: bool = False,
) -> sp.csr_matrix:
    """Sparse Hessian ``d2 d2 E(rest, deformed)`` (block diagonal over a batch), see :func:`targets_hessian`."""
    return targets_hessian(
        np.asarray(deformed, dtype=np.float64),
        elements,
        rest_targets(rest, elements, material),
        gauss_newton=gauss_newton,
    )


def divisor_derivative(low: np.ndarray, dE_ddivisor: np.ndarray, floor: float) -> np.ndarray:
    """Derivative of the energy by each rest quantity through the (floored) divisors.

    An unfloored divisor is the quantity itself; a floored one is ``floor * mean``, whose
    derivative by every quantity of the set is ``floor / count``.
    """
    through_mean = floor * np.where(low, dE_ddivisor, 0.0).sum(-1, keepdims=True) / max(low.shape[-1], 1)
    return np.where(low, 0.0, dE_ddivisor) + through_mean


def shells_rest_gradient(
    rest: np.ndarray, deformed: np.ndarray, elements: ElementSet, material: ShellsMaterial = DEFAULT_MATERIAL
) -> np.ndarray:
    """Gradient ``d1 E(rest, deformed)`` ``(..., n, 3)`` by the rest shape (needed by the symmetric average (1)).

    A floored divisor is ``floor`` times the mean of its rest quantities, so it depends on every
    element's rest quantity through the mean, whichever elements were floored.
    """
    rest = np.asarray(rest, dtype=np.float64)
    deformed = np.asarray(deformed, dtype=np.float64)
    rest, deformed = np.broadcast_arrays(rest, deformed)
    chunks = _chunks(elements, rest.shape[:-2])
    parts = [_rest_gradient(rest[chunk], deformed[chunk], elements, material) for chunk in chunks]
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=0)


def _stretch_rest_gradient(elements: ElementSet, kind: str, rest_values, rest_rows, deformed_values, stiffness, floor):
    """Gradient ``(..., n, 3)`` by the rest shape of the length or area term ``k w (v - v~)^2 / max(v~, floor)``.

    ``kind`` is ``'edges'`` or ``'faces'``; ``rest_values`` ``v~`` ``(..., k)`` and ``rest_rows`` their
    derivatives by the element's corners (:func:`~mocapclean.energy.geometry._edge_length_rows`,
    ``_triangle_area_rows``); ``stiffness`` is ``k w`` per element.
    """
    divisor, low = floored_divisors(rest_values, floor)
    r = deformed_values - rest_values
    dE_ddivisor = -stiffness * r**2 / divisor**2
    dE_dvalue = -2.0 * stiffness * r / divisor + divisor_derivative(low, dE_ddivisor, floor)
    local = geo._stack(rest_rows)
    local *= dE_dvalue[..., None, None]
    return elements.scatter(kind, local)


def _rest_gradient(rest: np.ndarray, deformed: np.ndarray, elements: ElementSet, m: ShellsMaterial) -> np.ndarray:
    """:func:`shells_rest_gradient` of one chunk."""
    L_def, A_def, theta_def = _features(deformed, elements)
    C = geo._coordinates(rest)
    L, dL = geo._edge_length_rows(geo._corners(C, elements.edges))
    A, dA = geo._triangle_area_rows(geo._corners(C, elements.faces))
    x0, x1, x2, x3 = geo._corners(C, elements.hinges)
    theta, dtheta = geo._dihedral_angle_rows([x0, x1, x2, x3])

    grad = _stretch_rest_gradient(elements, "edges", L, dL, L_def, m.k_length * elements.edge_weights, m.floor)
    grad += _stretch_rest_gradient(elements, "faces", A, dA, A_def, m.k_area * elements.face_weights, m.floor)

    # The hinges' edge lengths and triangle areas, by the hinges' own corners.
    hl, dhl = geo._edge_length_rows([x0, x1])
    a1, da1 = geo._triangle_area_rows([x0, x1, x2])
    a2, da2 = geo._triangle_area_rows([x1, x0, x3])
    S_div, low_S = floored_divisors(a1 + a2, m.floor)
    r = geo.angle_difference(theta_def, theta)
    kw = m.k_bending * elements.hinge_weights * 3.0
    dE_dtheta = -2.0 * kw * hl**2 / S_div * r
    dE_dl = 2.0 * kw * hl / S_div * r**2
    dE_dS = divisor_derivative(low_S, -kw * hl**2 / S_div**2 * r**2, m.floor)
    rows = [list(geo._scale(dE_dtheta, row)) for row in dtheta]
    # Rows of the hinge's vertices (i, j, k, l) that the edge (i, j) and the triangles (i, j, k) and (j, i, l) move.
    for slots, part, coefficient in (((0, 1), dhl, dE_dl), ((0, 1, 2), da1, dE_dS), ((1, 0, 3), da2, dE_dS)):
        for slot, row in zip(slots, part):
            rows[slot] = [total + coefficient * c for total, c in zip(rows[slot], row)]
    return grad + elements.scatter("hinges", geo._stack(rows))
