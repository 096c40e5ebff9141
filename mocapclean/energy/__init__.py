"""Elastic energy of shells: mesh geometry (lengths, areas, dihedral angles) and Discrete Shells.

See :mod:`mocapclean.energy.shells` for the energy and its feature form, and
:mod:`mocapclean.energy.reference` for the slow per-element oracle the tests compare against.
"""

from mocapclean.energy.kinds import KINDS, ElementKind
from mocapclean.energy.shells import (
    DEFAULT_MATERIAL,
    ElasticTargets,
    ShellsMaterial,
    combine_targets,
    features_energy,
    rest_targets,
    shells_energy,
    shells_gradient,
    shells_hessian,
    shells_rest_gradient,
    targets_energy,
    targets_gradient,
    targets_hessian,
)
from mocapclean.energy.topology import ElementSet, KindArrays, MeshTopology, triangulate_polygons

__all__ = [
    "DEFAULT_MATERIAL",
    "ElasticTargets",
    "ElementKind",
    "ElementSet",
    "KINDS",
    "KindArrays",
    "MeshTopology",
    "ShellsMaterial",
    "combine_targets",
    "rest_targets",
    "shells_energy",
    "shells_gradient",
    "shells_hessian",
    "shells_rest_gradient",
    "targets_energy",
    "features_energy",
    "targets_gradient",
    "targets_hessian",
    "triangulate_polygons",
]
