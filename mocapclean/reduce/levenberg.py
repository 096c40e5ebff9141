r"""Batched Levenberg-Marquardt: one driver for the averaging solvers of all orders.

The averaging problems of a flow step are independent, one per frame, so the driver runs on
all of them at once, each with its own damping. A solver supplies its objective, its derivatives
and its *local model*: the quadratic :math:`g \cdot d + d \cdot H d / 2` of each frame with the
damped step solve (small dense systems for the reduced solver, one sparse block-diagonal system
for the full-order one). Per iteration and frame the step solves :math:`(H + \mu I) d = -g`, with
:math:`\mu` at least the model's ``floor`` (the shift making ``H + floor I`` positive definite)
plus the damping times the model's ``top`` (the scale of its largest curvature). A trial is
accepted when the energy falls by a fraction of the model's prediction; the damping follows
Nielsen's rule (down on good agreement, doubling factors on rejection). A frame has converged
when its Newton step (``mu = floor``) is below the tolerance or its predicted decrease is below
the objective's rounding level (the iterate is optimal to working precision); a frame whose
trials all fail, or that runs out of iterations, is reported as not converged; a non-finite
trial energy (a step into a degenerate triangle) counts as a rejected step.

``bfgs=True`` is the paper's scheme: after the first iteration the model Hessians (dense,
``(B, r, r)``) are BFGS updates instead of the solver's, which then needs no Hessian.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["levenberg_marquardt", "rounding_level"]

#: Trial steps per iteration before a frame is reported as stalled.
TRIALS = 40
#: Initial (and least after a rejection) damping, relative to the largest curvature.
DAMPING_START = 1e-6
#: Largest damping (and growth factor): beyond it a step moves a frame by rounding only.
DAMPING_MAX = 1e16


def rounding_level(energy: np.ndarray, magnitude: np.ndarray) -> np.ndarray:
    """How well an objective ``sum_k a_k (f_k - f*_k)^2`` ``(B,)`` is known in floating point.

    Every feature carries a relative rounding error ~eps, so the objective is known to about
    ``eps * sum 2 a |r| |f| <= 2 eps sqrt(E * sum a f^2)`` (Cauchy-Schwarz); ``magnitude`` is
    ``sum a f^2`` ``(B,)``, and a factor covers the several operations behind each feature.
    """
    return 64.0 * np.finfo(float).eps * (np.sqrt(energy * magnitude) + np.abs(energy))


def levenberg_marquardt(
    derivatives: Callable,
    energy: Callable,
    local_model: Callable,
    init: np.ndarray,
    *,
    tolerance: float | np.ndarray,
    max_iterations: int,
    damping: float = DAMPING_START,
    bfgs: bool = False,
):
    """Minimize a batch of independent problems from their states ``init`` ``(B, ...)``.

    Parameters
    ----------
    derivatives : callable
        ``derivatives(rows, states, hessian=bool)`` of the problems ``rows`` ``(b,)`` int at
        ``states`` ``(b, ...)``: the objective ``(b,)`` (without constants, whose cancellation
        would hide the differences the trials compare), its :func:`rounding_level` ``(b,)``, the
        gradient ``(b, ...)`` and the Hessian (None when ``hessian`` is False).
    energy : callable
        ``energy(rows, states)``: the objective ``(b,)`` of trial states (same constant left out).
    local_model : callable
        ``local_model(hessian, gradient)``: an object with arrays ``floor`` and ``top`` ``(b,)``
        and ``step(rows, shift)``, which returns the steps ``-(H + shift I)^{-1} g`` ``(b', ...)``
        of the model's rows ``rows`` (a slice or an int array) for shifts ``(b',)`` and their
        model decreases ``(b',)``.
    init : (B, ...) float64 array
    tolerance : float or (B,) float64 array
        Length (2-norm over a state) of a Newton step below which a problem has converged.
    max_iterations : int
    damping : float
        Initial (and least after a rejection) damping, relative to the model's ``top``.
    bfgs : bool
        BFGS updates of dense Hessians ``(b, r, r)`` after the first iteration.

    Returns
    -------
    states : (B, ...) float64 array
    converged : (B,) bool array
    iterations : (B,) int64 array
    """
    q = np.array(init, dtype=np.float64)
    B = len(q)
    tolerance = np.broadcast_to(np.asarray(tolerance, dtype=np.float64), (B,))
    converged = np.zeros(B, dtype=bool)
    stalled = np.zeros(B, dtype=bool)
    iterations = np.zeros(B, dtype=np.int64)
    level = np.full(B, damping)  # each frame's damping
    growth = np.full(B, 2.0)
    if bfgs:
        model = np.zeros((B, q[0].size, q[0].size))
        previous_grad, step_taken = np.zeros_like(q), np.zeros_like(q)
    for iteration in range(max_iterations):
        active = np.flatnonzero(~converged & ~stalled)
        if active.size == 0:
            break
        qa = q[active]
        exact = not bfgs or iteration == 0
        value, rounding, grad, H = derivatives(active, qa, hessian=exact)
        if bfgs:
            model[active] = (
                H if exact else _bfgs_update(model[active], step_taken[active], grad - previous_grad[active])
            )
            H = model[active]
            previous_grad[active] = grad
        local = local_model(H, grad)
        # The damped step is no longer and predicts no more decrease than the Newton step (both
        # fall with the shift), so only frames whose damped step passes a test need the Newton step.
        first, first_predicted = local.step(slice(None), local.floor + level[active] * local.top)
        done = ~np.any(grad.reshape(len(grad), -1) != 0.0, axis=1)
        candidates = np.flatnonzero(~done & ((_lengths(first) <= tolerance[active]) | (first_predicted <= rounding)))
        if candidates.size:
            newton, predicted = local.step(candidates, local.floor[candidates])
            short = _lengths(newton) <= tolerance[active[candidates]]
            q[active[candidates[short]]] = qa[candidates[short]] + newton[short]
            done[candidates] = short | (predicted <= rounding[candidates])
        accepted = done.copy()
        for trial_number in range(TRIALS):
            todo = np.flatnonzero(~accepted)
            if todo.size == 0:
                break
            rows = active[todo]
            if trial_number == 0:
                step, predicted = first[todo], first_predicted[todo]
            else:
                step, predicted = local.step(todo, local.floor[todo] + level[rows] * local.top[todo])
            trial = qa[todo] + step
            with np.errstate(invalid="ignore", over="ignore"):
                decrease = value[todo] - energy(rows, trial)
                ratio = decrease / np.maximum(predicted, np.finfo(float).tiny)
            # Where the model predicts a change below the rounding level, any step that does not
            # raise the energy beyond it is as good as the model can tell.
            ok = np.isfinite(decrease) & (
                (ratio > 1e-4) | ((predicted <= 8.0 * rounding[todo]) & (decrease >= -rounding[todo]))
            )
            good, bad = rows[ok], rows[~ok]
            q[good] = trial[ok]
            if bfgs:
                step_taken[good] = step[ok]
            # A step accepted for being below the rounding level agrees with the model as far as
            # can be told: counted as full agreement, so that the damping comes down instead of
            # growing without bound on steps that no longer move the frame.
            agreement = np.where(ratio[ok] > 1e-4, np.minimum(ratio[ok], 1.0), 1.0)
            level[good] *= np.maximum(1.0 / 3.0, 1.0 - (2.0 * agreement - 1.0) ** 3)
            growth[good] = 2.0
            level[bad] = np.minimum(np.maximum(level[bad], damping) * growth[bad], DAMPING_MAX)
            growth[bad] = np.minimum(2.0 * growth[bad], DAMPING_MAX)
            accepted[todo[ok]] = True
        iterations[active] += 1
        converged[active] = done
        stalled[active] = ~accepted
    return q, converged, iterations


def _lengths(steps: np.ndarray) -> np.ndarray:
    """2-norms ``(b,)`` of steps ``(b, ...)``."""
    return np.linalg.norm(steps.reshape(len(steps), -1), axis=1)


def _bfgs_update(hessian: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """BFGS update of Hessians ``(B, r, r)``; skipped where the curvature ``s.y`` is not positive."""
    sy = np.einsum("br,br->b", s, y)
    Hs = np.matmul(hessian, s[..., None])[..., 0]
    sHs = np.einsum("br,br->b", s, Hs)
    ok = (sy > 1e-12 * np.linalg.norm(s, axis=1) * np.linalg.norm(y, axis=1)) & (sHs > 0)
    a = np.where(ok, 1.0 / np.where(ok, sy, 1.0), 0.0)
    b = np.where(ok, 1.0 / np.where(ok, sHs, 1.0), 0.0)
    return (
        hessian + a[:, None, None] * y[:, :, None] * y[:, None, :] - b[:, None, None] * Hs[:, :, None] * Hs[:, None, :]
    )
