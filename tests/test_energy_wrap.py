"""Bending across the +-pi branch cut of the dihedral angle: nearly folded hinges stay continuous."""

import numpy as np

from mocapclean.energy import (
    MeshTopology,
    combine_targets,
    rest_targets,
    shells_energy,
    shells_gradient,
    targets_energy,
)
from mocapclean.energy.geometry import angle_difference, dihedral_angles
from mocapclean.energy.reference import reference_energy


def _folded_hinge(angle):
    """Two triangles on the edge (0, 1) folded by ``angle`` (pi = flat, near 0 = folded shut)."""
    V = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.5, 1.0, 0], [0.5, np.cos(angle), np.sin(angle)]])
    return V


def test_angle_difference_wraps_to_half_open_interval():
    d = angle_difference(np.array([3.1, -3.1, 0.5]), np.array([-3.1, 3.1, 0.2]))
    np.testing.assert_allclose(d, [6.2 - 2 * np.pi, 2 * np.pi - 6.2, 0.3])


def test_energy_is_continuous_through_a_fold():
    topology = MeshTopology.from_triangles(np.array([[0, 1, 2], [1, 0, 3]]), 4)
    rest = _folded_hinge(0.02)  # nearly folded shut: |theta| close to pi
    deformed = _folded_hinge(-0.02)  # folded a little further, through the branch cut
    assert abs(abs(dihedral_angles(rest, topology.hinges)[0]) - np.pi) < 0.05
    theta = dihedral_angles(np.stack([rest, deformed]), topology.hinges)[:, 0]
    assert np.sign(theta[0]) != np.sign(theta[1])  # the raw angles jump across the cut
    energy = shells_energy(rest, deformed, topology.elements)
    # 0.04 rad of bending, not 2 pi - 0.04.
    hinge = 3.0 * 1.0 / (0.5 + 0.5)
    assert energy < 2 * hinge * 0.04**2
    value, _ = reference_energy(rest, deformed, topology.faces)
    assert abs(value - energy) <= 1e-10 * max(1.0, energy)
    g = shells_gradient(rest, deformed, topology.elements)
    assert np.isfinite(g).all() and np.abs(g).max() < 1.0


def test_average_of_angles_across_the_cut():
    topology = MeshTopology.from_triangles(np.array([[0, 1, 2], [1, 0, 3]]), 4)
    shapes = np.stack([_folded_hinge(0.03), _folded_hinge(-0.03)])
    combined = combine_targets(rest_targets(shapes, topology.elements), np.array([0.5, 0.5]))
    # The mean lies at the fold (|theta| = pi), not at the flat hinge (0).
    assert abs(abs(combined.bend_target[0]) - np.pi) < 1e-9
    folded = _folded_hinge(0.0)
    flat = _folded_hinge(np.pi)
    assert targets_energy(folded, topology.elements, combined) < targets_energy(flat, topology.elements, combined)
