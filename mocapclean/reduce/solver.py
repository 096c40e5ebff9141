r"""Reduced-order solver of the averaging problems of a flow step (Brandt et al. 2016, section 6).

Frame ``t`` lives in the affine space ``x = x_sigma + U q_U + e_t q_e`` (see
:mod:`mocapclean.reduce.subspace`); its state is ``q = (q_U, q_e)`` of ``r = d + 1`` coordinates
(``r = d`` without augmentation). The energy is evaluated on an *evaluation mesh*: the ghost mesh,
or the cubature elements of it, through the reduced-order core :mod:`mocapclean.reduce.kernel`:
the elements' edge vectors are affine in ``q`` (their Jacobians ``J_k``, ``(k, 3 q, d)``, and the
augmentation's per-frame column precomputed), so the reduced gradient and the Gauss-Newton
reduced Hessian come from the per-element feature gradients ``grad f`` by the edge vectors alone:

.. math::

    g = \sum_k 2 a_k (f_k - f^*_k) J_k^T \nabla f_k, \qquad
    H = \sum_k 2 a_k (J_k^T \nabla f_k)(J_k^T \nabla f_k)^T,

batched over all frames of a step: a ``(T, r, r)`` stack of small dense systems (for the problems
Gauss-Newton leaves, the hinges' term exact, see :meth:`ReducedSolver._derivatives`). The edge
vectors of all frames of a step are one matrix product, element-major (every coordinate a contiguous
``(k, B)`` array), ready for the per-element products with the Jacobians. The averaging problems of
a step are independent (each frame is averaged from the previous iterate), so Levenberg-Marquardt
runs on all frames at once, each with its own damping (see :meth:`ReducedSolver.minimize`); a
non-finite trial energy (a step into a degenerate triangle) counts as a rejected step.

``method='bfgs'`` is the paper's scheme: BFGS on the reduced gradient, warm-started with the
Hessian at the initial state. It needs no Hessian after the first iteration
but more iterations; see docs/method.md for the measured comparison.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mocapclean.energy import (
    DEFAULT_MATERIAL,
    KINDS,
    ElasticTargets,
    ElementSet,
    ShellsMaterial,
    rest_targets,
    targets_energy,
)
from mocapclean.energy.geometry import cross, dot
from mocapclean.energy.kinds import HINGES
from mocapclean.energy.shells import shells_rest_gradient
from mocapclean.errors import InputError
from mocapclean.reduce.kernel import KIND_GROUPS, VALUES, ElementVectors, angle_hessians, feature_gradients, features
from mocapclean.reduce.levenberg import levenberg_marquardt, rounding_level
from mocapclean.reduce.problem import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, AverageResult, SymmetricTerms

__all__ = ["ReducedSolver"]

#: Angle residual (radians) above which a hinge's second-order term enters the reduced Hessian.
_CURVATURE_RESIDUAL = 0.01
#: Iterations of Gauss-Newton before a problem's hinges take their exact second-order term.
GAUSS_NEWTON_ITERATIONS = 8
#: Share of its area on the reference shape below which a hinge's triangle meets the collapse barrier.
_COLLAPSE = 0.05
#: Hinges times frames per chunk of the hinge Hessians (about 10 MB of 9 x 9 blocks).
_HINGE_CHUNK = 1 << 14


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
    unit : float, optional
        Length that the states measure positions in (:func:`~mocapclean.reduce.problem.unit_length` of
        the reference makes the problems the same whatever the mesh's units); default the
        reference's own units.
    held : tuple of a (k,) int array and a (T, k, 3) float64 array, optional
        Vertices of no face and their positions in each frame: decoded frames keep them there
        (no energy sees them, while the basis would move them with the rest).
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
        tolerance: float = DEFAULT_TOLERANCE,
        max_iterations: int = DEFAULT_MAX_ITERATIONS,
        unit: float = 1.0,
        held: tuple[np.ndarray, np.ndarray] | None = None,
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
        self.unit = float(unit)
        self._held = held
        # Everything below is in the solver's unit; the basis and augmentation are unit vectors.
        reference = np.asarray(reference, dtype=np.float64) / self.unit
        self._reference = reference
        self._basis = basis
        self._augmentation = augmentation
        d = basis.shape[1]
        self.dim = d + (augmentation is not None)
        self._scale = float(np.linalg.norm(np.ptp(reference, axis=0)))
        U = basis.reshape(n, 3, d)[vertices]  # (m, 3, d)
        self._eval_basis = U.reshape(-1, d)
        self._eval_augmentation = None if augmentation is None else augmentation[:, vertices]
        # The elements' edge vectors and their Jacobians by the coordinates (the energy's only input).
        self._vectors = ElementVectors(elements, U, reference[vertices], self._eval_augmentation)
        # Squared double areas (k, 1) of the hinges' triangles below which the collapse barrier acts.
        corners = reference[vertices][elements.hinges].transpose(2, 1, 0)  # (3, 4, k)
        edges = (corners[:, j] - corners[:, 0] for j in (1, 2, 3))
        self._collapse_floor = [(_COLLAPSE**2 * dot(n, n))[:, None] for n in _hinge_normals(*edges)]
        # Components-first copies of the evaluation mesh's reference (3m,), basis (3m, d) and
        # augmentation (3m, T), rows (coordinate, vertex): positions of all frames are one product (3m, B).
        m = len(vertices)
        self._cf_reference = np.ascontiguousarray(reference[vertices].T).reshape(-1)
        self._cf_basis = np.ascontiguousarray(U.transpose(1, 0, 2)).reshape(3 * m, d)
        self._cf_augmentation = (
            None
            if augmentation is None
            else np.ascontiguousarray(self._eval_augmentation.transpose(2, 1, 0)).reshape(3 * m, -1)
        )

    # -- states -------------------------------------------------------------------------------

    def encode(self, points: np.ndarray) -> np.ndarray:
        """Reduced coordinates ``(T, r)``, in :attr:`unit`, of frames ``(T, n, 3)``.

        The orthogonal projection: exact for the curve's own frames.
        """
        points = np.ascontiguousarray(points, dtype=np.float64) / self.unit
        D = (points - self._reference).reshape(len(points), -1)
        q = D @ self._basis
        if self._augmentation is None:
            return q
        self._check_frames(len(points))
        e = self._augmentation.reshape(len(points), -1)
        return np.concatenate([q, np.einsum("ti,ti->t", D, e)[:, None]], axis=1)

    def decode(self, states: np.ndarray) -> np.ndarray:
        """Full-resolution frames ``(T, n, 3)``, in the mesh's units: one matrix product for the window."""
        states = np.asarray(states, dtype=np.float64)
        points = self._reference + (states[:, : self._basis.shape[1]] @ self._basis.T).reshape(len(states), -1, 3)
        if self._augmentation is not None:
            self._check_frames(len(states))
            points += states[:, -1, None, None] * self._augmentation
        points *= self.unit
        if self._held is not None:
            vertices, held = self._held
            if len(states) != len(held):
                raise InputError(f"{len(states)} states for a solver built for {len(held)} frames")
            points[:, vertices] = held
        return points

    def positions(self, states: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """Positions ``(T, m, 3)`` on the evaluation mesh, in :attr:`unit`.

        ``frames`` picks the augmentation rows (default all).
        """
        states = np.asarray(states, dtype=np.float64)
        if frames is None:
            if self._augmentation is not None:
                self._check_frames(len(states))
            frames = slice(None)
        return np.ascontiguousarray(self._components_first(states, frames).transpose(2, 1, 0))

    def _check_frames(self, count: int) -> None:
        if count != len(self._augmentation):
            raise InputError(f"{count} states for a solver built for {len(self._augmentation)} frames")

    def _components_first(self, states: np.ndarray, frames) -> np.ndarray:
        """Positions ``(3, m, B)`` on the evaluation mesh: one matrix product for all frames."""
        d = self._basis.shape[1]
        P = self._cf_basis @ states[:, :d].T
        P += self._cf_reference[:, None]
        if self._augmentation is not None:
            P += self._cf_augmentation[:, frames] * states[:, -1]
        return P.reshape(3, self.elements.n_vertices, len(states))

    def _edge_vectors(self, states: np.ndarray, frames) -> dict:
        """Per group (:data:`~mocapclean.reduce.kernel.GROUPS`), the elements' edge vectors ``(3, k, B)``."""
        return self._vectors.vectors(states, frames, by_element=True)

    # -- energy -------------------------------------------------------------------------------

    def _energy(self, states, frames, targets, symmetric):
        """Objective ``(B,)`` without the targets' constant (for the step tests)."""
        V = self._edge_vectors(states, _as_slice(frames))
        values = features(V, derivatives=False)
        energy = self._collapse_barrier(V, (values["n1"], values["n2"]), targets, None)[0]
        for kind in KINDS:
            if len(kind.index(self.elements)) == 0:
                continue
            residual = kind.residual(values[VALUES[kind.name]], kind.target(targets).T)
            energy += np.einsum("kb,kb->b", kind.stiffness(targets).T * residual, residual)
        if symmetric is not None:
            energy = energy + self._symmetric_energy(self.positions(states, frames), symmetric)
        return energy

    def _symmetric_energy(self, X, symmetric):
        own = rest_targets(X, self.elements, self.material)
        broadcast = ElasticTargets(
            *(None if v is None else v[:, None] for v in (getattr(own, f) for f in _TARGET_FIELDS))
        )
        return (symmetric.weights * targets_energy(symmetric.positions, self.elements, broadcast)).sum(axis=1)

    def _project(self, vertex_gradient, frames):
        """Reduced gradient ``(B, r)`` of a gradient ``(B, m, 3)`` on the evaluation mesh."""
        flat = vertex_gradient.reshape(len(vertex_gradient), -1)
        g = flat @ self._eval_basis
        if self._augmentation is None:
            return g
        aug = self._eval_augmentation[frames].reshape(len(frames), -1)
        return np.concatenate([g, np.einsum("bi,bi->b", flat, aug)[:, None]], axis=1)

    def _derivatives(self, states, frames, targets, symmetric, *, hessian: bool, exact_hinges: bool = True):
        """Objective ``(B,)`` (no constant), its rounding level ``(B,)``, reduced gradient ``(B, r)``
        and reduced Hessian ``(B, r, r)`` (or None) at ``states`` ``(B, r)`` of ``frames``.

        The Hessian is Gauss-Newton, with ``exact_hinges`` exact for the hinges: on noisy frames
        the angle residuals reach radians, where the dropped term ``r_k J^T (d2 theta_k) J``
        is as large as the Gauss-Newton one and Gauss-Newton may converge only linearly.
        """
        B, r = len(states), self.dim
        d = self._basis.shape[1]
        rows_of_frames = _as_slice(frames)
        V = self._edge_vectors(states, rows_of_frames)
        geometry = features(V)
        gradients = feature_gradients(V, geometry)
        energy = np.zeros(B)
        magnitude = np.zeros(B)
        total = sum(len(kind.index(self.elements)) for kind in KINDS)
        # Reduced feature gradients J^T grad f of all elements, (K, B, r), and their coefficients.
        G = np.empty((total, B, r))
        coefficient = np.empty((total, B))
        curvature = np.empty((total, B))
        start = 0
        strong = None
        for kind in KINDS:
            k = len(kind.index(self.elements))
            if k == 0:
                continue
            value = geometry[VALUES[kind.name]]  # (k, B)
            stiffness = kind.stiffness(targets).T
            residual = kind.residual(value, kind.target(targets).T)
            weighted = stiffness * residual
            energy += np.einsum("kb,kb->b", weighted, residual)
            magnitude += np.einsum("kb,kb->b", stiffness * value, value)
            # Gradients by the edge vectors, (k, B, 3q), rows (vector, coordinate).
            local = np.stack([g for name in KIND_GROUPS[kind.name] for g in gradients[name]], axis=-1)
            part = slice(start, start + k)
            # (k, B, 3q) @ (k, 3q, d): one small product per element, batched over frames.
            np.matmul(local, self._vectors.jacobians[kind.name], out=G[part, :, :d])
            if self._augmentation is not None:
                aug = self._vectors.augmentation_jacobians[kind.name][:, rows_of_frames]
                G[part, :, d] = np.einsum("kbc,kbc->kb", local, aug)
            coefficient[part] = 2.0 * weighted
            curvature[part] = 2.0 * stiffness
            if kind is HINGES and hessian and exact_hinges:
                strong = (residual, coefficient[part])
            start += k
        # Frame-major for the per-frame sums: g = sum_k c_k G_k, H = sum_k 2 a_k G_k G_k^T.
        G = np.ascontiguousarray(G.transpose(1, 0, 2))  # (B, K, r)
        grad = np.matmul(coefficient.T[:, None, :], G)[:, 0]
        H = None
        if hessian:
            H = np.matmul((G * curvature.T[..., None]).transpose(0, 2, 1), G)
            if strong is not None:
                H += self._hinge_curvature(V, frames, strong[1].T, strong[0].T)
        barrier, barrier_grad, barrier_hessian = self._collapse_barrier(
            V, (geometry["n1"], geometry["n2"]), targets, rows_of_frames, hessian=hessian
        )
        energy += barrier
        grad += barrier_grad
        if H is not None:
            H += barrier_hessian
        if symmetric is not None:
            X = self.positions(states, frames)
            energy += self._symmetric_energy(X, symmetric)
            rest_grad = shells_rest_gradient(X[:, None], symmetric.positions, self.elements, self.material)
            grad += self._project(np.einsum("bj,bjmc->bmc", symmetric.weights, rest_grad), frames)
            if hessian:
                # d1d1 E(y, y_j) ~ d2d2 E(y_j, y) where y ~ y_j (proof of Lemma 2): the symmetric
                # terms double the Hessian of the asymmetric ones, whose examples they share.
                H *= 2.0
        return energy, rounding_level(energy, magnitude), grad, H

    def _collapse_barrier(self, V, normals, targets, rows_of_frames, *, hessian: bool = False):
        r"""The barrier against collapsing a hinge's triangle, its reduced gradient and Gauss-Newton Hessian.

        A dihedral angle of a triangle collapsing to a line turns through any value under a tiny
        move, so an average can sink into one and stall there (the angle's Hessian grows as the
        inverse squared area). Per triangle of double area ``|n|`` below :data:`_COLLAPSE` of the
        reference's, ``|n_0|``, the barrier adds
        :math:`a_k \psi^2`, :math:`\psi = \log(|n|^2 / |n_0|^2)` (``a_k`` the hinge's
        stiffness): infinite at a collapse, zero with its gradient at the threshold, and never
        met by a well-shaped frame. Returns ``(B,)``, and with ``rows_of_frames`` ``(B, r)`` and
        ``(B, r, r)`` (None without ``hessian``); only the (triangle, frame) pairs below the
        threshold are evaluated. ``normals``: the hinges' two normals ``(3, k, B)`` (:func:`features`).
        """
        he, d2, d3 = V["hinge"], V["opposite2"], V["opposite3"]
        stiffness = HINGES.stiffness(targets).T  # (k, B)
        B = stiffness.shape[1]
        energy = np.zeros(B)
        r = self.dim
        grad = None if rows_of_frames is None else np.zeros((B, r))
        H = np.zeros((B, r, r)) if hessian and rows_of_frames is not None else None
        for side, normal in enumerate(normals):
            squared = dot(normal, normal)
            k, b = np.nonzero(squared < self._collapse_floor[side])
            if k.size == 0:
                continue
            with np.errstate(divide="ignore"):
                psi = np.log(squared[k, b] / self._collapse_floor[side][k, 0])
            a = stiffness[k, b]
            energy += np.bincount(b, weights=a * psi**2, minlength=B)
            if grad is None:
                continue
            n = normal[:, k, b]
            e, o2, o3 = he[:, k, b], d2[:, k, b], d3[:, k, b]
            # d|n|^2 by the hinge's three edge vectors: n1 = e x d2, n2 = d3 x e.
            zero = np.zeros_like(e)
            if side == 0:
                parts = (2.0 * np.stack(cross(o2, n)), 2.0 * np.stack(cross(n, e)), zero)
            else:
                parts = (2.0 * np.stack(cross(n, o3)), zero, 2.0 * np.stack(cross(e, n)))
            local = np.concatenate(parts).T / squared[k, b][:, None]  # d psi, (P, 9)
            G = np.empty((k.size, r))
            G[:, : self._basis.shape[1]] = np.einsum("pc,pcd->pd", local, self._vectors.jacobians["hinges"][k])
            if self._augmentation is not None:
                aug = self._vectors.augmentation_jacobians["hinges"][:, rows_of_frames][k, b]
                G[:, -1] = np.einsum("pc,pc->p", local, aug)
            np.add.at(grad, b, (2.0 * a * psi)[:, None] * G)
            if H is not None:
                np.add.at(H, b, (2.0 * a)[:, None, None] * G[:, :, None] * G[:, None, :])
        return energy, grad, H

    def _hinge_curvature(self, V, frames, coefficient, residual):
        """``sum_k c_k J_k^T (d2 theta_k) J_k`` ``(B, r, r)`` of the hinges, in chunks of frames (bounded memory).

        Only (frame, hinge) pairs whose angle residual exceeds :data:`_CURVATURE_RESIDUAL` take
        part: relative to the Gauss-Newton term the dropped one is of the order of the residual,
        so elsewhere it changes nothing but the cost (on smooth motion no hinge qualifies). The
        angle's Hessian is taken by the hinge's three edge vectors
        (:func:`~mocapclean.reduce.kernel.angle_hessians`, closed form, 9 x 9) and projected with
        their precomputed reduced Jacobians: per chunk one batched product by the Jacobians and one
        matrix product for the sum over hinges of all frames.

        Parameters
        ----------
        V : dict
            The edge vectors ``(3, k, B)`` (see :meth:`_edge_vectors`).
        frames : (B,) int array
        coefficient, residual : (B, k) float64 arrays
            ``c_k = 2 a_k (theta_k - theta^*_k)`` and the wrapped angle residual of every pair.
        """
        bent = np.abs(residual) > _CURVATURE_RESIDUAL  # (B, k) pairs of frame and hinge
        strong = np.flatnonzero(bent.any(axis=0))
        B, k, r = len(coefficient), strong.size, self.dim
        out = np.zeros((B, r, r))
        if k == 0:
            return out
        weight = np.where(bent[:, strong], coefficient[:, strong], 0.0).T  # (k, B), zero where not bent
        J = self._vectors.jacobians["hinges"][strong]  # (k, 9, d)
        d = J.shape[-1]
        stacked = J.reshape(9 * k, d)
        aug = None
        if self._augmentation is not None:
            aug = self._vectors.augmentation_jacobians["hinges"][strong][:, frames].transpose(0, 2, 1)  # (k, 9, B)
        vectors = [V[name][:, strong].transpose(1, 0, 2) for name in KIND_GROUPS["hinges"]]  # (k, 3, B)
        size = max(1, _HINGE_CHUNK // k)
        for start in range(0, B, size):
            part = slice(start, start + size)
            hess = angle_hessians(*(v[..., part] for v in vectors))  # (k, 9, 9, b)
            b = hess.shape[-1]
            hess *= weight[:, None, None, part]
            # Per hinge and slot (d, 9) @ (9, b), then for all frames at once (d, 9k) @ (9k, d b).
            HJ = np.matmul(J.transpose(0, 2, 1)[:, None], hess)  # (k, 9, d, b)
            out[part, :d, :d] = (stacked.T @ HJ.reshape(9 * k, d * b)).reshape(d, d, b).transpose(2, 0, 1)
            if aug is not None:
                a = aug[:, :, part]  # (k, 9, b)
                Ha = np.einsum("kijb,kjb->kib", hess, a)
                cross = (stacked.T @ Ha.reshape(9 * k, b)).T
                out[part, :d, d] = cross
                out[part, d, :d] = cross
                out[part, d, d] = np.einsum("kib,kib->b", Ha, a)
        # The exact Hessian is symmetric: what is not is rounding.
        out += out.transpose(0, 2, 1)
        out *= 0.5
        return out

    # -- minimization -------------------------------------------------------------------------

    def minimize(
        self,
        targets: ElasticTargets,
        init: np.ndarray,
        *,
        frames: np.ndarray | None = None,
        symmetric: SymmetricTerms | None = None,
    ) -> AverageResult:
        """:meth:`~mocapclean.reduce.problem.AveragingSolver.minimize` from reduced states ``init`` ``(B, r)``.

        Batched Levenberg-Marquardt (:func:`~mocapclean.reduce.levenberg.levenberg_marquardt`) on
        the model Hessian (Newton: :meth:`_derivatives`, Gauss-Newton for up to
        :data:`GAUSS_NEWTON_ITERATIONS`, then for the problems left the hinges' exact term from
        where they are, within ``max_iterations`` in all; BFGS: the model Hessian
        at the start, then BFGS updates), each frame's damped step one small dense solve of a batch
        (see :class:`_LocalModel`); a problem's iterations are those of both passes.
        """
        init = np.asarray(init, dtype=np.float64)
        r = self.dim
        if init.ndim != 2 or init.shape[1] != r:
            raise InputError(f"initial states must have shape (B, {r}), got {init.shape}")
        frames = np.arange(len(init)) if frames is None else np.asarray(frames, dtype=np.int64)

        def solve(batch: np.ndarray, start: np.ndarray, *, exact_hinges: bool, iterations: int):
            """Levenberg-Marquardt on the problems ``batch`` (rows of the arguments) from ``start``."""

            def derivatives(rows, states, *, hessian):
                rows = batch[rows]
                sym = None if symmetric is None else symmetric.take(rows)
                return self._derivatives(
                    states, frames[rows], targets.take(rows), sym, hessian=hessian, exact_hinges=exact_hinges
                )

            def energy(rows, states):
                rows = batch[rows]
                return self._energy(
                    states, frames[rows], targets.take(rows), None if symmetric is None else symmetric.take(rows)
                )

            return levenberg_marquardt(
                derivatives,
                energy,
                _LocalModel,
                start,
                tolerance=self.tolerance * self._scale,
                max_iterations=iterations,
                bfgs=self.method == "bfgs",
            )

        everything = np.arange(len(init))
        if self.method == "bfgs":
            return AverageResult(*solve(everything, init, exact_hinges=True, iterations=self.max_iterations))
        # Gauss-Newton first (no hinge Hessians to build, positive semi-definite models); the
        # problems it leaves go on from where it left them with the hinges' exact term, which
        # converges quadratically where large angle residuals make Gauss-Newton's rate linear.
        first = min(GAUSS_NEWTON_ITERATIONS, max(1, self.max_iterations // 2))
        states, converged, iterations = solve(everything, init, exact_hinges=False, iterations=first)
        left = np.flatnonzero(~converged)
        if left.size and self.max_iterations > first:
            states[left], converged[left], more = solve(
                left, states[left], exact_hinges=True, iterations=self.max_iterations - first
            )
            iterations[left] += more
        return AverageResult(states, converged, iterations)


_TARGET_FIELDS = tuple(field.name for field in dataclasses.fields(ElasticTargets))


def _hinge_normals(e, d2, d3):
    """A hinge's triangles' normals ``e x d_2`` and ``d_3 x e`` ``(3, ...)`` (as in
    :func:`~mocapclean.reduce.kernel.features`) from its edge and opposite-corner vectors ``(3, ...)``."""
    return np.stack(cross(e, d2)), np.stack(cross(d3, e))


def _as_slice(frames: np.ndarray):
    """``frames`` as a slice where they are a contiguous ascending run (a view of the per-frame
    arrays instead of a gather; the frames of a flow step usually are), else as they are."""
    if isinstance(frames, slice) or len(frames) == 0:
        return frames
    first, last = int(frames[0]), int(frames[-1])
    if last - first + 1 == len(frames) and np.all(np.diff(frames) == 1):
        return slice(first, last + 1)
    return frames


class _LocalModel:
    """The quadratic model ``g.d + d.H d / 2`` of a batch of frames, and its damped steps.

    ``floor`` is the least shift making ``H + mu I`` positive definite, with a floor for the
    directions with no curvature at all (rigid motions inside the subspace, a frame without
    augmentation); ``top`` the scale of the largest curvature, to which damping is relative.
    Gauss-Newton Hessians are positive semi-definite, so ``H + floor I`` is positive definite and
    a step is one batched solve (checked by a Cholesky factorization of the batch); otherwise (the
    exact hinge terms of noisy frames, BFGS) the batch is diagonalized once, ``H = V diag(l) V^T``,
    which makes the least shift exact and the steps for any shift free.
    """

    def __init__(self, H: np.ndarray, grad: np.ndarray):
        self.H, self.grad = H, grad
        tiny = np.finfo(float).tiny
        diagonal = np.diagonal(H, axis1=1, axis2=2)
        self.top = np.maximum(diagonal.max(axis=1), tiny)
        self.floor = 1e-10 * self.top + tiny
        self.spectral = False
        try:
            np.linalg.cholesky(H + self.floor[:, None, None] * np.eye(H.shape[-1]))
        except np.linalg.LinAlgError:
            self.spectral = True
            self.curvature, self.vectors = np.linalg.eigh(H)
            self.along = np.matmul(grad[:, None, :], self.vectors)[:, 0]  # V^T g
            self.top = np.maximum(self.curvature[:, -1], tiny)
            self.floor = np.maximum(-self.curvature[:, 0], 0.0) + 1e-10 * self.top + tiny

    def step(self, rows, shift: np.ndarray):
        """Steps ``-(H + shift I)^{-1} g`` ``(b, r)`` of frames ``rows`` and their model decreases ``(b,)``."""
        if self.spectral:
            curvature, along = self.curvature[rows], self.along[rows]
            coefficient = -along / (curvature + shift[:, None])
            predicted = -(along * coefficient + 0.5 * curvature * coefficient**2).sum(axis=1)
            return np.matmul(self.vectors[rows], coefficient[..., None])[..., 0], predicted
        H, grad = self.H[rows], self.grad[rows]
        d = np.linalg.solve(H + shift[:, None, None] * np.eye(H.shape[-1]), -grad[..., None])[..., 0]
        predicted = -(np.einsum("br,br->b", grad, d) + 0.5 * np.einsum("br,brs,bs->b", d, H, d))
        return d, predicted
