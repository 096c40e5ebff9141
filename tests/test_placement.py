"""Rigid placement of in-betweens: shapes and energy unchanged, shared parts in place, rigid motions uniform."""

import numpy as np
import pytest

from mocapclean.energy import MeshTopology
from mocapclean.energy import geometry as geo
from mocapclean.geodesic.blend import blend_path
from mocapclean.geodesic.geodesic import geodesic, path_energy_and_length, registered_error
from mocapclean.geodesic.placement import placed_inbetweens
from mocapclean.geodesic.subspace import geodesic_subspace
from tests.shapes import bend, box_mesh


@pytest.fixture(scope="module")
def bent():
    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 4.0))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)  # the bottom face stays where it is
    topology = MeshTopology.from_triangles(F, len(V))
    result = geodesic(
        poses[0], poses[1], topology=topology, shapes=7, basis=geodesic_subspace(poses, topology, size=14)
    )
    assert result.converged.all()
    return V, F, poses, topology, result.points[0]


def test_placement_moves_each_shape_rigidly_and_keeps_the_energy(bent):
    _, F, poses, topology, raw = bent
    placed = placed_inbetweens(raw, geo.vertex_masses(poses[0], F))
    assert np.array_equal(placed[[0, -1]], raw[[0, -1]])
    assert registered_error(placed, raw, geo.vertex_masses(poses[0], F)) < 1e-12
    assert np.allclose(
        path_energy_and_length(placed[None], topology)[1], path_energy_and_length(raw[None], topology)[1], rtol=1e-12
    )


def test_what_the_poses_share_stays_in_place(bent):
    # The solver leaves the base swinging (measured 0.085, 0.078, 0.044, 0.077, 0.086 on this
    # 4-unit block, whose base the poses share exactly); placed, 0.0023 at most (the in-betweens
    # deform a little there).
    V, F, poses, _, raw = bent
    base = V[:, 2] == V[:, 2].min()
    placed = placed_inbetweens(raw, geo.vertex_masses(poses[0], F))
    assert np.linalg.norm(raw[:, base] - poses[0][base], axis=-1).max() > 0.02
    assert np.linalg.norm(placed[:, base] - poses[0][base], axis=-1).max() < 5e-3


def test_a_rigid_motion_becomes_a_uniform_rotation(bent):
    # In-betweens that are rigid copies, whatever their placement, are placed on one rotation at
    # a uniform rate (about the weighted centroid, moving on a line).
    from mocapclean.geodesic.subspace import rotation_vector
    from mocapclean.linalg import rigid_fit

    V, F, _, _, _ = bent
    masses = geo.vertex_masses(V, F)
    rng = np.random.default_rng(3)
    last = (V - V.mean(0)) @ _rotation([1.0, 2.0, 0.5], 1.2).T + [0.3, -2.0, 1.0]
    uniform = blend_path(V, last, np.linspace(0.0, 1.0, 6), masses)
    wobbly = uniform.copy()
    for i in range(1, 5):
        wobbly[i] = uniform[i] @ _rotation(rng.normal(size=3), 0.3).T + rng.normal(size=3)
    placed = placed_inbetweens(wobbly, masses)
    assert np.abs(placed - placed_inbetweens(uniform, masses)).max() < 1e-9 * np.ptp(V)
    R, _ = rigid_fit(placed[:-1], placed[1:], masses)
    steps = np.array([rotation_vector(r) for r in R])
    assert np.abs(steps - 1.2 / 5 * np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])).max() < 1e-9


def _rotation(axis, angle):
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_a_bezier_curve_is_placed_by_least_kinetic_energy():
    # Measured on this cubic: the shared base moves 0.094 as solved, 0.048 placed.
    from mocapclean.geodesic.bezier import bezier_curve
    from mocapclean.geodesic.placement import placed_curve

    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 3.0))
    topology = MeshTopology.from_triangles(F, len(V))
    directions = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    controls = bend(V, [0.0, np.pi / 3, np.pi / 3, 0.0], direction=directions)
    raw = bezier_curve(controls, topology=topology, shapes=8, auxiliary_shapes=4, size=12).points
    masses = geo.vertex_masses(V, F)
    placed = placed_curve(raw, masses, controls)
    assert np.array_equal(placed[[0, -1]], raw[[0, -1]])
    assert registered_error(placed, raw, masses) < 1e-12

    def kinetic(curve):
        return (masses[:, None] * np.diff(curve, axis=0) ** 2).sum()

    assert kinetic(placed) < kinetic(raw)
    base = V[:, 2] == V[:, 2].min()
    moved = [np.linalg.norm(curve[:, base] - V[base], axis=-1).max() for curve in (raw, placed)]
    assert moved[1] < 0.6 * moved[0]


@pytest.mark.parametrize("shapes", [3, 32, 256])
def test_rigid_copies_of_one_shape_are_placed_onto_it_on_long_curves(shapes):
    # Rigid copies of one shape between two unmoved ends: the least kinetic placement puts every
    # copy back, whatever the curve's length. The red-black Kabsch sweeps this replaces had not
    # converged on 256 shapes after their 2,000 sweeps (and on a bent block's 512 shapes the
    # shared base was still 0.2 off; Newton's method: 5 steps).
    from mocapclean.geodesic.blend import rotation_matrix
    from mocapclean.geodesic.placement import placed_curve

    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 4.0))
    shape = bend(V, [np.pi / 4], direction=0)[0]
    rng = np.random.default_rng(3)
    # Rotations along a random bridge (up to 0.5 radians per axis) and random shifts, ends fixed.
    walk = np.cumsum(rng.normal(size=(shapes, 3)), axis=0)
    walk -= walk[0] + np.linspace(0.0, 1.0, shapes)[:, None] * (walk[-1] - walk[0])
    angles = 0.5 * walk / max(np.abs(walk).max(), 1e-12)
    shifts = rng.normal(scale=0.3, size=(shapes, 1, 3))
    shifts[[0, -1]] = 0.0
    copies = np.einsum("tab,nb->tna", rotation_matrix(angles), shape) + shifts
    masses = geo.vertex_masses(V, F)
    placed = placed_curve(copies, masses, bend(V, [0.0, np.pi / 4], direction=0))
    assert np.array_equal(placed[[0, -1]], copies[[0, -1]])
    assert np.abs(placed - shape).max() < 1e-9 * np.ptp(shape)


def test_kinetic_rotation_derivatives_match_finite_differences():
    # Gradient and Hessian blocks of the placement's rotation energy by R_j <- R_j exp(delta_j^),
    # at random rotations and cross-moments (central differences; measured 3e-11 and 3e-8).
    from mocapclean.geodesic.blend import rotation_matrix
    from mocapclean.geodesic.placement import _kinetic_derivatives, _kinetic_energy

    rng = np.random.default_rng(5)
    N = 6
    R = rotation_matrix(rng.normal(scale=0.7, size=(N, 3)))
    R[[0, -1]] = np.eye(3)
    X = rng.normal(size=(N - 1, 3, 3))
    gradient, diagonal, upper = _kinetic_derivatives(R, X)

    def energy(delta):  # delta (N - 2, 3)
        moved = R.copy()
        moved[1:-1] = R[1:-1] @ rotation_matrix(delta)
        return _kinetic_energy(moved, X)

    h, unit = 1e-5, np.eye(3 * (N - 2)).reshape(-1, N - 2, 3)
    numeric = np.array([(energy(h * e) - energy(-h * e)) / (2 * h) for e in unit]).reshape(N - 2, 3)
    assert np.allclose(gradient, numeric, rtol=0, atol=1e-8 * np.abs(numeric).max())
    h = 1e-4
    hessian = np.array(
        [
            [
                (energy(h * (a + b)) - energy(h * (a - b)) - energy(h * (b - a)) + energy(-h * (a + b))) / (4 * h * h)
                for b in unit
            ]
            for a in unit
        ]
    ).reshape(N - 2, 3, N - 2, 3)
    scale = np.abs(hessian).max()
    for j in range(N - 2):
        assert np.allclose(diagonal[j], hessian[j, :, j], rtol=0, atol=1e-6 * scale)
        if j + 1 < N - 2:
            assert np.allclose(upper[j], hessian[j, :, j + 1], rtol=0, atol=1e-6 * scale)
