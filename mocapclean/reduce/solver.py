r"""Reduced-order solver of the averaging problems of a flow step (Brandt et al. 2016, section 6).

Frame ``t`` lives in the affine space ``x = x_sigma + U q_U + e_t q_e`` (see
:mod:`mocapclean.reduce.subspace`); its state is ``q = (q_U, q_e)`` of ``r = d + 1`` coordinates
(``r = d`` without augmentation). The energy is evaluated on an *evaluation mesh*: the ghost mesh,
or the cubature elements of it, with the basis restricted to its vertices. Per element, the
Jacobian of the element's vertex coordinates by ``q_U`` is precomputed (``(k, 3p, d)``), so the
reduced gradient and the Gauss-Newton reduced Hessian come from the per-element feature gradients
``grad f`` alone:

.. math::

    g = \sum_k 2 a_k (f_k - f^*_k) J_k^T \nabla f_k, \qquad
    H = \sum_k 2 a_k (J_k^T \nabla f_k)(J_k^T \nabla f_k)^T,

batched over all frames of a step: a ``(T, r, r)`` stack of small dense systems. The averaging
problems of a step are independent (each frame is averaged from the previous iterate), so Newton
runs on all frames at once, with a per-frame backtracking line search that treats a non-finite
energy (a step into a degenerate triangle) as too long, and a Levenberg-Marquardt shift for the
directions along which the reduced energy is flat (rigid motions inside the subspace, frames with
no augmentation vector).

``method='bfgs'`` is the paper's scheme: BFGS on the reduced gradient, warm-started with the
inverse Gauss-Newton Hessian at the initial state. It needs no Hessian after the first iteration
but more iterations; see the README for the measured comparison.
"""

from __future__ import annotations

import numpy as np

from mocapclean.energy import DEFAULT_MATERIAL, ElasticTargets, ElementSet, ShellsMaterial, rest_targets, targets_energy
from mocapclean.energy import geometry as geo
from mocapclean.energy.shells import shells_rest_gradient
from mocapclean.errors import InputError
from mocapclean.flow.solver import AverageResult, SymmetricTerms

__all__ = ["ReducedSolver"]

_KINDS = ("edges", "faces", "hinges")
_FEATURES = {
    "edges": (geo.edge_length_gradients, "length"),
    "faces": (geo.triangle_area_gradients, "area"),
    "hinges": (geo.dihedral_angle_gradients, "bend"),
}



class ReducedSolver:
    """Batched Newton (or BFGS) in reduced coordinates for the frames of one curve (window).

    Parameters
    ----------
    elements : ElementSet
        Elements of the evaluation mesh (ghost or cubature), over ``m`` vertices, with weights.
    vertices : (m,) int array
        Fine index of every evaluation vertex.
    reference : (n, 3) float64 array
        ``x_sigma`` on the fine mesh.
    basis : (3n, d) float64 array
        Orthonormal shared basis ``U``.
    augmentation : (T, n, 3) float64 array or None
        Per-frame vectors ``e_t`` (orthonormal to ``U``; zero rows allowed), or None for the shared
        basis alone.
    material : ShellsMaterial, optional
    method : {'newton', 'bfgs'}
    tolerance : float
        A frame has converged when its step moves the fine mesh by less than ``tolerance`` times the
        bounding-box diagonal of the reference (the basis is orthonormal, so ``|dx| = |dq|``).
    max_iterations : int
    """

    def __init__(
        self,
        elements: ElementSet,
        vertices: np.ndarray,
        reference: np.ndarray,
        basis: np.ndarray,
        augmentation: np.ndarray | None,
        *,
        material: ShellsMaterial = DEFAULT_MATERIAL,
        method: str = "newton",
        tolerance: float = 1e-7,
        max_iterations: int = 30,
    ):
        if method not in ("newton", "bfgs"):
            raise InputError(f"method must be 'newton' or 'bfgs', not {method!r}")
        vertices = np.asarray(vertices, dtype=np.int64)
        if len(vertices) != elements.n_vertices:
            raise InputError(f"{len(vertices)} evaluation vertices for elements over {elements.n_vertices} vertices")
        n = reference.shape[0]
        if basis.shape[0] != 3 * n:
            raise InputError(f"basis of {basis.shape[0]} rows for a mesh of {n} vertices")
        self.elements = elements
        self.material = material
        self.method = method
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.vertices = vertices
        self._reference = reference
        self._basis = basis
        self._augmentation = augmentation
        d = basis.shape[1]
        self.dim = d + (augmentation is not None)
        self._scale = float(np.linalg.norm(np.ptp(reference, axis=0)))
        U = basis.reshape(n, 3, d)[vertices]  # (m, 3, d)
        self._eval_reference = reference[vertices]
        self._eval_basis = U.reshape(-1, d)
        self._eval_augmentation = None if augmentation is None else augmentation[:, vertices]
        # Element Jacobians by the shared coordinates, (k, 3p, d), and by the augmentation, (T, k, 3p).
        self._jacobian = {kind: U[getattr(elements, kind)].reshape(len(getattr(elements, kind)), -1, d) for kind in _KINDS}
        self._aug_jacobian = {
            kind: None
            if augmentation is None
            else self._eval_augmentation[:, getattr(elements, kind)].reshape(len(augmentation), len(getattr(elements, kind)), -1)
            for kind in _KINDS
        }

    # -- states -------------------------------------------------------------------------------

    def encode(self, points: np.ndarray) -> np.ndarray:
        """Reduced coordinates ``(T, r)`` of frames ``(T, n, 3)`` (orthogonal projection; exact for the curve's frames)."""
        points = np.asarray(points, dtype=np.float64)
        D = (points - self._reference).reshape(len(points), -1)
        q = D @ self._basis
        if self._augmentation is None:
            return q
        self._check_frames(len(points))
        e = self._augmentation.reshape(len(points), -1)
        return np.concatenate([q, np.einsum("ti,ti->t", D, e)[:, None]], axis=1)

    def decode(self, states: np.ndarray) -> np.ndarray:
        """Full-resolution frames ``(T, n, 3)``: one matrix product for the window."""
        states = np.asarray(states, dtype=np.float64)
        points = self._reference + (states[:, : self._basis.shape[1]] @ self._basis.T).reshape(len(states), -1, 3)
        if self._augmentation is not None:
            self._check_frames(len(states))
            points += states[:, -1, None, None] * self._augmentation
        return points

    def positions(self, states: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """Positions ``(T, m, 3)`` on the evaluation mesh; ``frames`` picks the augmentation rows (default all)."""
        states = np.asarray(states, dtype=np.float64)
        d = self._basis.shape[1]
        X = self._eval_reference + (states[:, :d] @ self._eval_basis.T).reshape(len(states), -1, 3)
        if self._augmentation is not None:
            aug = self._eval_augmentation if frames is None else self._eval_augmentation[frames]
            if frames is None:
                self._check_frames(len(states))
            X += states[:, -1, None, None] * aug
        return X

    def _check_frames(self, count: int) -> None:
        if count != len(self._augmentation):
            raise InputError(f"{count} states for a solver built for {len(self._augmentation)} frames")

    # -- energy -------------------------------------------------------------------------------

    def _energy(self, X, targets, symmetric):
        """Objective ``(B,)`` without the targets' constant (for line searches)."""
        energy = targets_energy(X, self.elements, targets, constant=False)
        if symmetric is not None:
            energy = energy + self._symmetric_energy(X, symmetric)
        return energy

    def _symmetric_energy(self, X, symmetric):
        own = rest_targets(X, self.elements, self.material)
        broadcast = ElasticTargets(*(None if v is None else v[:, None] for v in (getattr(own, f) for f in _TARGET_FIELDS)))
        return (symmetric.weights * targets_energy(symmetric.positions, self.elements, broadcast)).sum(axis=1)

    def _project(self, vertex_gradient, frames):
        """Reduced gradient ``(B, r)`` of a gradient ``(B, m, 3)`` on the evaluation mesh."""
        flat = vertex_gradient.reshape(len(vertex_gradient), -1)
        g = flat @ self._eval_basis
        if self._augmentation is None:
            return g
        aug = self._eval_augmentation[frames].reshape(len(frames), -1)
        return np.concatenate([g, np.einsum("bi,bi->b", flat, aug)[:, None]], axis=1)

    def _derivatives(self, X, targets, symmetric, frames, *, hessian: bool):
        """Objective ``(B,)`` (no constant), reduced gradient ``(B, r)`` and Gauss-Newton Hessian ``(B, r, r)``."""
        B, r = len(X), self.dim
        energy = np.zeros(B)
        grad = np.zeros((B, r))
        H = np.zeros((B, r, r)) if hessian else None
        for kind in _KINDS:
            index = getattr(self.elements, kind)
            if len(index) == 0:
                continue
            features, name = _FEATURES[kind]
            value, local = features(X, index)
            stiffness = getattr(targets, f"{name}_stiffness")
            residual = value - getattr(targets, f"{name}_target")
            energy += (stiffness * residual**2).sum(axis=-1)
            local = local.reshape(B, len(index), -1)  # (B, k, 3p)
            # (k, B, 3p) @ (k, 3p, d): one small product per element, batched over frames.
            G = np.matmul(local.transpose(1, 0, 2), self._jacobian[kind]).transpose(1, 0, 2)  # (B, k, d)
            if self._augmentation is not None:
                aug = np.einsum("bkc,bkc->bk", local, self._aug_jacobian[kind][frames])
                G = np.concatenate([G, aug[..., None]], axis=-1)
            grad += np.einsum("bk,bkr->br", 2.0 * stiffness * residual, G)
            if hessian:
                H += np.einsum("bkr,bks->brs", (2.0 * stiffness)[..., None] * G, G, optimize=True)
        if symmetric is not None:
            energy += self._symmetric_energy(X, symmetric)
            rest_grad = shells_rest_gradient(X[:, None], symmetric.positions, self.elements, self.material)
            grad += self._project(np.einsum("bj,bjmc->bmc", symmetric.weights, rest_grad), frames)
            if hessian:
                # d1d1 E(y, y_j) ~ d2d2 E(y_j, y) where y ~ y_j (proof of Lemma 2): the symmetric
                # terms double the Hessian of the asymmetric ones, whose examples they share.
                H *= 2.0
        return energy, grad, H

    # -- minimization -------------------------------------------------------------------------

    def minimize(
        self,
        targets: ElasticTargets,
        init: np.ndarray,
        *,
        frames: np.ndarray | None = None,
        symmetric: SymmetricTerms | None = None,
    ) -> AverageResult:
        """Minimize the energy ``targets[b]`` (+ symmetric terms) of frame ``frames[b]`` from ``init[b]``.

        Parameters
        ----------
        targets : ElasticTargets
            Batch shape ``(B,)``, on :attr:`elements`.
        init : (B, r) float64 array
        frames : (B,) int array, optional
            Frames of the solver's curve being solved (default all, ``B = T``).
        symmetric : SymmetricTerms, optional
            Examples ``(B, J, m, 3)`` on the evaluation mesh and weights ``(B, J)``.

        Returns
        -------
        AverageResult
        """
        q = np.array(init, dtype=np.float64)
        B = len(q)
        if q.shape != (B, self.dim):
            raise InputError(f"initial states must have shape (B, {self.dim}), got {q.shape}")
        if frames is None:
            frames = np.arange(B)
        frames = np.asarray(frames, dtype=np.int64)
        converged = np.zeros(B, dtype=bool)
        stalled = np.zeros(B, dtype=bool)
        iterations = np.zeros(B, dtype=np.int64)
        inverse = None  # BFGS inverse Hessians (B, r, r)
        previous_grad = np.zeros((B, self.dim))
        step_taken = np.zeros((B, self.dim))
        for _ in range(self.max_iterations):
            active = np.flatnonzero(~converged & ~stalled)
            if active.size == 0:
                break
            sub_targets = targets.take(active)
            sub_sym = None if symmetric is None else SymmetricTerms(symmetric.positions[active], symmetric.weights[active])
            sub_frames = frames[active]
            qa = q[active]
            X = self.positions(qa, sub_frames)
            newton = self.method == "newton" or inverse is None
            energy, grad, H = self._derivatives(X, sub_targets, sub_sym, sub_frames, hessian=newton)
            if newton:
                damped = _damped(H)
                if self.method == "bfgs":
                    inverse = np.zeros((B, self.dim, self.dim))
                    inverse[active] = np.linalg.inv(damped)
                    direction = -np.einsum("brs,bs->br", inverse[active], grad)
                else:
                    direction = -np.linalg.solve(damped, grad[..., None])[..., 0]
            else:
                s, y = step_taken[active], grad - previous_grad[active]
                inverse[active] = _bfgs_update(inverse[active], s, y)
                direction = -np.einsum("brs,bs->br", inverse[active], grad)
            slope = np.einsum("br,br->b", grad, direction)
            # A direction that is no descent (BFGS after a bad update) restarts from steepest descent.
            bad = ~(slope < 0)
            if bad.any() and self.method == "bfgs":
                direction[bad] = -grad[bad] * (np.linalg.norm(direction[bad], axis=1) / np.maximum(np.linalg.norm(grad[bad], axis=1), np.finfo(float).tiny))[:, None]
                slope = np.einsum("br,br->b", grad, direction)
            # A step below tolerance has converged; its energy change is lost in rounding (the
            # energy's rounding error is ~ eps * sqrt(E * stiffness), far above eps * E), so it is
            # taken without a line search.
            small = np.linalg.norm(direction, axis=1) <= self.tolerance * self._scale
            small |= ~np.any(grad != 0.0, axis=1)
            q[active[small]] = qa[small] + direction[small]
            alpha = np.ones(active.size)
            accepted = small.copy()
            for _ in range(40):
                todo = np.flatnonzero(~accepted)
                if todo.size == 0:
                    break
                trial = qa[todo] + alpha[todo, None] * direction[todo]
                with np.errstate(invalid="ignore", over="ignore"):
                    sym = None if sub_sym is None else SymmetricTerms(sub_sym.positions[todo], sub_sym.weights[todo])
                    trial_energy = self._energy(self.positions(trial, sub_frames[todo]), sub_targets.take(todo), sym)
                    ok = np.isfinite(trial_energy) & (trial_energy <= energy[todo] + 1e-4 * alpha[todo] * slope[todo])
                q[active[todo[ok]]] = trial[ok]
                accepted[todo[ok]] = True
                alpha[todo[~ok]] *= 0.5
            iterations[active] += 1
            step_taken[active] = np.where(accepted[:, None], alpha[:, None] * direction, 0.0)
            previous_grad[active] = grad
            converged[active] = small
            stalled[active] = ~accepted
        return AverageResult(q, converged, iterations)


_TARGET_FIELDS = (
    "length_stiffness",
    "length_target",
    "area_stiffness",
    "area_target",
    "bend_stiffness",
    "bend_target",
    "constant",
    "floored",
)


def _damped(H: np.ndarray) -> np.ndarray:
    """Levenberg-Marquardt shift of Hessians ``(B, r, r)``.

    A relative shift of the diagonal, plus an absolute floor for directions with no curvature at
    all (a frame without augmentation vector, rigid motions inside the subspace).
    """
    diagonal = np.einsum("bii->bi", H)
    shift = 1e-8 * diagonal + 1e-12 * diagonal.max(axis=1, keepdims=True) + np.finfo(float).tiny
    return H + shift[:, :, None] * np.eye(H.shape[-1])


def _bfgs_update(inverse: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """BFGS update of inverse Hessians ``(B, r, r)``; skipped where the curvature ``s.y`` is not positive."""
    sy = np.einsum("br,br->b", s, y)
    ok = sy > 1e-12 * np.linalg.norm(s, axis=1) * np.linalg.norm(y, axis=1)
    rho = np.where(ok, 1.0 / np.where(ok, sy, 1.0), 0.0)
    Hy = np.einsum("brs,bs->br", inverse, y)
    yHy = np.einsum("br,br->b", y, Hy)
    update = (
        ((1.0 + rho * yHy) * rho)[:, None, None] * s[:, :, None] * s[:, None, :]
        - rho[:, None, None] * (Hy[:, :, None] * s[:, None, :] + s[:, :, None] * Hy[:, None, :])
    )
    return inverse + update
