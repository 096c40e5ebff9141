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
reduced coordinates, per element
(:meth:`~mocapclean.geodesic.reduced.ReducedCurveSpace.jacobian`): exact off-diagonal blocks (they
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

Jacobians only precondition: on large meshes they are evaluated on a strided subset of at most
:data:`~mocapclean.geodesic.reduced.JACOBIAN_ELEMENTS` elements of each kind, weighted by the
stride, while energies and residuals use all elements of the evaluation mesh (the fine mesh, a
ghost mesh or cubature elements).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mocapclean.energy import (
    DEFAULT_MATERIAL,
    ElementSet,
    ShellsMaterial,
    combine_targets,
    rest_targets,
    shells_rest_gradient,
    targets_energy,
    targets_gradient,
    targets_hessian,
)
from mocapclean.linalg import block_tridiagonal_solve

__all__ = ["CurveEvaluation", "CurveSpace", "SolveResult", "solve_curves", "one_average"]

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


def one_average(T: int) -> bool:
    """Whether curves of ``T`` shapes have one interior shape (whose asymmetric residual is the
    gradient of its averaging energy)."""
    return T == 3


class CurveEvaluation(Protocol):
    """What :func:`solve_curves` needs of a space of curves ``(G, T, r)``.

    :class:`CurveSpace` (full order) and
    :class:`~mocapclean.geodesic.reduced.ReducedCurveSpace` (reduced coordinates) are the two;
    ``full_order`` picks the preconditioner: :meth:`CurveSpace.sparse_metrics` factorized, or the
    block-tridiagonal :meth:`~mocapclean.geodesic.reduced.ReducedCurveSpace.jacobian`.
    """

    full_order: bool

    def evaluate(self, states: np.ndarray, symmetric: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(merit, energy, residual)`` of curves ``(G, T, r)``: see :meth:`CurveSpace.evaluate`."""
        ...


class CurveSpace:
    """Shapes of curves as all their vertex coordinates (full order), evaluated on a mesh's elements.

    States are the ``3 n`` flattened coordinates; the reduced space is
    :class:`~mocapclean.geodesic.reduced.ReducedCurveSpace`.

    Parameters
    ----------
    elements : ElementSet
        Elements of the mesh.
    material : ShellsMaterial, optional
    """

    full_order = True

    def __init__(self, elements: ElementSet, *, material: ShellsMaterial = DEFAULT_MATERIAL):
        self.elements = elements
        self.material = material

    def positions(self, states: np.ndarray) -> np.ndarray:
        """Positions ``(..., n, 3)`` of states ``(..., 3n)``."""
        return states.reshape(states.shape[:-1] + (-1, 3))

    def evaluate(self, states: np.ndarray, symmetric: bool):
        """Merit and residual of curves ``(G, T, 3n)`` (ends included, fixed).

        Returns
        -------
        merit : (G,) float64 array
            The energy (4) (symmetric) or the squared residual norm (asymmetric); with one interior
            shape (``T = 3``) the asymmetric ``F`` is the gradient of that shape's averaging energy
            ``E(x_0, x_1) + E(x_2, x_1)``, the merit then.
        energy : (G,) float64 array
            The energy (4).
        residual : (G, T - 2, 3n) float64 array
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
            pair = np.stack([X[:, :-2], X[:, 2:]], axis=2)  # (G, T - 2, 2, n, 3)
            grad = grad + shells_rest_gradient(interior[:, :, None], pair, self.elements, self.material).sum(2)
        residual = grad.reshape(grad.shape[:-2] + (-1,))
        if symmetric:
            merit = energy
        elif one_average(T):
            merit = targets_energy(interior, self.elements, combined)[:, 0]
        else:
            merit = np.einsum("gir,gir->g", residual, residual)
        return merit, energy, residual

    def sparse_metrics(self, states: np.ndarray):
        """The block-diagonal sparse Gauss-Newton Hessians ``d2 d2 E(x_t, x_t)`` of states ``(T, 3n)``."""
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
    space: CurveEvaluation,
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
    space : CurveEvaluation
        :class:`CurveSpace` or :class:`~mocapclean.geodesic.reduced.ReducedCurveSpace`.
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
    if T <= 2:
        return SolveResult(states, np.ones(G, dtype=bool), 0, np.zeros(1), np.zeros(1), np.full(G, np.nan), np.zeros(G))
    if not symmetric and one_average(T):
        # One interior shape: its average, a minimization. Newton's steps backtracking on its
        # averaging energy converge where the accelerated iteration, which no merit guards,
        # wanders and stalls, and where |F|^2 as the merit has other minima.
        handover = 0.0
    rule = _Rule(symmetric, tolerance, max_iterations, definite, handover, memory)
    curves = _Curves.start(space, states, rule)
    # A curve that starts close to the solution (a fine level refined from a converged coarser
    # one) goes straight to the accelerated iteration: one matrix, where a globalized step and the
    # hand-over would build two.
    ratio = curves.ratio()
    close = ~curves.done & (ratio < _CLOSE * tolerance) if handover > 0.0 else np.zeros(G, dtype=bool)
    stuck = _descend(space, curves, rule, skip=close)
    todo = np.flatnonzero(~curves.done & ~stuck & (curves.count < max_iterations))
    if todo.size:
        _accelerate(space, curves, rule, todo)
    return curves.result()


@dataclass(frozen=True)
class _Rule:
    """The options of :func:`solve_curves` that both of its phases follow."""

    symmetric: bool
    tolerance: float
    max_iterations: int
    definite: bool
    handover: float
    memory: int


@dataclass(eq=False)
class _Curves:
    """The curves of :func:`solve_curves` as its two phases update them in place, per curve ``(G, ...)``.

    ``count`` holds each curve's iterations: every decision is a curve's own, so a curve's result
    does not depend on the other curves of the batch. The histories get one entry per iteration.
    """

    states: np.ndarray  # (G, T, r)
    merit: np.ndarray
    energy: np.ndarray
    residual: np.ndarray  # (G, T - 2, r)
    done: np.ndarray
    count: np.ndarray
    damping: np.ndarray
    dofs: int
    energy_history: list
    residual_history: list

    @classmethod
    def start(cls, space, states: np.ndarray, rule: _Rule) -> _Curves:
        G, T, r = states.shape
        dofs = r * max(T - 2, 1)
        merit, energy, residual = space.evaluate(states, rule.symmetric)
        ratio = _ratio(residual, dofs)
        # The guarded asymmetric iteration starts damped; the symmetric one, which descends (4), and
        # Newton's steps on the exact Jacobian (the last rescue) start undamped: damped, the symmetric
        # iteration can stall and go astray.
        damping = np.full(G, _DAMPING_START if rule.definite and not rule.symmetric else _DAMPING[0])
        return cls(
            states,
            merit,
            energy,
            residual,
            ratio < rule.tolerance,
            np.zeros(G, dtype=np.int64),
            damping,
            dofs,
            [energy.sum()],
            [ratio.max()],
        )

    def ratio(self) -> np.ndarray:
        """Each curve's ratio ``(G,)`` of its squared residual norm to its degrees of freedom."""
        return _ratio(self.residual, self.dofs)

    def record(self, ratio: np.ndarray) -> None:
        """One entry of both histories: the summed energy and the largest ``ratio``."""
        self.energy_history.append(self.energy.sum())
        self.residual_history.append(ratio.max())

    def result(self) -> SolveResult:
        return SolveResult(
            self.states,
            self.done,
            int(self.count.max()),
            np.asarray(self.energy_history),
            np.asarray(self.residual_history),
            self.energy,
            self.ratio(),
        )


def _ratio(residual: np.ndarray, dofs: int) -> np.ndarray:
    """Squared norms ``(G,)`` of residuals ``(G, T - 2, r)`` over the degrees of freedom."""
    return np.einsum("gir,gir->g", residual, residual) / dofs


def _accelerate(space, curves: _Curves, rule: _Rule, todo: np.ndarray) -> None:
    """Near the solution: Anderson-accelerated steps of a fixed preconditioner for curves ``todo``.

    The problem is nearly linear there: the Jacobian's approximation changes little, and a fixed
    one keeps the Anderson history consistent. A curve stops when it converges, when its best
    residual has not halved in ``_STALL`` iterations (not converged) or at ``max_iterations``; it
    gets a new matrix at its best state when its best residual has not dropped ``_REFRESH_GAIN``
    times in ``_REFRESH`` iterations.
    """
    states, residual, count, memory = curves.states, curves.residual, curves.count, rule.memory
    G, T, r = states.shape
    ratio = curves.ratio()
    matrices = [None] * G
    _refresh(matrices, space, states, todo, rule.symmetric, rule.definite, curves.damping)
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
        trial = states[active].copy()
        trial[:, 1:-1] = (x[active] + _anderson_step(dX[active], dF[active], f[active])).reshape(len(active), T - 2, r)
        renew = active[:0]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            _, e_t, r_t = space.evaluate(trial, rule.symmetric)
        ratio_t = _ratio(r_t, curves.dofs)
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
            _, e_t[bad], r_t[bad] = space.evaluate(trial[bad], rule.symmetric)
            ratio_t[bad] = _ratio(r_t[bad], curves.dofs)
        f_t = -solve(r_t, active).reshape(len(active), -1)
        x_t = trial[:, 1:-1].reshape(len(active), -1)
        dX[active, slot] = np.where(bad[:, None], 0.0, x_t - x[active])
        dF[active, slot] = np.where(bad[:, None], 0.0, f_t - f[active])
        slot = (slot + 1) % memory
        states[active], x[active], f[active] = trial, x_t, f_t
        curves.energy[active], residual[active], ratio[active] = e_t, r_t, ratio_t
        better = active[ratio_t < best_ratio[active]]
        best_x[better], best_ratio[better] = x[better], ratio[better]
        at_best[better] = False
        curves.done |= ratio < rule.tolerance
        count[active] += 1
        halved = best_ratio < 0.5 * mark
        mark[halved], last[halved] = best_ratio[halved], count[halved]
        stalled |= count - last >= _STALL
        stopped |= curves.done | stalled | (count >= rule.max_iterations)
        # A curve whose best residual has not dropped _REFRESH_GAIN times in _REFRESH iterations
        # has left the region where its matrix is good: a new one at its best state, and a new history.
        fast = best_ratio < _REFRESH_GAIN * since_ratio
        since_ratio[fast], since[fast] = best_ratio[fast], count[fast]
        slow = np.flatnonzero(~stopped & (count - since >= _REFRESH))
        slow = np.union1d(slow, renew[~stopped[renew]])
        if slow.size:
            states[slow, 1:-1] = best_x[slow].reshape(len(slow), T - 2, r)
            _, curves.energy[slow], residual[slow] = space.evaluate(states[slow], rule.symmetric)
            ratio[slow] = _ratio(residual[slow], curves.dofs)
            x[slow] = best_x[slow]
            _refresh(matrices, space, states, slow, rule.symmetric, rule.definite, curves.damping)
            at_best[slow] = True
            f[slow] = -solve(residual[slow], slow).reshape(len(slow), -1)
            dX[slow], dF[slow] = 0.0, 0.0
            since_ratio[slow], since[slow] = best_ratio[slow], count[slow]
        curves.record(ratio)


def _anderson_step(dX: np.ndarray, dF: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Anderson (type II) step ``(G, d)`` from the last steps ``dX`` and changes of the
    preconditioned residual ``dF`` ``(G, memory, d)`` and the current one ``f``: it mixes the last
    steps so as to minimize the linearized next residual, a GMRES-like acceleration of ``x <- x + f``."""
    normal = dF @ dF.transpose(0, 2, 1)
    normal += (1e-10 * np.einsum("gii->g", normal)[:, None, None] + np.finfo(float).tiny) * np.eye(dF.shape[1])
    gamma = np.linalg.solve(normal, (dF @ f[..., None]))[..., 0]
    return f - np.einsum("gm,gmd->gd", gamma, dX + dF)


def _descend(space, curves: _Curves, rule: _Rule, *, skip: np.ndarray) -> np.ndarray:
    """Globalization: Gauss-Newton steps with backtracking, until the local model is good.

    Far from the solution (an interpolated curve is shrunk and far from the geodesic) the
    accelerated iteration can wander; here each step of the approximate Jacobian, recomputed at
    every iterate, is cut back until the merit (``space.evaluate``) decreases: a
    potential whose gradient the residual is (a descent direction: the matrix is positive
    definite), or ``|F|^2`` for the asymmetric residual of more than one interior shape (a descent
    direction as far as the matrix approximates the Jacobian of ``F``). Updates ``curves`` in
    place; returns the curves that stalled here (their residual did not halve in ``_STALL``
    iterations). Curves in ``skip`` are left to the accelerated iteration.
    """
    searching = ~curves.done & ~skip & (curves.count < rule.max_iterations)
    start = curves.ratio()
    # Curves whose residual has not halved in _STALL iterations stop searching (the rescue's turn).
    mark, last, stuck = start.copy(), curves.count.copy(), np.zeros(len(start), dtype=bool)
    while searching.any():
        active = np.flatnonzero(searching)
        alpha, accepted = _line_search(space, curves, rule, active)
        curves.count[active] += 1
        # Levenberg-Marquardt: less damping after a full step, more after a cut one.
        damping = curves.damping[active]
        curves.damping[active] = np.clip(np.where(alpha == 1.0, damping / 2.0, damping * 3.0), *_DAMPING)
        ratio = curves.ratio()
        curves.done |= ratio < rule.tolerance
        # Full steps and a residual well below the level's first show the local model is good:
        # hand over to the accelerated iteration.
        near = (alpha == 1.0) & (ratio[active] < rule.handover * start[active])
        halved = active[ratio[active] < 0.5 * mark[active]]
        mark[halved], last[halved] = ratio[halved], curves.count[halved]
        searching[active[near | ~accepted]] = False
        if rule.handover > 0.0:
            # Stalled before the hand-over: at another minimum of |F|^2, where neither this nor
            # the accelerated iteration gets on (Newton's steps to the end, handover 0, go on).
            stuck |= searching & (curves.count - last >= _STALL)
        searching &= ~stuck
        searching &= ~curves.done & (curves.count < rule.max_iterations)
        curves.record(ratio)
    return stuck


def _line_search(space, curves: _Curves, rule: _Rule, active: np.ndarray):
    """One backtracked step of curves ``active``: their step lengths ``alpha`` and whether one was accepted.

    Accepted trials replace the curves' states, merits, energies and residuals.
    """
    qa, merit = curves.states[active], curves.merit[active]
    residual = curves.residual[active]
    # A new matrix every step: reusing one for a chord step after a full step costs more than
    # it saves, as the reused step gets cut back (docs/method.md).
    direction = _matrix(space, qa, rule.symmetric, rule.definite, curves.damping[active])(
        -residual, np.arange(len(active))
    )
    # The derivative of a potential along the direction, or of |F|^2 along a Newton step: -2 |F|^2.
    potential = rule.symmetric or one_average(qa.shape[1])
    slope = np.einsum("gir,gir->g", residual, direction) if potential else -2.0 * merit
    slack = 1e-12 * np.abs(merit)
    alpha = np.ones(len(active))
    accepted = np.zeros(len(active), dtype=bool)
    for _ in range(30):
        todo = np.flatnonzero(~accepted)
        if todo.size == 0:
            break
        trial = qa[todo].copy()
        trial[:, 1:-1] += alpha[todo, None, None] * direction[todo]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            m_t, e_t, r_t = space.evaluate(trial, rule.symmetric)
            ok = np.isfinite(m_t) & np.isfinite(r_t).all(axis=(1, 2))
            ok &= m_t <= merit[todo] + 1e-4 * alpha[todo] * np.minimum(slope[todo], 0.0) + slack[todo]
        take = active[todo[ok]]
        curves.states[take], curves.merit[take], curves.energy[take], curves.residual[take] = (
            trial[ok],
            m_t[ok],
            e_t[ok],
            r_t[ok],
        )
        accepted[todo[ok]] = True
        alpha[todo[~ok]] *= 0.5
    return alpha, accepted


def _shift(D: np.ndarray, damping: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt shift of diagonal blocks ``(G, J, r, r)``: relative, plus each curve's ``damping`` ``(G,)``
    times its mean diagonal entry, a floor for flat directions."""
    diagonal = np.einsum("...ii->...i", D)
    floor = damping[:, None, None] * diagonal.mean(axis=(-2, -1), keepdims=True)
    shift = 1e-8 * diagonal + floor + np.finfo(float).tiny
    return D + shift[..., :, None] * np.eye(D.shape[-1])


def _refresh(
    matrices: list,
    space: CurveEvaluation,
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


def _matrix(space, states: np.ndarray, symmetric: bool, definite: bool, damping: np.ndarray):
    """The preconditioner of the space: sparse at full order, block tridiagonal reduced (``damping`` per curve)."""
    if space.full_order:
        return _sparse_preconditioner(space, states, symmetric)
    return _preconditioner(space, states, symmetric, damping, definite=definite)


def _preconditioner(space, states: np.ndarray, symmetric: bool, damping: np.ndarray, definite: bool = True):
    """``solve(residual, curves)``: the inverse of the block-tridiagonal approximate Jacobian at
    ``states`` ``(G, T, r)``.

    The asymmetric residual's Jacobian ``J`` is the reduced space's ``jacobian``; the symmetric one's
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
