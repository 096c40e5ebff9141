r"""Elastic shape averaging at full order: Newton's method on the sparse Hessian.

The weighted elastic average of examples :math:`y_0, \dots, y_\mu` with weights :math:`w_j` is

.. math::

    A(w_0, y_0, \dots, w_\mu, y_\mu) = \operatorname{argmin}_y \sum_j w_j E(y_j, y)          \quad (10)

or, symmetrically, :math:`\operatorname{argmin}_y \sum_j w_j (E(y_j, y) + E(y, y_j))` (1)
(Brandt et al. 2016, sections 3 and 6). The asymmetric objective is one
:class:`~mocapclean.energy.ElasticTargets` energy (:func:`~mocapclean.energy.combine_targets`).

:class:`FullOrderSolver` minimizes a batch of such problems (all frames of a flow step) at once:
Newton steps on the block-diagonal sparse Hessian, a backtracking line search per problem that
treats non-finite energies (steps into inverted or collapsed triangles) as too long, and a small
Levenberg-Marquardt shift that removes the six rigid motions, along which the objective is flat
(the gradient has no rigid component, so the shift only makes the system definite). Far from the
minimum (noisy examples, large deformations) the exact Hessian is indefinite, so every element's
Hessian is clamped to its positive semi-definite part ("projected Newton"): the direction is always
one of descent and of sensible length, and near the minimum it is Newton's. For
the symmetric terms, whose unknown is the rest shape, the Hessian is approximated by that of the
asymmetric terms (they agree where the examples meet, see the proof of Lemma 2).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mocapclean.energy import (
    DEFAULT_MATERIAL,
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
from mocapclean.reduce.problem import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, AverageResult, SymmetricTerms

__all__ = ["FullOrderSolver", "elastic_average"]


class FullOrderSolver:
    """Batched Newton solver of averaging problems on the full mesh (the oracle of the reduced solver).

    Parameters
    ----------
    topology : MeshTopology
    material : ShellsMaterial, optional
    tolerance : float, optional
        A problem has converged when a full Newton step moves no vertex further than ``tolerance``
        times the bounding-box diagonal of its initial shape.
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
        if gradient:
            energy, grad = targets_gradient(Y, self.elements, targets, with_energy=True)
        else:
            energy, grad = targets_energy(Y, self.elements, targets), None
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
        """Minimize every problem of the batch from ``init`` ``(B, n, 3)``; see :class:`AveragingSolver`."""
        Y = np.array(init, dtype=np.float64)
        batch = Y.shape[0]
        scale = np.linalg.norm(Y.max(axis=1) - Y.min(axis=1), axis=-1)
        converged = np.zeros(batch, dtype=bool)
        stalled = np.zeros(batch, dtype=bool)
        iterations = np.zeros(batch, dtype=np.int64)
        hessian_factor = 2.0 if symmetric is not None else 1.0
        damping = np.full(batch, 1e-8)
        for _ in range(self.max_iterations):
            active = np.flatnonzero(~converged & ~stalled)
            if active.size == 0:
                break
            sub_targets = targets.take(active)
            sub_sym = (
                None if symmetric is None else SymmetricTerms(symmetric.positions[active], symmetric.weights[active])
            )
            Ya = Y[active]
            energy, grad = self._objective(Ya, sub_targets, sub_sym, gradient=True)
            step = self._newton_step(Ya, sub_targets, grad, hessian_factor, damping[active])
            # A step never moves a vertex by more than a tenth of the shape's size: beyond that the
            # quadratic model says nothing (noisy examples have nearly flat directions).
            longest = np.abs(step).max(axis=(1, 2))
            step *= np.minimum(1.0, 0.1 * scale[active] / np.maximum(longest, np.finfo(float).tiny))[:, None, None]
            slope = np.einsum("bnc,bnc->b", grad, step)
            alpha = np.ones(active.size)
            accepted = np.zeros(active.size, dtype=bool)
            for _ in range(40):
                trial = Ya + alpha[:, None, None] * step
                trial_energy, _ = self._objective(trial, sub_targets, sub_sym, gradient=False)
                ok = np.isfinite(trial_energy) & (
                    trial_energy <= energy + 1e-4 * alpha * slope + 1e-14 * np.abs(energy)
                )
                newly = ok & ~accepted
                Y[active[newly]] = trial[newly]
                accepted |= ok
                if accepted.all():
                    break
                alpha = np.where(accepted, alpha, 0.5 * alpha)
            iterations[active] += 1
            # Levenberg-Marquardt: more damping after a shortened step, less after a full one.
            damping[active] = np.clip(np.where(alpha < 1.0, damping[active] * 10.0, damping[active] * 0.1), 1e-10, 1e2)
            moved = np.abs(step).max(axis=(1, 2)) <= self.tolerance * scale[active]
            # A problem whose full Newton step is below tolerance has converged; one whose line search
            # failed cannot improve further and is left as not converged.
            converged[active] = moved & accepted | (np.abs(grad).max(axis=(1, 2)) == 0.0)
            stalled[active] = ~accepted & ~converged[active]
        return AverageResult(Y, converged, iterations)

    def _newton_step(self, Y, targets, grad, hessian_factor, damping):
        """Projected-Newton directions ``(B, n, 3)``: element Hessians clamped to be positive semi-definite,
        the diagonal shifted by ``damping`` ``(B,)`` times its mean."""
        batch = Y.shape[0]
        H = hessian_factor * targets_hessian(Y, self.elements, targets, projected=True)
        shift = damping * np.abs(H.diagonal()).reshape(batch, -1).mean(axis=1)
        H = H + sp.diags(np.repeat(shift, Y.shape[1] * 3))
        return spla.spsolve(H.tocsc(), -grad.reshape(-1)).reshape(Y.shape)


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
