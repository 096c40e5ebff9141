"""Optimized cubature of the reduced Discrete Shells forces (An et al. 2008; von Tycowicz et al. 2013).

In a subspace the per-element forces are strongly correlated, so a few hundred elements with
non-negative weights reproduce the reduced force of all of them. The weights are fitted, per
element kind (edges, triangles, hinges), to the reduced forces of training energies: greedy NNLS
(An et al.) adds the elements whose normalized force columns best match the residual, a batch at
a time, and re-solves a small non-negative least-squares problem on the chosen columns. A soft
extra row asks the weights of a kind to sum to its element count (the cubature of a constant), so
that no element with a small training force stands in for many others at a huge weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from mocapclean.config import DEFAULT_CUBATURE_MAX_ELEMENTS
from mocapclean.energy import DEFAULT_MATERIAL, KINDS, ElementSet, KindArrays, ShellsMaterial, rest_targets
from mocapclean.errors import InputError

__all__ = ["Cubature", "reduced_force_columns", "fit_cubature"]

#: Force columns below this fraction of the largest are noise, never chosen.
_NEGLIGIBLE_COLUMN = 1e-8
#: Weight of the constant-integration row of the fit, relative to the training forces.
_CONSTANT_ROW = 0.1


@dataclass(frozen=True, eq=False)
class Cubature(KindArrays):
    """Chosen elements (positions in a mesh's element lists) and their weights, per kind.

    Attributes
    ----------
    edges, faces, hinges : int64 arrays
    edge_weights, face_weights, hinge_weights : float64 arrays
    errors : dict of str to float
        Relative residual of the fit (training forces) per kind.
    """

    errors: dict

    def elements(self, elements: ElementSet) -> tuple[ElementSet, np.ndarray]:
        """The weighted cubature elements of ``elements``, re-indexed onto the vertices they use.

        Returns
        -------
        subset : ElementSet
            Over ``len(used)`` vertices.
        used : (u,) int64 array
            Vertex of ``elements`` behind every vertex of ``subset``.
        """
        chosen = elements.subset(
            self.edges,
            self.faces,
            self.hinges,
            edge_weights=self.edge_weights,
            face_weights=self.face_weights,
            hinge_weights=self.hinge_weights,
        )
        used = np.unique(np.concatenate([chosen.edges.ravel(), chosen.faces.ravel(), chosen.hinges.ravel()]))
        local = np.full(elements.n_vertices, -1, dtype=np.int64)
        local[used] = np.arange(len(used))
        subset = ElementSet.create(
            len(used),
            local[chosen.edges],
            local[chosen.faces],
            local[chosen.hinges],
            chosen.edge_weights,
            chosen.face_weights,
            chosen.hinge_weights,
        )
        return subset, used


def reduced_force_columns(
    rest: np.ndarray,
    deformed: np.ndarray,
    elements: ElementSet,
    basis: np.ndarray,
    augmentation: np.ndarray | None = None,
    material: ShellsMaterial = DEFAULT_MATERIAL,
) -> dict:
    """Per-element reduced forces of the energies ``E(rest_s, deformed_s)``.

    Parameters
    ----------
    rest, deformed : (S, m, 3) float64 arrays
        Training pairs on the mesh of ``elements``.
    basis : (3m, d) float64 array
        Shared reduced basis on that mesh.
    augmentation : (S, m, 3) float64 array, optional
        A further basis vector per sample (its frame's augmentation).
    material : ShellsMaterial, optional

    Returns
    -------
    dict of kind -> (S * r, k) float64 array
        Column ``e`` holds element ``e``'s contribution (at unit weight) to the reduced gradients
        of all samples; ``r = d`` (+1 with augmentation).
    """
    targets = rest_targets(rest, elements, material)
    S, m = deformed.shape[:2]
    U = basis.reshape(m, 3, -1)
    columns = {}
    for kind in KINDS:
        index = kind.index(elements)
        value, local = kind.gradients(deformed, index)
        weights = kind.element_weights(elements)
        # Unit element weights: divide out the weights already folded into the stiffness.
        stiffness = kind.stiffness(targets) / np.where(weights > 0, weights, 1.0)
        residual = kind.residual(value, kind.target(targets))
        coefficient = 2.0 * stiffness * residual  # (S, k)
        force = (coefficient[..., None, None] * local).reshape(S, len(index), -1)  # (S, k, 3p)
        J = U[index].reshape(len(index), -1, U.shape[-1])  # (k, 3p, d)
        reduced = np.matmul(force.transpose(1, 0, 2), J).transpose(1, 2, 0)  # (S, d, k)
        if augmentation is not None:
            aug = np.einsum("skc,skc->sk", force, augmentation[:, index].reshape(S, len(index), -1))
            reduced = np.concatenate([reduced, aug[:, None, :]], axis=1)
        columns[kind.name] = reduced.reshape(-1, len(index))
    return columns


def _greedy_nnls(A: np.ndarray, *, tolerance: float, max_elements: int, batch: int):
    k = A.shape[1]
    b = A.sum(axis=1)
    if k == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0), 0.0
    if not np.any(b):
        # No training force (the hinges of flat shapes): any weights fit; one element keeps the kind
        # in the reduced energy, which the reduced solver needs non-empty.
        return np.zeros(1, dtype=np.int64), np.array([float(k)]), 0.0 if not np.any(A[:, 0]) else 1.0
    force_norms = np.linalg.norm(A, axis=0)
    # Columns at rounding level (flat hinges of flat training shapes: their forces are noise) must
    # not be chosen: normalized, they look like any other, and their weights come out near 1e16.
    usable = force_norms > _NEGLIGIBLE_COLUMN * force_norms.max()
    # The weights also integrate the constant (sum w = k), softly: a row that keeps a few elements
    # with small training forces from standing in, at huge weights, for many others.
    scale = _CONSTANT_ROW * np.linalg.norm(b) / k
    A = np.vstack([A, np.full((1, k), scale)])
    b = np.append(b, scale * k)
    norm_b = np.linalg.norm(b)
    column_norms = np.linalg.norm(A, axis=0)
    normalized = A / np.where(usable, column_norms, 1.0)
    selected = np.zeros(0, dtype=np.int64)
    weights = np.zeros(0)
    residual = b
    error = 1.0
    # Every round adds at least one element or ends; a round that does not lower the error ends the
    # fit too: its new elements got no weight, and (with scores at rounding level, as for large
    # coordinates) they would be chosen again and dropped again forever.
    for _ in range(max_elements):
        scores = normalized.T @ residual
        scores[~usable] = -np.inf
        scores[selected] = -np.inf
        candidates = np.argsort(scores)[::-1][: min(batch, max_elements - selected.size)]
        candidates = candidates[scores[candidates] > 0]
        if candidates.size == 0:
            break
        trial = np.concatenate([selected, candidates])
        # NNLS on unit-norm columns, then back to element weights.
        try:
            w, _ = nnls(normalized[:, trial], b, maxiter=50 * trial.size)
        except RuntimeError:
            break
        keep = w > 0
        trial_weights = w[keep] / column_norms[trial[keep]]
        trial_residual = b - A[:, trial[keep]] @ trial_weights
        trial_error = float(np.linalg.norm(trial_residual) / norm_b)
        if not trial_error < error:
            break
        selected, weights, residual, error = trial[keep], trial_weights, trial_residual, trial_error
        if error <= tolerance or selected.size >= max_elements:
            break
    if selected.size == 0:
        # Not one element helped (or NNLS gave up): the strongest one, at the weight of all (the
        # cubature of a constant), keeps the kind in the energy.
        selected, weights = np.array([int(np.argmax(force_norms))]), np.array([float(k)])
        error = float(np.linalg.norm(b - A[:, selected] @ weights) / norm_b)
    return selected, weights, error


def fit_cubature(
    columns: dict, *, tolerance: float = 1e-3, max_elements: int = DEFAULT_CUBATURE_MAX_ELEMENTS, batch: int = 20
) -> Cubature:
    """Fit non-negative cubature weights per element kind to training force columns.

    Parameters
    ----------
    columns : dict of kind -> (rows, k) float64 array
        From :func:`reduced_force_columns`; the target is the sum of all columns (unit weights).
    tolerance : float
        Relative residual of the training forces at which a kind stops adding elements.
    max_elements : int
        Cap per kind.
    batch : int
        Elements added per greedy round.

    Returns
    -------
    Cubature
    """
    if not 0 < tolerance < 1:
        raise InputError(f"cubature tolerance must be in (0, 1), got {tolerance}")
    if max_elements < 1 or batch < 1:
        raise InputError("cubature sizes must be positive")
    fitted, errors = {}, {}
    for kind in KINDS:
        fit = _greedy_nnls(columns[kind.name], tolerance=tolerance, max_elements=max_elements, batch=batch)
        fitted[kind.name], errors[kind.name] = fit, fit[2]
    # The fields of Cubature: the kinds' positions, then their weights.
    return Cubature(*(fitted[kind.name][0] for kind in KINDS), *(fitted[kind.name][1] for kind in KINDS), errors)
