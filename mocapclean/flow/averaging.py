r"""Elastic shape averaging at full order: Newton's method on the sparse Hessian.

The weighted elastic average of examples :math:`y_0, \dots, y_\mu` with weights :math:`w_j` is

.. math::

    A(w_0, y_0, \dots, w_\mu, y_\mu) = \operatorname{argmin}_y \sum_j w_j E(y_j, y)          \quad (10)

or, symmetrically, :math:`\operatorname{argmin}_y \sum_j w_j (E(y_j, y) + E(y, y_j))` (1)
(Brandt et al. 2016, sections 3 and 6). The asymmetric objective is one
:class:`~mocapclean.energy.ElasticTargets` energy (:func:`~mocapclean.energy.combine_targets`).

:class:`FullOrderSolver` minimizes a batch of such problems (all frames of a flow step) at once:
the batched Levenberg-Marquardt of the reduced solver (:mod:`mocapclean.reduce.levenberg`), each
damped step one sparse solve of the block-diagonal Hessian of the frames; a trial energy that is
not finite (a step into an inverted or collapsed triangle) rejects the step. The six rigid
motions, along which the objective is flat, have no curvature and the gradient no component along
them, so the least shift only makes the system definite. Far from the minimum (noisy examples,
large deformations) the exact Hessian is indefinite, so every element's Hessian is clamped to its
positive semi-definite part ("projected Newton"): the step is always one of descent, and near the
minimum it is Newton's. For the symmetric terms, whose unknown is the rest shape, the Hessian is
approximated by that of the asymmetric terms (they agree where the examples meet, see the proof
of Lemma 2).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mocapclean.energy import (
    DEFAULT_MATERIAL,
    KINDS,
    ElasticTargets,
    MeshTopology,
    ShellsMaterial,
    combine_targets,
    rest_targets,
    shells_energy,
    shells_rest_gradient,
    targets_energy,
    targets_gradient,
    targets_hessian,
)
from mocapclean.reduce.levenberg import levenberg_marquardt, rounding_level
from mocapclean.reduce.problem import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, AverageResult, SymmetricTerms

__all__ = ["FullOrderSolver", "elastic_average"]

#: Initial (and least after a rejection) damping, relative to the largest curvature: the fine
#: mesh's membrane curvature is orders above its bending curvature, which a damping of the
#: reduced solver's (1e-6) would slow to linear convergence.
_DAMPING_START = 1e-10


class FullOrderSolver:
    """Batched projected-Newton solver of averaging problems on the full mesh (the oracle of the reduced solver).

    Parameters
    ----------
    topology : MeshTopology
    material : ShellsMaterial, optional
    tolerance : float, optional
        A problem has converged when its Newton step moves the mesh (2-norm over all vertices) by
        less than ``tolerance`` times the bounding-box diagonal of its initial shape.
    max_iterations : int, optional
    unit : float, optional
        Length that the states measure positions in (:func:`~mocapclean.reduce.problem.unit_length` of
        a reference shape makes the problems the same whatever the mesh's units); default the
        points' own units.
    """

    def __init__(
        self,
        topology: MeshTopology,
        *,
        material: ShellsMaterial = DEFAULT_MATERIAL,
        tolerance: float = DEFAULT_TOLERANCE,
        max_iterations: int = DEFAULT_MAX_ITERATIONS,
        unit: float = 1.0,
    ):
        self.topology = topology
        self.elements = topology.elements
        self.material = material
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.unit = float(unit)

    def encode(self, points: np.ndarray) -> np.ndarray:
        """States ``(T, n, 3)``: the points in :attr:`unit`."""
        return np.array(points, dtype=np.float64) / self.unit

    def decode(self, states: np.ndarray) -> np.ndarray:
        """Points ``(T, n, 3)`` of states, in the mesh's units."""
        return np.asarray(states) * self.unit

    def positions(self, states: np.ndarray) -> np.ndarray:
        """Positions ``(T, n, 3)`` on the (fine) evaluation mesh, in :attr:`unit`."""
        return np.asarray(states)

    def _objective(self, Y, targets, symmetric, *, gradient):
        """Objective ``(B,)`` without the targets' constant, and its gradient ``(B, n, 3)`` if asked."""
        if gradient:
            energy, grad = targets_gradient(Y, self.elements, targets, with_energy=True, constant=False)
        else:
            energy, grad = targets_energy(Y, self.elements, targets, constant=False), None
        if symmetric is not None:
            rest = Y[:, None]
            energy = energy + (
                symmetric.weights * shells_energy(rest, symmetric.positions, self.elements, self.material)
            ).sum(1)
            if gradient:
                grad = grad + np.einsum(
                    "bj,bjnc->bnc",
                    symmetric.weights,
                    shells_rest_gradient(rest, symmetric.positions, self.elements, self.material),
                )
        return energy, grad

    def minimize(
        self,
        targets: ElasticTargets,
        init: np.ndarray,
        *,
        frames: np.ndarray | None = None,
        symmetric: SymmetricTerms | None = None,
    ) -> AverageResult:
        """:meth:`~mocapclean.reduce.problem.AveragingSolver.minimize` from positions ``init`` ``(B, n, 3)``."""
        init = np.asarray(init, dtype=np.float64)
        scale = np.linalg.norm(init.max(axis=1) - init.min(axis=1), axis=-1)
        hessian_factor = 2.0 if symmetric is not None else 1.0

        def derivatives(rows, Y, *, hessian):
            sub = targets.take(rows)
            energy, grad = self._objective(Y, sub, None if symmetric is None else symmetric.take(rows), gradient=True)
            H = hessian_factor * targets_hessian(Y, self.elements, sub, projected=True)
            return energy, rounding_level(energy, _feature_magnitude(Y, self.elements, sub)), grad, H

        def energy(rows, Y):
            sym = None if symmetric is None else symmetric.take(rows)
            return self._objective(Y, targets.take(rows), sym, gradient=False)[0]

        states, converged, iterations = levenberg_marquardt(
            derivatives,
            energy,
            _SparseModel,
            init,
            tolerance=self.tolerance * scale,
            max_iterations=self.max_iterations,
            damping=_DAMPING_START,
        )
        return AverageResult(states, converged, iterations)


def _feature_magnitude(Y: np.ndarray, elements, targets: ElasticTargets) -> np.ndarray:
    """``sum_k a_k f_k^2`` ``(B,)`` of shapes ``(B, n, 3)``: the scale of the objective's rounding level."""
    zero = {f"{kind.feature}_target": np.zeros_like(kind.target(targets)) for kind in KINDS}
    return targets_energy(Y, elements, dataclasses.replace(targets, **zero), constant=False)


class _SparseModel:
    """The quadratic models of a batch of frames on their block-diagonal sparse Hessian, and their damped steps.

    ``top`` is the largest diagonal entry of each frame's block; the projected-Newton Hessian is
    positive semi-definite, so any positive ``floor`` makes ``H + floor I`` definite.
    """

    def __init__(self, H: sp.spmatrix, grad: np.ndarray):
        self.H, self.grad = H.tocsr(), grad
        self.size = grad[0].size
        tiny = np.finfo(float).tiny
        self.top = np.maximum(self.H.diagonal().reshape(len(grad), -1).max(axis=1), tiny)
        self.floor = 1e-10 * self.top + tiny

    def step(self, rows, shift: np.ndarray):
        """Steps ``-(H + shift I)^{-1} g`` ``(b, n, 3)`` of frames ``rows`` and their model decreases ``(b,)``."""
        index = np.arange(len(self.grad))[rows]
        H = self.H if len(index) == len(self.grad) else _diagonal_blocks(self.H, index, self.size)
        g = self.grad[index].reshape(-1)
        d = spla.spsolve((H + sp.diags(np.repeat(shift, self.size))).tocsc(), -g)
        predicted = -(d * (g + 0.5 * (H @ d))).reshape(len(index), -1).sum(axis=1)
        return d.reshape((len(index),) + self.grad.shape[1:]), predicted


def _diagonal_blocks(H: sp.csr_matrix, index: np.ndarray, size: int) -> sp.csr_matrix:
    """The block-diagonal matrix of the diagonal blocks ``index`` ``(b,)`` (each ``size x size``) of ``H``."""
    rows = H[(index[:, None] * size + np.arange(size)).ravel()]
    position = np.zeros(H.shape[0] // size, dtype=np.int64)
    position[index] = np.arange(len(index))
    columns = position[rows.indices // size] * size + rows.indices % size
    return sp.csr_matrix((rows.data, columns, rows.indptr), shape=(len(index) * size,) * 2)


def elastic_average(
    examples: np.ndarray,
    weights: np.ndarray,
    *,
    topology: MeshTopology,
    init: np.ndarray | None = None,
    averaging: str = "asymmetric",
    material: ShellsMaterial = DEFAULT_MATERIAL,
    tolerance: float = 1e-8,
    max_iterations: int = 50,
) -> np.ndarray:
    """Weighted elastic average of shapes, (10) by default or (1) with ``averaging='symmetric'``.

    Parameters
    ----------
    examples : (J, n, 3) or (B, J, n, 3) float64 array
        Example shapes (a batch of B independent averages if 4-D).
    weights : (J,) or (B, J) float64 array
        Positive weights.
    topology : MeshTopology
    init : (n, 3) or (B, n, 3) float64 array, optional
        Initial guess; default the example of largest weight.
    averaging : {'asymmetric', 'symmetric'}

    Returns
    -------
    (n, 3) or (B, n, 3) float64 array
        The average shape(s), determined up to a rigid motion (the one nearest ``init``).
    """
    examples = np.asarray(examples, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    single = examples.ndim == 3
    if single:
        examples, weights = examples[None], weights[None]
        init = None if init is None else np.asarray(init)[None]
    if examples.ndim != 4 or examples.shape[-1] != 3 or weights.shape != examples.shape[:2]:
        raise ValueError(
            f"examples must be (J, n, 3) or (B, J, n, 3) with weights (J,) or (B, J); got {examples.shape}, "
            f"{weights.shape}"
        )
    if np.any(weights < 0) or np.any(weights.sum(1) <= 0):
        raise ValueError("weights must be non-negative with a positive sum")
    if averaging not in ("asymmetric", "symmetric"):
        raise ValueError(f"averaging must be 'asymmetric' or 'symmetric', not {averaging!r}")
    if init is None:
        init = examples[np.arange(len(examples)), weights.argmax(1)]
    solver = FullOrderSolver(topology, material=material, tolerance=tolerance, max_iterations=max_iterations)
    targets = combine_targets(rest_targets(examples, topology.elements, material), weights)
    symmetric = SymmetricTerms(examples, weights) if averaging == "symmetric" else None
    result = solver.minimize(targets, init, frames=np.arange(len(examples)), symmetric=symmetric)
    return result.states[0] if single else result.states
