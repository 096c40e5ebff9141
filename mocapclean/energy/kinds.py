"""The three kinds of element of the Discrete Shells energy, their features and geometry, in one table.

An :class:`~mocapclean.energy.ElementSet` holds each kind's index array and weights, an
:class:`~mocapclean.energy.ElasticTargets` each kind's feature stiffness and target; every solver
that loops over the kinds reads the names and functions from :data:`KINDS` instead of spelling
them out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mocapclean.energy import geometry as geo

__all__ = ["ElementKind", "KINDS", "EDGES", "FACES", "HINGES"]


@dataclass(frozen=True, eq=False)
class ElementKind:
    """One kind of element and its feature.

    Attributes
    ----------
    name : str
        ``'edges'``, ``'faces'`` or ``'hinges'``: the attribute of an ``ElementSet`` holding the
        index array ``(k, p)`` of elements of ``p`` vertices.
    weights : str
        The attribute of an ``ElementSet`` holding the elements' weights ``(k,)``.
    feature : str
        ``'length'``, ``'area'`` or ``'bend'``: the ``ElasticTargets`` fields are
        ``{feature}_stiffness`` and ``{feature}_target``.
    values : callable
        Feature values ``(..., k)`` of the elements' corners: ``p`` tuples of three ``(..., k)``
        arrays (see :mod:`~mocapclean.energy.geometry`).
    rows : callable
        Values and their gradients as coordinate tuples per vertex slot, of the corners.
    hessians : callable
        ``(X, index) -> (..., k, 3p, 3p)``.
    angular : bool
        Whether the feature is an angle, whose differences wrap around the circle (default False).
    """

    name: str
    weights: str
    feature: str
    values: Callable
    rows: Callable
    hessians: Callable
    angular: bool = False

    def gradients(self, X: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feature values ``(..., k)`` and gradients ``(..., k, p, 3)`` of elements ``index`` of positions ``X``."""
        return geo._values_and_gradients(self.rows, X, index)

    def index(self, elements) -> np.ndarray:
        """The index array ``(k, p)`` of this kind in ``elements``."""
        return getattr(elements, self.name)

    def element_weights(self, elements) -> np.ndarray:
        """The weights ``(k,)`` of this kind in ``elements``."""
        return getattr(elements, self.weights)

    def stiffness(self, targets) -> np.ndarray:
        """The stiffness ``(..., k)`` of this kind's feature in ``targets``."""
        return getattr(targets, f"{self.feature}_stiffness")

    def target(self, targets) -> np.ndarray:
        """The target ``(..., k)`` of this kind's feature in ``targets``."""
        return getattr(targets, f"{self.feature}_target")

    def residual(self, value: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``value - target``; for angles wrapped into ``[-pi, pi)`` (:func:`.geometry.angle_difference`).

        A dihedral angle lives on the circle (``arctan2`` jumps by ``2 pi`` where a hinge folds
        flat onto itself): the plain difference makes the energy discontinuous there, and on
        noisy frames Newton is drawn onto that jump and stalls with a large gradient. The
        wrapped residual is the same energy away from it, and continuous.
        """
        return geo.angle_difference(value, target) if self.angular else value - target


EDGES = ElementKind("edges", "edge_weights", "length", geo._lengths, geo._edge_length_rows, geo.edge_length_hessians)
FACES = ElementKind("faces", "face_weights", "area", geo._areas, geo._triangle_area_rows, geo.triangle_area_hessians)
HINGES = ElementKind(
    "hinges", "hinge_weights", "bend", geo._angles, geo._dihedral_angle_rows, geo.dihedral_angle_hessians, angular=True
)
#: Every kind, in the order of the fields of ``ElementSet`` and ``ElasticTargets``.
KINDS = (EDGES, FACES, HINGES)
