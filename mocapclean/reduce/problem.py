"""The contract between the flow and the solvers of its averaging problems.

One step of the smoothing flow (paper, eq. (2)) or of the restoring-force flow (section 7)
replaces every frame by an elastic weighted average of itself, its neighbours and (with a
restoring force) its original shape. With the asymmetric averaging (10) that average minimizes

    sum_j w_ij E(y_j, y)  =  an ElasticTargets energy of y   (see energy.shells.combine_targets)

so the flow hands a solver one combined :class:`~mocapclean.energy.ElasticTargets` per frame. With
the symmetric averaging (1) the terms ``E(y, y_j)``, in which the unknown is the rest shape, are
added, given the examples' positions and weights.

A solver works in its own *state* per frame (full-order: the vertex positions; reduced-order: the
frame's reduced coordinates) and evaluates the energy on its own *evaluation mesh* (the fine mesh;
or a ghost mesh, or cubature elements of it), described by :attr:`AveragingSolver.elements`, on
positions given by :meth:`AveragingSolver.positions`. Frames are independent problems within a
step, so every method works on all frames of the curve at once.

The contract lives in ``reduce`` so that both of its solvers, the reduced one here and the
full-order one in :mod:`mocapclean.flow.averaging`, import it downward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mocapclean.energy import ElasticTargets, ElementSet, ShellsMaterial

__all__ = [
    "AveragingSolver",
    "AverageResult",
    "SymmetricTerms",
    "unit_length",
    "DEFAULT_TOLERANCE",
    "DEFAULT_MAX_ITERATIONS",
]

#: Defaults of the averaging solvers (full and reduced order) where a caller gives none: the step
#: below which a frame has converged, relative to the unit length, and iterations per frame.
DEFAULT_TOLERANCE = 1e-7
DEFAULT_MAX_ITERATIONS = 30


def unit_length(reference: np.ndarray) -> float:
    """The bounding-box diagonal of a shape ``(n, 3)``: the unit in which a solver's problems do not
    depend on the mesh's units.

    The Discrete Shells terms scale differently with length (edges as the length, triangles as
    its square, hinges not at all), so the balance of membrane and bending, and with it the
    average, changes with the units unless positions are measured in the shape's own size.
    A shape without extent has unit 1.
    """
    diagonal = float(np.linalg.norm(np.ptp(np.asarray(reference, dtype=np.float64).reshape(-1, 3), axis=0)))
    return diagonal if np.isfinite(diagonal) and diagonal > 0.0 else 1.0


@dataclass(frozen=True)
class SymmetricTerms:
    """The extra terms ``sum_j w_j E(y, y_j)`` of the symmetric average (1) for each frame.

    Attributes
    ----------
    positions : (T, J, m, 3) float64 array
        Example shapes ``y_j`` on the solver's evaluation mesh (as deformed shapes).
    weights : (T, J) float64 array
    """

    positions: np.ndarray
    weights: np.ndarray

    def take(self, index) -> SymmetricTerms:
        """The terms of frames ``index`` (any integer array)."""
        return SymmetricTerms(self.positions[index], self.weights[index])


@dataclass(frozen=True)
class AverageResult:
    """Solutions of a batch of averaging problems.

    Attributes
    ----------
    states : array
        New states, same shape as the initial states.
    converged : (T,) bool array
    iterations : (T,) int array
    """

    states: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray


class AveragingSolver(Protocol):
    """Solves the elastic averaging problems of all frames of a curve, batched over frames."""

    #: Elements (with weights) on which the solver evaluates the energy.
    elements: ElementSet
    material: ShellsMaterial

    #: Length of the solver's positions: states and :meth:`positions` measure lengths in it.
    unit: float

    def encode(self, points: np.ndarray) -> np.ndarray:
        """States ``(T, ...)`` of full-resolution frames ``(T, n, 3)`` (exact for the solver's input curve)."""

    def decode(self, states: np.ndarray) -> np.ndarray:
        """Full-resolution points ``(T, n, 3)``, in the mesh's units, of states ``(T, ...)``."""

    def positions(self, states: np.ndarray) -> np.ndarray:
        """Positions ``(T, m, 3)`` on the evaluation mesh of states ``(T, ...)``, in :attr:`unit`."""

    def minimize(
        self,
        targets: ElasticTargets,
        init: np.ndarray,
        *,
        frames: np.ndarray,
        symmetric: SymmetricTerms | None = None,
    ) -> AverageResult:
        """Minimize, for each frame ``frames[b]``, the energy ``targets[b]`` (+ symmetric terms) from ``init[b]``.

        Parameters
        ----------
        targets : ElasticTargets
            Batch shape ``(B,)``, on :attr:`elements`.
        init : (B, ...) float64 array
            The B frames' initial states.
        frames : (B,) int array
            The positions in the solver's curve of the frames being solved (a reduced solver needs
            them for its per-frame subspaces; the solvers here default to all, ``B = T``).
        symmetric : SymmetricTerms, optional
            Examples ``(B, J, m, 3)`` on the evaluation mesh and weights ``(B, J)``.

        Returns
        -------
        AverageResult
        """
