"""Reduced spaces of a curve in shape space (Brandt et al. 2016, section 6, "Dimensional reduction").

Every frame varies in an affine space ``x_sigma + span(U, e_t)``: ``x_sigma`` is a reference frame
of the curve, ``U`` an orthonormal basis ``(3n, d)`` of the principal components of the
displacements of all frames to it, and ``e_t`` the part of frame ``t``'s own displacement that
``U`` misses, orthonormalized against ``U`` (the per-frame *augmentation*), so every input frame is
exactly representable. Coordinates are flattened ``x0, y0, z0, x1, ...``, as in the rest of
mocapclean.

Everything is computed from thin decompositions of ``(T, 3n)`` matrices: no ``3n x 3n`` matrix is
ever formed, and the cost is linear in the number of vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg.blas import dgemm

from mocapclean.config import DEFAULT_SUBSPACE_RANGE
from mocapclean.energy import DEFAULT_MATERIAL, MeshTopology, ShellsMaterial, rest_targets, shells
from mocapclean.errors import InputError

__all__ = ["Subspace", "pca_subspace", "augmentation", "flow_tangents"]

#: Residuals of a frame smaller than this fraction of the largest displacement of the curve are
#: already represented by ``U``: the frame gets no augmentation vector (a zero column).
_AUGMENT_TOL = 1e-9
#: Explained fraction of the squared displacements that sets a shared basis' size by default.
DEFAULT_VARIANCE = 0.9999


@dataclass(frozen=True, eq=False)
class Subspace:
    """A reference shape and an orthonormal basis of displacements from it: shapes ``x_sigma + U q``.

    The one reduced space of mocapclean: a capture's principal components (:func:`pca_subspace`)
    and a geodesic's space (:func:`~mocapclean.geodesic.subspace.geodesic_subspace`).

    Attributes
    ----------
    reference : (n, 3) float64 array
        ``x_sigma``.
    basis : (3n, d) float64 array
        Orthonormal columns ``U``.
    singular_values : (d,) float64 array
        Of the displacement matrix, per column of ``basis`` (zero for directions not from its
        principal components: added tangents, a geodesic's constructed columns).
    explained : float
        Fraction of the squared norm of all displacements captured by ``basis``.
    sources : tuple of str
        What each column was built from, where recorded (a geodesic's space: ``'span'``,
        ``'rotation'``, ``'linearized'``, ``'krylov'``); empty otherwise.
    """

    reference: np.ndarray
    basis: np.ndarray
    singular_values: np.ndarray
    explained: float
    sources: tuple = ()

    @property
    def dim(self) -> int:
        return self.basis.shape[1]

    def decode(self, states: np.ndarray) -> np.ndarray:
        """Shapes ``(..., n, 3)`` of reduced states ``(..., d)``."""
        flat = states.reshape(-1, self.dim)
        return self.reference + (flat @ self.basis.T).reshape(states.shape[:-1] + self.reference.shape)

    def encode(self, points: np.ndarray) -> np.ndarray:
        """Reduced states ``(..., d)`` of shapes ``(..., n, 3)``: the orthogonal projection onto the space."""
        flat = (points - self.reference).reshape(-1, self.basis.shape[0])
        return (flat @ self.basis).reshape(points.shape[:-2] + (self.dim,))


def _check_points(points: np.ndarray) -> np.ndarray:
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] < 1:
        raise InputError(f"frames must have shape (T, n, 3) with T >= 1, got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError("frames contain NaN or infinite coordinates")
    return points


def pca_subspace(
    points: np.ndarray,
    *,
    reference: np.ndarray | None = None,
    basis_size: int | None = None,
    variance: float = DEFAULT_VARIANCE,
    size_range: tuple[int, int] = DEFAULT_SUBSPACE_RANGE,
    extra: np.ndarray | None = None,
) -> Subspace:
    """Principal components of the displacements of frames to a reference shape.

    Parameters
    ----------
    points : (T, n, 3) float array
        Frames (of one or several captures of the same mesh).
    reference : (n, 3) float array, optional
        ``x_sigma``; default the frame nearest (in the Euclidean norm) the mean shape.
    basis_size : int, optional
        Number ``d`` of components; default the fewest that explain ``variance`` of the squared
        displacements, clamped to ``size_range``. Never more than the rank of the displacements.
    variance : float
        Explained fraction used when ``basis_size`` is None.
    size_range : (int, int)
        Clamp of the automatic size.
    extra : (k, n, 3) float array, optional
        Further directions orthonormalized against the components and appended to the basis
        (e.g. the flow tangents of a coarse curve, :func:`flow_tangents`); dependent ones are dropped.

    Returns
    -------
    Subspace
    """
    points = _check_points(points)
    if not 0.0 < variance <= 1.0:
        raise InputError(f"explained variance must be in (0, 1], got {variance}")
    # Everything comes from the Gram matrix of the frames centred on their mean, C C^T, (T, T)
    # whatever the mesh size: the distances to the mean (the default reference), and the Gram
    # matrix of the displacements D = C - c_sigma, D D^T = G - G_sigma - G_sigma^T + G_sigma,sigma
    # (all of the displacements' magnitude, so no cancellation of large positions).
    mean = points.mean(axis=0)
    C = (points - mean).reshape(len(points), -1)
    G = C @ C.T
    if reference is None:
        sigma_frame = int(np.argmin(np.diag(G)))
        reference = points[sigma_frame]
        offset = C[sigma_frame]
    else:
        reference = np.asarray(reference, dtype=np.float64)
        if reference.shape != points.shape[1:]:
            raise InputError(f"reference shape {reference.shape} does not match frames of shape {points.shape[1:]}")
        offset = (reference - mean).reshape(-1)
    to_reference = C @ offset
    gram = G - to_reference[:, None] - to_reference[None, :] + offset @ offset
    eigenvalues, vectors = np.linalg.eigh(gram)
    eigenvalues, vectors = eigenvalues[::-1], vectors[:, ::-1]
    total = max(float(eigenvalues.sum()), np.finfo(float).tiny)
    # eigh's eigenvalues are accurate to about T eps times the largest: below that a direction is
    # rounding, kept or not by the last bits of the input (a capture in other units).
    noise = 16.0 * len(gram) * np.finfo(float).eps
    rank = int(np.sum(eigenvalues > eigenvalues[0] * noise)) if eigenvalues[0] > 0 else 0
    if basis_size is None:
        cumulative = np.cumsum(eigenvalues) / total
        basis_size = int(np.searchsorted(cumulative, variance) + 1)
        basis_size = int(np.clip(basis_size, *size_range))
    elif basis_size < 1:
        raise InputError(f"basis size must be at least 1, got {basis_size}")
    d = min(basis_size, rank)
    sigma = np.sqrt(np.maximum(eigenvalues[:d], 0.0))
    # U = D^T V / sigma with D = C - 1 offset^T.
    V = vectors[:, :d]
    U = (C.T @ V - np.outer(offset, V.sum(axis=0))) / sigma
    # One re-orthonormalization removes the loss of orthogonality of the Gram route for small sigma.
    U, _ = np.linalg.qr(U)
    explained = float(eigenvalues[:d].sum() / total) if d else 1.0
    if extra is not None:
        U, added = _append_orthonormal(U, np.asarray(extra, dtype=np.float64).reshape(len(extra), -1).T)
        sigma = np.concatenate([sigma, np.zeros(added)])
    return Subspace(reference=reference, basis=U, singular_values=sigma, explained=explained)


def _append_orthonormal(U: np.ndarray, V: np.ndarray, tol: float = 1e-8):
    """``[U, W]`` with ``W`` an orthonormal basis of the part of ``V`` ``(3n, k)`` orthogonal to ``U``."""
    if V.shape[1] == 0:
        return U, 0
    R = V - U @ (U.T @ V)
    R = R - U @ (U.T @ R)
    Q, s, _ = np.linalg.svd(R, full_matrices=False)
    scale = np.linalg.norm(V, axis=0).max()
    keep = s > tol * max(scale, np.finfo(float).tiny)
    return np.concatenate([U, Q[:, keep]], axis=1), int(keep.sum())


def augmentation(subspace: Subspace, points: np.ndarray) -> np.ndarray:
    """Per-frame augmentation vectors: the unit residuals of the displacements outside ``U``.

    Parameters
    ----------
    subspace : Subspace
    points : (T, n, 3) float array

    Returns
    -------
    (T, n, 3) float64 array
        ``e_t`` orthonormal to ``U`` with ``x_t - x_sigma`` in ``span(U, e_t)``; zero for a frame
        already in ``span(U)``.
    """
    points = _check_points(points)
    if points.shape[1:] != subspace.reference.shape:
        raise InputError(
            f"frames of shape {points.shape[1:]} do not match the subspace's mesh {subspace.reference.shape}"
        )
    U = subspace.basis
    R = (points - subspace.reference).reshape(len(points), -1)
    scale = max(float(np.sqrt(np.einsum("ti,ti->t", R, R).max())), np.finfo(float).tiny)
    # Two Gram-Schmidt passes (residuals are small differences of large terms), in place: the
    # frames of a window are the largest arrays of a step, and every pass over them counts.
    for _ in range(2):
        _subtract_product(R, R @ U, U)
    norm = np.sqrt(np.einsum("ti,ti->t", R, R))
    keep = norm > _AUGMENT_TOL * scale
    R *= np.where(keep, 1.0 / np.where(keep, norm, 1.0), 0.0)[:, None]
    return R.reshape(points.shape)


def _subtract_product(R: np.ndarray, A: np.ndarray, U: np.ndarray) -> None:
    """``R -= A @ U.T`` in place, ``R`` ``(T, N)`` C-contiguous (one BLAS call on ``R.T``, no temporary)."""
    out = dgemm(alpha=-1.0, a=U, b=A, trans_b=True, beta=1.0, c=R.T, overwrite_c=True)
    if not np.shares_memory(out, R):
        R[...] = out.T


def flow_tangents(
    points: np.ndarray,
    topology: MeshTopology,
    *,
    closed: bool = False,
    material: ShellsMaterial = DEFAULT_MATERIAL,
) -> np.ndarray:
    """Flow tangent directions ``d/dtau x_i^+(0)`` of eq. (9) for every interior frame.

    Solves ``(d1d1 E(x_i, x_i) + d2d2 E(x_i, x_i)) v_i = 1/2 (d1 E(x_i, x_{i-1}) + d2 E(x_{i-1}, x_i)
    + d1 E(x_i, x_{i+1}) + d2 E(x_{i+1}, x_i))`` on the fine mesh. At coinciding arguments both
    second derivatives equal the Gauss-Newton Hessian ``2 sum_k a_k grad f_k grad f_k^T`` of the
    energy with rest shape ``x_i``; its rigid null space is lifted by a tiny multiple of the identity.
    Meant for coarse curves: one sparse factorization per frame (about a second per frame of a
    3,000-vertex mesh on this machine's SuperLU).

    Parameters
    ----------
    points : (T, n, 3) float array, T >= 2
    topology : MeshTopology
    closed : bool
        Whether the curve is closed (indices modulo T); otherwise the end frames are fixed and get
        no tangent.

    Returns
    -------
    (k, n, 3) float64 array
        ``k = T`` for a closed curve, ``T - 2`` otherwise (up to sign).
    """
    points = _check_points(points)
    T, n, _ = points.shape
    if T < 2 or (not closed and T < 3):
        return np.zeros((0, n, 3))
    elements = topology.elements
    frames = np.arange(T) if closed else np.arange(1, T - 1)
    x, prev, nxt = points[frames], points[(frames - 1) % T], points[(frames + 1) % T]
    # d1 E(x_i, x_j): rest shape x_i; d2 E(x_j, x_i): deformed x_i under rest x_j.
    rhs = 0.5 * (
        shells.shells_rest_gradient(x, prev, elements, material)
        + shells.shells_gradient(prev, x, elements, material)
        + shells.shells_rest_gradient(x, nxt, elements, material)
        + shells.shells_gradient(nxt, x, elements, material)
    )
    own = rest_targets(x, elements, material)
    H = 2.0 * shells.targets_hessian(x, elements, own, gauss_newton=True)
    # Only the span of the tangents is used, so their sign convention does not matter.
    shift = 1e-8 * H.diagonal().mean()
    solution = spla.spsolve((H + shift * sp.identity(H.shape[0], format="csr")).tocsc(), rhs.reshape(-1))
    return solution.reshape(len(frames), n, 3)
