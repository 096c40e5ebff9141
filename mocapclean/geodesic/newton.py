r"""The limit of the smoothing flow, computed directly: a curve-wide Gauss-Newton iteration.

The flow (2) converges to a discrete geodesic (Lemmas 1-2), but it behaves like a Jacobi
iteration: every step averages each shape from its neighbours' previous positions, so a curve of
``N`` shapes needs of the order of ``N^2`` steps to move its middle. Here all interior shapes of a
curve are unknowns of one nonlinear system, solved by Newton-type iterations whose Jacobian couples
neighbours; a handful of iterations per refinement level reach the flow's fixed point.

Unknowns are the reduced coordinates ``q_i`` (``r`` each) of the interior shapes
:math:`x_i = x_\sigma + U q_i` (or all ``3 n`` coordinates at full order). Two fixed-point
equations, one per averaging of the flow:

* symmetric (1): the gradient of the energy (4), :math:`g_i = U^T [\partial_1 E(x_i, x_{i-1}) +
  \partial_2 E(x_{i-1}, x_i) + \partial_1 E(x_i, x_{i+1}) + \partial_2 E(x_{i+1}, x_i)]`, the
  left-hand side of (3); its zeros are the minimizers of (4), so a backtracking line search on
  (4) safeguards each step;
* asymmetric (10): :math:`F_i = U^T [\partial_2 E(x_{i-1}, x_i) + \partial_2 E(x_{i+1}, x_i)]`,
  whose zeros are that flow's fixed points (not minimizers of anything); the line search
  backtracks on the merit :math:`|F|^2` (with one interior shape on its averaging energy, whose
  gradient ``F`` then is).

Jacobians. For the asymmetric residual ``F`` the block-tridiagonal Jacobian is computed in the
reduced coordinates, per element (:meth:`CurveSpace.jacobian`): exact off-diagonal blocks (they
pair feature gradients at neighbouring shapes, which differ by the curve's rotation, and include
the derivatives of the rest shape's stiffnesses) and diagonal blocks with the residual-weighted
feature curvatures where those blocks stay positive definite. Near the solution of a bending
block it agrees with finite differences to 2e-7. The Newton system is solved by
block elimination (block Thomas) on ``(N - 2)`` blocks of ``r x r``, batched over curves. For the
symmetric residual (the gradient of (4)) the Hessian is approximated by :math:`J + J^T`, ``J``
that Jacobian: the gradient adds :math:`\partial_1 E(x_i, x_j)` to :math:`\partial_2 E(x_j, x_i)`,
and the two agree to first order in :math:`x_i - x_j` (:math:`\partial_1 E(x, y) = -\partial_2
E(x, y)` to that order, and :math:`\partial_2\partial_2 E(x, x) = \partial_1\partial_1 E(x, x)`).
It converges in fewer iterations than a "second difference times metric" matrix, which misses
the rotation between neighbours (docs/method.md). A Levenberg-Marquardt shift of the
diagonal blocks, adapted per curve (less after a full step, more after a cut one), keeps the
steps out of the reduced space's flat directions. With one interior shape the asymmetric
residual is the gradient of that shape's averaging energy, which its line search then descends.
At full order that metric matrix (Gauss-Newton Hessians :math:`\partial_2\partial_2 E(x_s, x_s)`
of the segments, times second differences) is assembled sparse and factorized by LU.

Jacobians and metrics only precondition: on large meshes they are evaluated on a strided subset
of at most :data:`METRIC_ELEMENTS` elements of each kind, weighted by the stride, while energies
and residuals use all elements of the evaluation mesh (the fine mesh, a ghost mesh or cubature
elements).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from mocapclean.energy import (
    DEFAULT_MATERIAL,
    KINDS,
    ElementSet,
    ShellsMaterial,
    combine_targets,
    rest_targets,
    shells_rest_gradient,
    targets_energy,
    targets_gradient,
    targets_hessian,
)
from mocapclean.energy import geometry as geo
from mocapclean.energy.kinds import HINGES
from mocapclean.linalg import block_tridiagonal_solve

__all__ = ["CurveSpace", "SolveResult", "solve_curves", "METRIC_ELEMENTS"]

#: The accelerated iteration takes over once the residual ratio is below this fraction of the level's first.
HANDOVER = 1e-2

#: Accelerated iterations without halving a curve's best residual after which it stops, unconverged.
_STALL = 6

#: An accelerated iteration whose best residual has not dropped _REFRESH_GAIN times in _REFRESH
#: iterations builds a new matrix at its best state (before it would stall).
_REFRESH, _REFRESH_GAIN = 4, 1e-2

#: Levenberg-Marquardt damping of a curve's preconditioner, relative to its mean diagonal entry:
#: the first (of the guarded asymmetric iteration), and the range in which each descent step
#: adapts it (halved after a full step, tripled after a cut one): too little lets the iteration
#: chase the reduced space's flat directions, and no fixed amount suited every curve (docs/method.md).
_DAMPING_START, _DAMPING = 1e-5, (1e-10, 1e-2)

#: Curves whose first residual ratio is below this many times the tolerance skip the globalized phase.
_CLOSE = 1e4

#: Most elements of each kind on which the metric (the preconditioner) is evaluated.
METRIC_ELEMENTS = 1 << 14


def _one_average(T: int) -> bool:
    """Whether curves of ``T`` shapes have one interior shape (whose asymmetric residual is the
    gradient of its averaging energy)."""
    return T == 3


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


def _positive(values: np.ndarray) -> np.ndarray:
    """``values`` with non-positive entries (degenerate elements) replaced by inf, as divisors."""
    return np.where(values > 0.0, values, np.inf)


class CurveSpace:
    """Shapes of curves as reduced coordinates (or all coordinates), evaluated on a mesh's elements.

    Parameters
    ----------
    elements : ElementSet
        Elements of the evaluation mesh over ``m`` vertices (the fine mesh or a ghost mesh).
    vertices : (m,) int array
        Fine index of every evaluation vertex.
    reference : (n, 3) float64 array
        ``x_sigma`` on the fine mesh (unused at full order).
    basis : (3n, r) float64 array or None
        Orthonormal basis ``U``; None for full order (states are the ``3 n`` coordinates, and the
        evaluation mesh must be the fine mesh).
    material : ShellsMaterial, optional
    """

    def __init__(
        self,
        elements: ElementSet,
        vertices: np.ndarray,
        reference: np.ndarray,
        basis: np.ndarray | None,
        *,
        material: ShellsMaterial = DEFAULT_MATERIAL,
    ):
        self.elements = elements
        self.material = material
        self.full_order = basis is None
        n = reference.shape[0]
        vertices = np.asarray(vertices, dtype=np.int64)
        self.dim = 3 * n if basis is None else basis.shape[1]
        self.scale = float(np.linalg.norm(np.ptp(reference, axis=0)))
        if basis is None:
            return
        d = basis.shape[1]
        U = basis.reshape(n, 3, d)[vertices]  # (m, 3, d)
        self._reference = reference[vertices]
        self._basis = U.reshape(-1, d)
        self.metric_elements = _strided(elements, METRIC_ELEMENTS)
        # Element Jacobians of the metric elements by the reduced coordinates, (k, 3p, d).
        self._jacobian = {
            kind.name: U[kind.index(self.metric_elements)].reshape(len(kind.index(self.metric_elements)), -1, d)
            for kind in KINDS
        }

    def positions(self, states: np.ndarray) -> np.ndarray:
        """Evaluation-mesh positions ``(..., m, 3)`` of states ``(..., r)``."""
        if self.full_order:
            return states.reshape(states.shape[:-1] + (-1, 3))
        flat = states.reshape(-1, states.shape[-1])
        X = self._reference + (flat @ self._basis.T).reshape(len(flat), -1, 3)
        return X.reshape(states.shape[:-1] + X.shape[1:])

    def project(self, gradient: np.ndarray) -> np.ndarray:
        """Reduced gradient ``(..., r)`` of a vertex gradient ``(..., m, 3)``."""
        flat = gradient.reshape(gradient.shape[:-2] + (-1,))
        return flat if self.full_order else flat @ self._basis

    # -- residuals and merit --------------------------------------------------------------

    def evaluate(self, states: np.ndarray, symmetric: bool):
        """Merit and residual of curves ``(G, T, r)`` (ends included, fixed).

        Returns
        -------
        merit : (G,) float64 array
            The energy (4) (symmetric) or the squared residual norm (asymmetric); with one interior
            shape (``T = 3``) the asymmetric ``F`` is the gradient of that shape's averaging energy
            ``E(x_0, x_1) + E(x_2, x_1)``, the merit then.
        energy : (G,) float64 array
            The energy (4) on the evaluation mesh.
        residual : (G, T - 2, r) float64 array
            ``g`` (symmetric) or ``F`` (asymmetric) of the module docstring.
        """
        G, T = states.shape[:2]
        X = self.positions(states)
        own = rest_targets(X, self.elements, self.material)  # batch (G, T)
        before, after = own.take((slice(None), slice(None, -1))), own.take((slice(None), slice(1, None)))
        energy = (
            targets_energy(X[:, 1:], self.elements, before) + targets_energy(X[:, :-1], self.elements, after)
        ).sum(-1)
        # sum_j d2 E(x_j, x_i) over both neighbours j: one combined energy of x_i.
        neighbours = own.take((slice(None), np.stack([np.arange(T - 2), np.arange(2, T)], axis=1)))  # (G, T - 2, 2)
        combined = combine_targets(neighbours, np.ones((G, T - 2, 2)))
        interior = X[:, 1:-1]
        grad = targets_gradient(interior, self.elements, combined)
        if symmetric:
            pair = np.stack([X[:, :-2], X[:, 2:]], axis=2)  # (G, T - 2, 2, m, 3)
            grad = grad + shells_rest_gradient(interior[:, :, None], pair, self.elements, self.material).sum(2)
        residual = self.project(grad)
        if symmetric:
            merit = energy
        elif _one_average(T):
            merit = targets_energy(interior, self.elements, combined)[:, 0]
        else:
            merit = np.einsum("gir,gir->g", residual, residual)
        return merit, energy, residual

    # -- approximate Jacobian -------------------------------------------------------------

    def _reduced(self, local: np.ndarray, kind: str) -> np.ndarray:
        """Reduced gradients ``(B, k, r)`` of local element gradients ``(B, k, p, 3)`` of the metric elements."""
        B, k = local.shape[:2]
        return np.matmul(local.reshape(B, k, -1).transpose(1, 0, 2), self._jacobian[kind]).transpose(1, 0, 2)

    def jacobian(self, states: np.ndarray, *, curvature: bool = True, definite: bool = True):
        r"""Blocks of the Jacobian of the asymmetric residual ``F`` of curves ``(G, T, r)`` at their interior shapes.

        With :math:`E(\tilde x, x) = \sum_k a_k(\tilde x) (f_k(x) - f_k(\tilde x))^2` and ``g_k``
        the reduced feature gradients, :math:`F_i = \sum_{j = i \pm 1} \sum_k 2 a_k(x_j)
        (f_k(x_i) - f_k(x_j)) g_k(x_i)`, so

        * :math:`\partial F_i / \partial q_i = \sum_j \sum_k 2 a_k(x_j) [g_k(x_i) g_k(x_i)^T +
          (f_k(x_i) - f_k(x_j)) U^T \nabla^2 f_k(x_i) U]`. The curvature terms, weighted by the
          residuals of the features, nearly cancel between the two neighbours, but not along the
          rotations of single shapes, where the Gauss-Newton part is nearly singular (without them
          steps along those directions overshoot several times and the iteration stalls).
          By default they are kept only where a block stays positive definite with them;
          ``definite=False`` keeps them everywhere, ``curvature=False`` nowhere (positive
          semi-definite diagonal blocks);
        * :math:`\partial F_i / \partial q_j = \sum_k 2 g_k(x_i) [(f_k(x_i) - f_k(x_j)) \nabla a_k(x_j)
          - a_k(x_j) g_k(x_j)]^T` exactly (up to floored rest quantities, taken as constants).

        The neighbour blocks pair gradients at *different* shapes: along a large rotation of the
        curve they differ by the rotation, which the metric of one shape misses. On the metric
        elements (all of a small mesh's).

        Returns
        -------
        diagonal, lower, upper : (G, T - 2, r, r) float64 arrays
            :math:`\partial F_i / \partial q_i`, :math:`\partial F_i / \partial q_{i-1}` and
            :math:`\partial F_i / \partial q_{i+1}`.
        """
        G, T, r = states.shape
        X = self.positions(states.reshape(-1, r))
        elements = self.metric_elements
        targets = rest_targets(X, elements, self.material)
        i = (np.arange(G)[:, None] * T + np.arange(1, T - 1)).ravel()
        diagonal = np.zeros((len(i), r, r))
        lower, upper, bent = np.zeros_like(diagonal), np.zeros_like(diagonal), np.zeros_like(diagonal)
        for kind in KINDS:
            index = kind.index(elements)
            if len(index) == 0:
                continue
            value, local = kind.gradients(X, index)
            g = self._reduced(local, kind.name)  # (B, k, r)
            a = kind.stiffness(targets)
            if kind is HINGES:
                # a = 3 k w l^2 / S: by the hinge edge's length l and its triangles' area sum S.
                length, d_length = geo.edge_length_gradients(X, index[:, :2])
                a1, d_a1 = geo.triangle_area_gradients(X, index[:, [0, 1, 2]])
                a2, d_a2 = geo.triangle_area_gradients(X, index[:, [1, 0, 3]])
                rows = np.zeros(local.shape)
                rows[..., [0, 1], :] += 2.0 * d_length / _positive(length)[..., None, None]
                area_sum = _positive(a1 + a2)[..., None, None]
                rows[..., [0, 1, 2], :] -= d_a1 / area_sum
                rows[..., [1, 0, 3], :] -= d_a2 / area_sum
                da = a[..., None] * self._reduced(rows, kind.name)
            else:
                # a = k w / L (or / A): the feature is its own rest quantity.
                da = -(a / _positive(value))[..., None] * g
            twice = 2.0 * g[i]
            weight = 0.0
            for j, block in ((i - 1, lower), (i + 1, upper)):
                residual = kind.residual(value[i], value[j])
                diagonal += np.matmul((a[j][..., None] * twice).transpose(0, 2, 1), g[i])
                block += np.matmul(twice.transpose(0, 2, 1), residual[..., None] * da[j] - a[j][..., None] * g[j])
                weight = weight + 2.0 * a[j] * residual
            if curvature:
                # sum_k c_k J_k^T H_k J_k, one small product per element.
                J = self._jacobian[kind.name]
                HJ = np.matmul(kind.hessians(X[i], index) * weight[..., None, None], J)  # (b, k, 3p, r)
                bent = bent + np.matmul(np.swapaxes(J, 1, 2)[None], HJ).sum(axis=1)
        if curvature:
            # With `definite`, only where the blocks stay positive definite: an indefinite block
            # (far from the solution) steers the iteration toward other zeros of F.
            keep = np.linalg.eigvalsh(diagonal + bent)[:, 0] > 0.0 if definite else np.ones(len(bent), dtype=bool)
            diagonal = diagonal + np.where(keep[:, None, None], bent, 0.0)
        shape = (G, T - 2, r, r)
        return diagonal.reshape(shape), lower.reshape(shape), upper.reshape(shape)

    def sparse_metrics(self, states: np.ndarray):
        """Full order: the block-diagonal sparse Gauss-Newton Hessians ``d2 d2 E(x_t, x_t)`` of states ``(T, 3n)``."""
        X = self.positions(states)
        return targets_hessian(X, self.elements, rest_targets(X, self.elements, self.material), gauss_newton=True)


@dataclass(frozen=True)
class SolveResult:
    """Curves at the end of :func:`solve_curves`.

    Attributes
    ----------
    states : (G, T, r) float64 array
    converged : (G,) bool array
        Whether each curve met the stopping rule.
    iterations : int
        Iterations run (the most over the curves).
    energy_history : (s + 1,) float64 array
        Summed energy (4) of the curves on the evaluation mesh before the first iteration and after each.
    residual_history : (s + 1,) float64 array
        Largest ratio over the curves of the squared residual norm to the degrees of freedom.
    energy : (G,) float64 array
        Each curve's final energy (4) on the evaluation mesh (NaN for curves without interior shapes).
    ratio : (G,) float64 array
        Each curve's final ratio of the squared residual norm to the degrees of freedom.
    """

    states: np.ndarray
    converged: np.ndarray
    iterations: int
    energy_history: np.ndarray
    residual_history: np.ndarray
    energy: np.ndarray
    ratio: np.ndarray


def solve_curves(
    space: CurveSpace,
    states: np.ndarray,
    *,
    symmetric: bool,
    tolerance: float = 1e-8,
    max_iterations: int = 60,
    memory: int = 8,
    definite: bool = True,
    handover: float = HANDOVER,
) -> SolveResult:
    """Solve the fixed-point equations of the flow for curves ``(G, T, r)`` with fixed ends (module docstring).

    Parameters
    ----------
    space : CurveSpace
    states : (G, T, r) float64 array
        Initial curves; the first and last states of each stay as they are.
    symmetric : bool
        The symmetric averaging (1) (the gradient of (4)) or the asymmetric one (10).
    tolerance : float
        Stopping rule: the squared norm of the curve's residual (reduced, or full at full order)
        below ``tolerance`` times its degrees of freedom, ``r (T - 2)``: the coordinates of its
        interior shapes (the paper's rule, section 6).
    max_iterations : int
        Most iterations; curves not converged by then are reported in ``converged``.
    memory : int
        Steps kept by the Anderson acceleration.
    definite : bool
        Asymmetric residual: keep the curvature terms of a diagonal block of the Jacobian only
        where the block stays positive definite with them (far from the solution an indefinite
        block steers the iteration toward other zeros of ``|F|^2``); False: the Jacobian as it
        is (exact on :class:`~mocapclean.geodesic.reduced.ReducedCurveSpace`): Newton's
        direction, always a descent direction of ``|F|^2``, for curves that stalled.
    handover : float
        The accelerated iteration (the Jacobian fixed) takes over once a curve's residual ratio is
        below ``handover`` times its first; 0: Newton steps (a Jacobian each) to the end.

    Returns
    -------
    SolveResult
    """
    states = np.array(states, dtype=np.float64)
    G, T, r = states.shape
    dofs = r * max(T - 2, 1)
    if T <= 2:
        return SolveResult(states, np.ones(G, dtype=bool), 0, np.zeros(1), np.zeros(1), np.full(G, np.nan), np.zeros(G))
    if not symmetric and _one_average(T):
        # One interior shape: its average, a minimization. Newton's steps backtracking on its
        # averaging energy converge where the accelerated iteration, which no merit guards,
        # wanders and stalls, and where |F|^2 as the merit has other minima.
        handover = 0.0
    merit, energy, residual = space.evaluate(states, symmetric)
    ratio = np.einsum("gir,gir->g", residual, residual) / dofs
    done = ratio < tolerance
    energy_history, residual_history = [energy.sum()], [ratio.max()]
    # Iterations per curve: every decision below is a curve's own, so a curve's result does not
    # depend on the other curves of the batch.
    count = np.zeros(G, dtype=np.int64)
    # The guarded asymmetric iteration starts damped; the symmetric one, which descends (4), and
    # Newton's steps on the exact Jacobian (the last rescue) start undamped: damped, the symmetric
    # iteration can stall and go astray.
    damping = np.full(G, _DAMPING_START if definite and not symmetric else _DAMPING[0])
    # A curve that starts close to the solution (a fine level refined from a converged coarser
    # one) goes straight to the accelerated iteration: one matrix, where a globalized step and the
    # hand-over would build two.
    close = ~done & (ratio < _CLOSE * tolerance) if handover > 0.0 else np.zeros(G, dtype=bool)
    stuck = _descend(
        space,
        states,
        merit,
        energy,
        residual,
        done,
        count,
        damping,
        symmetric=symmetric,
        dofs=dofs,
        tolerance=tolerance,
        max_iterations=max_iterations,
        definite=definite,
        handover=handover,
        skip=close,
        energy_history=energy_history,
        residual_history=residual_history,
    )
    ratio = np.einsum("gir,gir->g", residual, residual) / dofs
    todo = np.flatnonzero(~done & ~stuck & (count < max_iterations))
    if todo.size == 0:
        return SolveResult(
            states, done, int(count.max()), np.asarray(energy_history), np.asarray(residual_history), energy, ratio
        )
    # Near the solution the problem is nearly linear: a fixed preconditioner (the Jacobian's
    # approximation changes little there, and a fixed one keeps the Anderson history consistent).
    matrices = [None] * G
    _refresh(matrices, space, states, todo, symmetric, definite, damping)
    solve = functools.partial(_apply, matrices)  # solve(residual, curves)
    x = states[:, 1:-1].reshape(G, -1)
    f = np.zeros_like(x)
    f[todo] = -solve(residual[todo], todo).reshape(todo.size, -1)
    best_x, best_ratio = x.copy(), ratio.copy()
    dX = np.zeros((G, memory, x.shape[1]))
    dF = np.zeros_like(dX)
    # Curves whose best residual has not halved in _STALL iterations stop (not converged).
    mark, last, stalled = best_ratio.copy(), count.copy(), np.zeros(G, dtype=bool)
    since, since_ratio = count.copy(), best_ratio.copy()
    stopped = np.ones(G, dtype=bool)
    stopped[todo] = False
    at_best = np.ones(G, dtype=bool)  # the curve's matrix was built at its best state
    slot = 0  # every curve here starts its history now
    while not stopped.all():
        active = np.flatnonzero(~stopped)
        # Anderson (type II) over the preconditioned residual: the step mixes the last steps so as
        # to minimize the linearized next residual, a GMRES-like acceleration of x <- x + f.
        A = dF[active]
        normal = A @ A.transpose(0, 2, 1)
        normal += (1e-10 * np.einsum("gii->g", normal)[:, None, None] + np.finfo(float).tiny) * np.eye(memory)
        gamma = np.linalg.solve(normal, (A @ f[active][..., None]))[..., 0]
        step = f[active] - np.einsum("gm,gmd->gd", gamma, dX[active] + A)
        trial = states[active].copy()
        trial[:, 1:-1] = (x[active] + step).reshape(len(active), T - 2, r)
        renew = active[:0]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            _, e_t, r_t = space.evaluate(trial, symmetric)
        ratio_t = np.einsum("gir,gir->g", r_t, r_t) / dofs
        # A step into a degenerate shape or far uphill restarts the history from the best curve.
        bad = ~np.isfinite(ratio_t) | (ratio_t > 1e2 * best_ratio[active])
        if bad.any():
            back = active[bad]
            # A plain step (no history) from the best curve repeats the same trial: with a matrix
            # built there the curve has stalled; with an older one it gets a new matrix now.
            plain = back[~dX[back].any(axis=(1, 2))]
            stalled[plain[at_best[plain]]] = True
            renew = plain[~at_best[plain]]
            dX[back], dF[back] = 0.0, 0.0
            trial[bad, 1:-1] = best_x[back].reshape(len(back), T - 2, r)
            _, e_t[bad], r_t[bad] = space.evaluate(trial[bad], symmetric)
            ratio_t[bad] = np.einsum("gir,gir->g", r_t[bad], r_t[bad]) / dofs
        f_t = -solve(r_t, active).reshape(len(active), -1)
        x_t = trial[:, 1:-1].reshape(len(active), -1)
        dX[active, slot] = np.where(bad[:, None], 0.0, x_t - x[active])
        dF[active, slot] = np.where(bad[:, None], 0.0, f_t - f[active])
        slot = (slot + 1) % memory
        states[active], x[active], f[active] = trial, x_t, f_t
        energy[active], residual[active], ratio[active] = e_t, r_t, ratio_t
        better = active[ratio_t < best_ratio[active]]
        best_x[better], best_ratio[better] = x[better], ratio[better]
        at_best[better] = False
        done |= ratio < tolerance
        count[active] += 1
        halved = best_ratio < 0.5 * mark
        mark[halved], last[halved] = best_ratio[halved], count[halved]
        stalled |= count - last >= _STALL
        stopped |= done | stalled | (count >= max_iterations)
        # A curve whose best residual has not dropped _REFRESH_GAIN times in _REFRESH iterations
        # has left the region where its matrix is good: a new one at its best state, and a new history.
        fast = best_ratio < _REFRESH_GAIN * since_ratio
        since_ratio[fast], since[fast] = best_ratio[fast], count[fast]
        slow = np.flatnonzero(~stopped & (count - since >= _REFRESH))
        slow = np.union1d(slow, renew[~stopped[renew]])
        if slow.size:
            states[slow, 1:-1] = best_x[slow].reshape(len(slow), T - 2, r)
            _, energy[slow], residual[slow] = space.evaluate(states[slow], symmetric)
            ratio[slow] = np.einsum("gir,gir->g", residual[slow], residual[slow]) / dofs
            x[slow] = best_x[slow]
            _refresh(matrices, space, states, slow, symmetric, definite, damping)
            at_best[slow] = True
            f[slow] = -solve(residual[slow], slow).reshape(len(slow), -1)
            dX[slow], dF[slow] = 0.0, 0.0
            since_ratio[slow], since[slow] = best_ratio[slow], count[slow]
        energy_history.append(energy.sum())
        residual_history.append(ratio.max())
    return SolveResult(
        states, done, int(count.max()), np.asarray(energy_history), np.asarray(residual_history), energy, ratio
    )


def _descend(
    space,
    states,
    merit,
    energy,
    residual,
    done,
    count,
    damping,
    *,
    symmetric,
    dofs,
    tolerance,
    max_iterations,
    definite,
    handover,
    skip,
    energy_history,
    residual_history,
) -> np.ndarray:
    """Globalization: Gauss-Newton steps with backtracking, until the local model is good.

    Far from the solution (an interpolated curve is shrunk and far from the geodesic) the
    accelerated iteration can wander; here each step of the approximate Jacobian, recomputed at
    every iterate, is cut back until the merit (:meth:`CurveSpace.evaluate`) decreases: a
    potential whose gradient the residual is (a descent direction: the matrix is positive
    definite), or ``|F|^2`` for the asymmetric residual of more than one interior shape (a descent
    direction as far as the matrix approximates the Jacobian of ``F``). Updates ``states``,
    ``merit``, ``energy``, ``residual``, ``done`` and the iteration counts ``count`` in place;
    returns the curves that stalled here (their residual did not halve in ``_STALL`` iterations).
    Curves in ``skip`` are left to the accelerated iteration.
    """
    potential = symmetric or _one_average(states.shape[1])
    searching = ~done & ~skip & (count < max_iterations)
    start = np.einsum("gir,gir->g", residual, residual) / dofs
    # Curves whose residual has not halved in _STALL iterations stop searching (the rescue's turn).
    mark, last, stuck = start.copy(), count.copy(), np.zeros(len(states), dtype=bool)
    while searching.any():
        active = np.flatnonzero(searching)
        qa = states[active]
        # A new matrix every step: reusing one for a chord step after a full step costs more than
        # it saves, as the reused step gets cut back (docs/method.md).
        direction = _matrix(space, qa, symmetric, definite, damping[active])(-residual[active], np.arange(len(active)))
        # The derivative of a potential along the direction, or of |F|^2 along a Newton step: -2 |F|^2.
        slope = np.einsum("gir,gir->g", residual[active], direction) if potential else -2.0 * merit[active]
        slack = 1e-12 * np.abs(merit[active])
        alpha = np.ones(len(active))
        accepted = np.zeros(len(active), dtype=bool)
        for _ in range(30):
            todo = np.flatnonzero(~accepted)
            if todo.size == 0:
                break
            trial = qa[todo].copy()
            trial[:, 1:-1] += alpha[todo, None, None] * direction[todo]
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                m_t, e_t, r_t = space.evaluate(trial, symmetric)
                ok = np.isfinite(m_t) & np.isfinite(r_t).all(axis=(1, 2))
                ok &= m_t <= merit[active[todo]] + 1e-4 * alpha[todo] * np.minimum(slope[todo], 0.0) + slack[todo]
            take = active[todo[ok]]
            states[take], merit[take], energy[take], residual[take] = trial[ok], m_t[ok], e_t[ok], r_t[ok]
            accepted[todo[ok]] = True
            alpha[todo[~ok]] *= 0.5
        count[active] += 1
        # Levenberg-Marquardt: less damping after a full step, more after a cut one.
        damping[active] = np.clip(np.where(alpha == 1.0, damping[active] / 2.0, damping[active] * 3.0), *_DAMPING)
        ratio = np.einsum("gir,gir->g", residual, residual) / dofs
        done |= ratio < tolerance
        # Full steps and a residual well below the level's first show the local model is good:
        # hand over to the accelerated iteration.
        near = (alpha == 1.0) & (ratio[active] < handover * start[active])
        halved = active[ratio[active] < 0.5 * mark[active]]
        mark[halved], last[halved] = ratio[halved], count[halved]
        searching[active[near | ~accepted]] = False
        if handover > 0.0:
            # Stalled before the hand-over: at another minimum of |F|^2, where neither this nor
            # the accelerated iteration gets on (Newton's steps to the end, handover 0, go on).
            stuck |= searching & (count - last >= _STALL)
        searching &= ~stuck
        searching &= ~done & (count < max_iterations)
        energy_history.append(energy.sum())
        residual_history.append(ratio.max())
    return stuck


def _shift(D: np.ndarray, damping: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt shift of diagonal blocks ``(G, J, r, r)``: relative, plus each curve's ``damping`` ``(G,)``
    times its mean diagonal entry, a floor for flat directions."""
    diagonal = np.einsum("...ii->...i", D)
    floor = damping[:, None, None] * diagonal.mean(axis=(-2, -1), keepdims=True)
    shift = 1e-8 * diagonal + floor + np.finfo(float).tiny
    return D + shift[..., :, None] * np.eye(D.shape[-1])


def _refresh(
    matrices: list,
    space: CurveSpace,
    states: np.ndarray,
    curves: np.ndarray,
    symmetric: bool,
    definite: bool,
    damping: np.ndarray,
):
    """Each curve of ``curves`` gets its entry ``(solve, index)`` in ``matrices``: one matrix built at
    their ``states``."""
    solve = _matrix(space, states[curves], symmetric, definite, damping[curves])
    for k, c in enumerate(curves):
        matrices[c] = (solve, k)


def _apply(matrices: list, residual: np.ndarray, curves) -> np.ndarray:
    """Each curve's matrix of ``matrices`` applied to its residual, one solve per matrix for all of its curves."""
    out = np.empty_like(residual)
    groups = {}
    for j, c in enumerate(curves):
        solve, k = matrices[c]
        _, js, ks = groups.setdefault(id(solve), (solve, [], []))
        js.append(j)
        ks.append(k)
    for solve, js, ks in groups.values():
        out[js] = solve(residual[js], np.array(ks))
    return out


def _matrix(space: CurveSpace, states: np.ndarray, symmetric: bool, definite: bool, damping: np.ndarray):
    """The preconditioner of the space: sparse at full order, block tridiagonal reduced (``damping`` per curve)."""
    if space.full_order:
        return _sparse_preconditioner(space, states, symmetric)
    return _preconditioner(space, states, symmetric, damping, definite=definite)


def _preconditioner(space: CurveSpace, states: np.ndarray, symmetric: bool, damping: np.ndarray, definite: bool = True):
    """``solve(residual, curves)``: the inverse of the block-tridiagonal approximate Jacobian at
    ``states`` ``(G, T, r)``.

    The asymmetric residual's Jacobian ``J`` is :meth:`CurveSpace.jacobian`; the symmetric one's
    (the Hessian of (4)) is approximated by ``J + J^T`` (module docstring).
    """
    diagonal, lower, upper = space.jacobian(states, definite=definite)
    if symmetric:
        diagonal = _shift(diagonal + np.swapaxes(diagonal, -1, -2), damping)
        coupling = upper[:, :-1] + np.swapaxes(lower[:, 1:], -1, -2)
        return lambda residual, curves: block_tridiagonal_solve(diagonal[curves], coupling[curves], residual)
    diagonal = _shift(diagonal, damping)
    return lambda residual, curves: block_tridiagonal_solve(
        diagonal[curves], upper[curves, :-1], residual, lower=lower[curves, 1:]
    )


def _sparse_preconditioner(space: CurveSpace, states: np.ndarray, symmetric: bool):
    """Full order: the same matrix at ``states`` ``(G, T, 3n)``, assembled sparse and factorized per curve."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    G, T, dof = states.shape
    difference = sp.diags([-np.ones(T - 1), np.ones(T - 1)], [0, 1], shape=(T - 1, T), format="csr")[:, 1:-1]
    step = sp.kron(difference, sp.identity(dof, format="csr"), format="csr")
    factors = []
    for g in range(G):
        M = space.sparse_metrics(states[g])
        K2 = (M[: dof * (T - 1), : dof * (T - 1)] + M[dof:, dof:]).tocsr()
        H = (step.T @ K2 @ step) * (1.0 if symmetric else 0.5)
        diagonal = H.diagonal()
        H = H + sp.diags(1e-8 * diagonal + 1e-10 * diagonal.max() + np.finfo(float).tiny)
        factors.append(
            spla.splu(H.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        )

    def solve(residual, curves):
        return np.stack([factors[g].solve(res.ravel()).reshape(T - 2, dof) for g, res in zip(curves, residual)])

    return solve
