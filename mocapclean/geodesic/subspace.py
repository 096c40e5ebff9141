r"""The reduced space of a geodesic between two shapes (von Tycowicz et al. 2015, as Brandt et al. 2016 use it).

Every shape of the geodesic from :math:`x_0` to :math:`x_1` varies in the affine space
:math:`x_0 + \operatorname{span}(U)`, with the orthonormal (Euclidean) columns of ``U`` built from

1. the affine span of the two shapes: :math:`v_0 = x_1 - x_0`, so both ends are exact;
2. the rotational part of the motion: with :math:`\omega` the rotation vector of the best
   (mass-weighted) rigid fit of :math:`x_1` to :math:`x_0`, the infinitesimal rotations
   :math:`\omega \times (x_0 - c_0)` and :math:`\omega \times (x_1 - c_1)` about the centroids.
   With :math:`v_0` they span every intermediate rotation about that axis (:math:`R_\varphi y = y +
   \sin\varphi\, K y + (1 - \cos\varphi) K^2 y` and :math:`K^2 y` is in the span of :math:`v_0, Ky`),
   so a rigid motion between the poses is reachable at zero energy; the chord alone shrinks the shape;
3. the two linearized deformations, the derivatives at its ends of the elastic interpolation of
   the two shapes (von Tycowicz et al. 2015), with the averaging that the geodesic uses. For (10),
   :math:`y(t) = \operatorname{argmin}_y (1 - t) E(x_0, y) + t E(x_1, y)`; differentiating
   :math:`(1 - t)\, \partial_2 E(x_0, y) + t\, \partial_2 E(x_1, y) = 0` at :math:`t = 0` gives
   :math:`H_0 y'(0) = -\partial_2 E(x_1, x_0)`, so :math:`H_0 v_1 = \partial_2 E(x_1, x_0)` (the force at
   :math:`x_0` of the material at rest in :math:`x_1`) and :math:`H_1 v_2 = \partial_2 E(x_0, x_1)`, with
   :math:`H_a = \partial_2\partial_2 E(x_a, x_a)` the Hessian at the rest shape. For (1), whose
   objective also holds :math:`E(y, x_j)`, the right-hand side gains the force on the rest shape,
   :math:`H_0 v_1 = \partial_2 E(x_1, x_0) + \partial_1 E(x_0, x_1)` (the Hessian doubles:
   :math:`\partial_1\partial_1 E(x, x) = \partial_2\partial_2 E(x, x)`). These are the directions in which
   the curve leaves its ends, bending included (the accuracy this buys: docs/method.md). The
   force of the deformation to the other shape answered linearly, :math:`H_0^{-1}
   \partial_2 E(x_0, x_1)`, misses the bending;
4. Krylov vectors :math:`(H_a^{-1} M)^k v_{1,2}`, alternating between the two chains, until the basis
   has ``size`` columns. :math:`M` is the lumped (barycentric) mass matrix of the rest shape.
   :math:`H^{-1} M` is the inverse iteration of the generalized eigenproblem :math:`H u = \lambda M u`:
   it adds smooth, low-energy directions, unlike :math:`M^{-1} H`, which amplifies the stiffest ones.
   Its iterates turn toward the lowest modes, so they stop adding columns; the chains then go on
   from their newest orthonormal columns (an Arnoldi-like continuation).

The six rigid modes of the rest shape span the null space of :math:`H_a`: every right-hand side is
made Euclidean-orthogonal to them (so the regularized system is consistent) and every solution
mass-orthogonal to them. Columns are orthonormalized (two Gram-Schmidt passes) in the Euclidean
inner product that :class:`~mocapclean.reduce.solver.ReducedSolver` assumes; dependent ones are
dropped. The cost is two sparse factorizations and ``size`` back-substitutions, linear in the
mesh size in practice.
"""

from __future__ import annotations

import numpy as np

from mocapclean.energy import (
    DEFAULT_MATERIAL,
    MeshTopology,
    ShellsMaterial,
    rest_targets,
    shells_gradient,
    shells_rest_gradient,
    targets_hessian,
)
from mocapclean.energy import geometry as geo
from mocapclean.errors import InputError
from mocapclean.linalg import rigid_fit
from mocapclean.parallel import thread_map
from mocapclean.reduce.subspace import Subspace

__all__ = ["geodesic_subspace", "rotation_vector"]

#: Columns whose residual after orthogonalization is below this fraction of their norm are dropped.
_DEPENDENT = 1e-8


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis times angle of a rotation matrix ``(3, 3)``."""
    angle = np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        # Angle 0 (no rotation) or pi (axis from the symmetric part, sign irrelevant).
        if angle < 0.5:
            return np.zeros(3)
        w, v = np.linalg.eigh(R + np.eye(3))
        return angle * v[:, -1]
    return angle * axis / norm


def _rigid_modes(X: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """Mass-orthonormal rigid modes ``(3n, 6)`` of shape ``X`` ``(n, 3)``: translations and rotations."""
    n = len(X)
    y = X - (masses @ X) / masses.sum()
    modes = np.zeros((n, 3, 6))
    modes[:, :, :3] = np.eye(3)
    for k, e in enumerate(np.eye(3)):
        modes[:, :, 3 + k] = np.cross(e, y)
    modes = modes.reshape(3 * n, 6)
    m = np.repeat(masses, 3)
    # M-orthonormalize through the Cholesky factor of the 6x6 Gram matrix.
    L = np.linalg.cholesky(modes.T @ (m[:, None] * modes))
    return np.linalg.solve(L, modes.T).T


class _RestOperator:
    """Solves ``H v = M u`` at one rest shape, on the complement of its rigid modes."""

    def __init__(self, hessian, X: np.ndarray, masses: np.ndarray):
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        self.mass = np.repeat(masses, 3)
        self.modes = _rigid_modes(X, masses)  # M-orthonormal
        # Euclidean-orthonormal copy of the same span, to project right-hand sides.
        self.euclid, _ = np.linalg.qr(self.modes)
        shift = 1e-8 * hessian.diagonal().mean()
        # The matrix is symmetric positive definite after the shift: no pivoting, symmetric ordering.
        self.factor = spla.splu(
            (hessian + shift * sp.identity(hessian.shape[0], format="csr")).tocsc(),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )

    def solve(self, force: np.ndarray) -> np.ndarray:
        """``H^{-1} f`` ``(3n,)`` for a force ``f``, without rigid components."""
        force = force - self.euclid @ (self.euclid.T @ force)
        v = self.factor.solve(force)
        return v - self.modes @ (self.modes.T @ (self.mass * v))


def _rest_hessian(X: np.ndarray, elements, material: ShellsMaterial):
    """Hessian ``d2 d2 E(X, X)`` ``(3n, 3n)`` at a rest shape: the Gauss-Newton one, exact there (no residuals)."""
    return targets_hessian(X, elements, rest_targets(X, elements, material), gauss_newton=True)


def _extend(basis, kept, vectors, sources):
    """Append ``vectors`` to the orthonormal ``basis`` by two-pass Gram-Schmidt, dropping dependent ones."""
    basis, kept = list(basis), list(kept)
    for v, source in zip(vectors, sources):
        norm = np.linalg.norm(v)
        if norm == 0.0:
            continue
        w = v
        for _ in range(2):
            if basis:
                B = np.stack(basis, axis=1)
                w = w - B @ (B.T @ w)
        residual = np.linalg.norm(w)
        if residual > _DEPENDENT * norm:
            basis.append(w / residual)
            kept.append(source)
    return basis, kept


def geodesic_subspace(
    shapes: np.ndarray,
    topology: MeshTopology,
    *,
    size: int = 14,
    averaging: str = "asymmetric",
    material: ShellsMaterial = DEFAULT_MATERIAL,
) -> Subspace:
    """The reduced space of the geodesics between successive shapes (see the module docstring).

    For two shapes this is the construction of the module docstring; for more (the control poses
    of a Bezier curve) the span of all, and the rotation, linearized and Krylov vectors of every
    successive pair, so that one basis serves all the geodesics between them.

    Parameters
    ----------
    shapes : (K, n, 3) float64 array, K >= 2
        The shapes (same mesh); the first is the reference.
    topology : MeshTopology
    size : int
        Number of basis vectors (at least 1); fewer when the shapes leave too few independent
        directions (e.g. a rigid copy: the span and rotation vectors only).
    averaging : {'asymmetric', 'symmetric'}
        The averaging, (10) or (1), whose interpolation gives the linearized deformations.
    material : ShellsMaterial, optional

    Returns
    -------
    Subspace
        Reference ``shapes[0]``; ``sources`` says what each column was built from (``'span'``,
        ``'rotation'``, ``'linearized'``, ``'krylov'``); no singular values (zeros).
    """
    shapes = np.asarray(shapes, dtype=np.float64)
    n = topology.n_vertices
    if shapes.ndim != 3 or shapes.shape[0] < 2 or shapes.shape[1:] != (n, 3):
        raise InputError(f"shapes must have shape (K >= 2, {n}, 3) for this mesh, got {shapes.shape}")
    if not np.isfinite(shapes).all():
        raise InputError("shapes contain NaN or infinite coordinates")
    if size < 1:
        raise InputError(f"the subspace needs at least 1 vector, got {size}")
    if averaging not in ("asymmetric", "symmetric"):
        raise InputError(f"averaging must be 'asymmetric' or 'symmetric', got {averaging!r}")
    elements = topology.elements
    K = len(shapes)
    masses = geo.vertex_masses(shapes, topology.faces)
    vectors = list((shapes[1:] - shapes[0]).reshape(K - 1, -1))
    sources = ["span"] * (K - 1)
    R, _ = rigid_fit(shapes[:-1], shapes[1:], masses[0])
    for k in range(K - 1):
        omega = rotation_vector(R[k])
        if np.any(omega != 0.0):
            for X, m in zip(shapes[k : k + 2], masses[k : k + 2]):
                vectors.append(np.cross(omega, X - (m @ X) / m.sum()).ravel())
                sources.append("rotation")
    basis, kept = _extend([], [], vectors, sources)
    moving = np.any(shapes[1:] != shapes[:-1], axis=(1, 2))
    if len(basis) < size and moving.any():
        used = np.unique(np.concatenate([np.flatnonzero(moving), np.flatnonzero(moving) + 1]))
        operators = dict(
            zip(
                used,
                thread_map(
                    lambda a: _RestOperator(_rest_hessian(shapes[a], elements, material), shapes[a], masses[a]), used
                ),
            )
        )
        pairs = np.flatnonzero(moving)
        # d2 E(x_b, x_a): the force at x_a of the material at rest in x_b, both ways for every moving pair.
        at = np.concatenate([shapes[pairs], shapes[pairs + 1]])
        other = np.concatenate([shapes[pairs + 1], shapes[pairs]])
        forces = shells_gradient(other, at, elements, material)
        if averaging == "symmetric":
            forces = forces + shells_rest_gradient(at[:, None], other[:, None], elements, material)[:, 0]
        forces = forces.reshape(len(at), -1)
        # v solves H_a v = force: the interpolation's derivative where it leaves x_a.
        chain_ops = [operators[a] for a in np.concatenate([pairs, pairs + 1])]
        chains = [op.solve(f) for op, f in zip(chain_ops, forces)]
        # Each chain's newest basis column: where it goes on once its own iterates, which inverse
        # iteration turns toward the lowest modes, stop adding columns.
        newest, orthogonal = list(chains), False

        def add(vectors, source):
            nonlocal basis, kept
            for c, v in enumerate(vectors):
                count = len(basis)
                basis, kept = _extend(basis, kept, [v], [source])
                if len(basis) > count:
                    newest[c] = basis[-1]

        add(chains, "linearized")
        while len(basis) < size:
            before = len(basis)
            inputs = newest if orthogonal else chains
            chains = [
                op.solve(op.mass * v / max(np.linalg.norm(v), np.finfo(float).tiny)) for op, v in zip(chain_ops, inputs)
            ]
            add(chains, "krylov")
            if len(basis) == before:
                if orthogonal:
                    break
                orthogonal = True
    U = np.stack(basis[:size], axis=1)
    displacements = (shapes - shapes[0]).reshape(K, -1)
    total = float(np.einsum("ki,ki->", displacements, displacements))
    captured = float(np.einsum("kd,kd->", displacements @ U, displacements @ U))
    return Subspace(
        reference=shapes[0].copy(),
        basis=U,
        singular_values=np.zeros(U.shape[1]),
        explained=captured / total if total > 0.0 else 1.0,
        sources=tuple(kept[:size]),
    )
