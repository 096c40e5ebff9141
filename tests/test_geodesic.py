"""Geodesics in shape space: rigid copies, the bending block, averaging variants, reduced vs full order."""

import numpy as np
import pytest

from mocapclean.energy import MeshTopology
from mocapclean.energy import geometry as geo
from mocapclean.geodesic.geodesic import curve_length, geodesic, refinement_levels, registered_error
from mocapclean.geodesic.subspace import geodesic_subspace
from tests.shapes import bend, box_mesh


@pytest.fixture(scope="module")
def block():
    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 4.0))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)
    return poses, MeshTopology.from_triangles(F, len(V)), F


def _rotation(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.parametrize("shapes,insert", [(2, 3), (8, 3), (64, 3), (256, 2), (17, 1)])
def test_refinement_reaches_the_count_exactly(shapes, insert):
    levels = refinement_levels(shapes, insert=insert)
    segments = 1
    for split in levels:
        assert split.min() >= 1 and split.max() <= insert + 1
        assert len(split) == segments
        segments = int(split.sum())
    assert segments == shapes - 1


def test_subspace_is_orthonormal_and_holds_both_ends(block):
    poses, topology, _ = block
    basis = geodesic_subspace(poses, topology, size=12)
    assert basis.dim == 12
    assert np.allclose(basis.basis.T @ basis.basis, np.eye(12), atol=1e-10)
    d = (poses[1] - poses[0]).ravel()
    assert np.linalg.norm(d - basis.basis @ (basis.basis.T @ d)) < 1e-10 * np.linalg.norm(d)
    assert basis.sources[0] == "span" and "linearized" in basis.sources and "krylov" in basis.sources


def test_rigid_copy_has_zero_energy(block):
    poses, topology, _ = block
    moved = poses[0] @ _rotation([1.0, 2.0, 0.5], 1.2).T + [0.3, -2.0, 1.0]
    result = geodesic(poses[0], moved, topology=topology, shapes=6)
    chord = np.linspace(0, 1, 6)[:, None, None]
    interpolation, _ = curve_length((1 - chord) * poses[0] + chord * moved, topology)
    assert result.converged.all()
    assert result.energy[0] < 1e-6 * interpolation  # the stopping rule, not rounding, sets the level


@pytest.fixture(scope="module")
def block_geodesics(block):
    poses, topology, _ = block
    basis = geodesic_subspace(poses, topology, size=14)
    common = dict(topology=topology, shapes=5, basis=basis)
    return {
        "asymmetric": geodesic(poses[0], poses[1], averaging="asymmetric", **common),
        "symmetric": geodesic(poses[0], poses[1], averaging="symmetric", **common),
        "full": geodesic(poses[0], poses[1], averaging="asymmetric", full_order=True, topology=topology, shapes=5),
    }


def test_bending_geodesic_beats_interpolation_and_decreases(block, block_geodesics):
    poses, topology, _ = block
    chord = np.linspace(0, 1, 5)[:, None, None]
    interpolation, _ = curve_length((1 - chord) * poses[0] + chord * poses[1], topology)
    for name, result in block_geodesics.items():
        assert result.converged.all(), name
        assert result.energy[0] < 0.9 * interpolation, name
    # Lemma 2: the symmetric flow (1) decreases (4) at every step. The asymmetric flow (10)
    # converges to the (10)-geodesic, whose energy (4) is slightly higher: not monotone in (4).
    for history in block_geodesics["symmetric"].energy_history:
        assert np.all(np.diff(history) <= 1e-12 * history[0])
    for name, result in block_geodesics.items():
        assert np.allclose(result.points[0, [0, -1]], poses)


def test_symmetric_and_asymmetric_geodesics_agree(block, block_geodesics):
    _, _, F = block
    a, s = block_geodesics["asymmetric"].points[0], block_geodesics["symmetric"].points[0]
    masses = geo.vertex_masses(s[0], F)
    # Measured 2.9e-3 on this coarse 5-shape block (Table 2: 1.4e-5 to 5.2e-5 on finer curves; the
    # difference shrinks with temporal refinement, section 6).
    assert registered_error(a, s, masses) < 5e-3


def test_reduced_and_full_order_lengths_agree(block_geodesics):
    reduced, full = block_geodesics["asymmetric"].length[0], block_geodesics["full"].length[0]
    # Measured 2.1% with 14 vectors on this coarse block (the paper: below 0.1% on the finger).
    assert abs(reduced - full) < 3e-2 * full


def test_bad_input_is_refused(block):
    poses, topology, _ = block
    from mocapclean.errors import InputError

    with pytest.raises(InputError):
        geodesic(poses[0], poses[1][:-1], topology=topology, shapes=4)
    with pytest.raises(InputError):
        geodesic(poses[0], poses[1], topology=topology, shapes=1)
    with pytest.raises(InputError):
        geodesic(poses[0], poses[1], topology=topology, shapes=4, averaging="mean")
