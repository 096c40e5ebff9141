"""Geodesics in shape space: rigid copies, the bending block, averaging variants, reduced vs full order."""

import numpy as np
import pytest

from mocapclean.energy import MeshTopology
from mocapclean.energy import geometry as geo
from mocapclean.geodesic.geodesic import (
    geodesic,
    geodesics,
    path_energy_and_length,
    refinement_levels,
    registered_error,
)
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


def test_subspace_has_the_requested_size_after_the_chains_turn_dependent(block):
    # Inverse iteration turns each chain toward the lowest modes: its own iterates stop adding
    # columns at 23 here (18 on the finger); continued from their newest orthonormal columns the
    # chains give all 60.
    poses, topology, _ = block
    basis = geodesic_subspace(poses, topology, size=60)
    assert basis.dim == 60
    assert np.allclose(basis.basis.T @ basis.basis, np.eye(60), atol=1e-10)
    assert basis.sources.count("krylov") == 60 - basis.sources.index("krylov")


@pytest.mark.parametrize("averaging", ["asymmetric", "symmetric"])
@pytest.mark.parametrize("end", [0, 1])
def test_subspace_holds_the_interpolation_where_it_leaves_each_end(block, averaging, end):
    # The linearized deformations are the derivatives of the elastic interpolation of the two
    # poses at its ends (von Tycowicz et al. 2015): its first step from either end lies in the
    # span (modulo the rigid motion the average leaves free). Measured 1.3e-5 and 1.6e-5 with 5
    # vectors at t = 1e-4 (O(t)); 0.22 and 0.18 for H_0^{-1} d2 E(x_0, x_1), the force of the
    # deformation to the other pose answered linearly, which left the geodesic 2.1% long.
    from mocapclean.flow.averaging import elastic_average
    from mocapclean.geodesic.subspace import _rigid_modes

    poses, topology, F = block
    basis = geodesic_subspace(poses, topology, size=5, averaging=averaging)
    assert basis.sources.count("linearized") == 2
    t = 1e-4
    weights = np.array([1.0 - t, t])[:: 1 if end == 0 else -1]
    step = (
        elastic_average(poses, weights, topology=topology, averaging=averaging, tolerance=1e-20) - poses[end]
    ).ravel()
    rigid = _rigid_modes(poses[end], geo.vertex_masses(poses[end], F))
    span, _ = np.linalg.qr(np.hstack([basis.basis, rigid]))
    assert np.linalg.norm(step - span @ (span.T @ step)) < 1e-3 * np.linalg.norm(step)


def test_rigid_copy_has_zero_energy(block):
    poses, topology, _ = block
    moved = poses[0] @ _rotation([1.0, 2.0, 0.5], 1.2).T + [0.3, -2.0, 1.0]
    result = geodesic(poses[0], moved, topology=topology, shapes=6)
    chord = np.linspace(0, 1, 6)[:, None, None]
    interpolation, _ = path_energy_and_length((1 - chord) * poses[0] + chord * moved, topology)
    assert result.converged.all()
    assert result.energy[0] < 1e-6 * interpolation  # the stopping rule, not rounding, sets the level


@pytest.fixture(scope="module")
def block_geodesics(block):
    poses, topology, _ = block
    # insert=3: one level of 5 shapes (the default, 2, refines 3 -> 5).
    common = dict(topology=topology, shapes=5, insert=3)
    bases = {
        averaging: geodesic_subspace(poses, topology, size=14, averaging=averaging)
        for averaging in ("asymmetric", "symmetric")
    }
    return {
        "asymmetric": geodesic(poses[0], poses[1], averaging="asymmetric", basis=bases["asymmetric"], **common),
        "symmetric": geodesic(poses[0], poses[1], averaging="symmetric", basis=bases["symmetric"], **common),
        "full": geodesic(poses[0], poses[1], averaging="asymmetric", full_order=True, **common),
        "full symmetric": geodesic(poses[0], poses[1], averaging="symmetric", full_order=True, **common),
        "flow": geodesic(
            poses[0], poses[1], averaging="asymmetric", method="flow", basis=bases["asymmetric"], **common
        ),
    }


def test_bending_geodesic_beats_interpolation_and_decreases(block, block_geodesics):
    poses, topology, _ = block
    chord = np.linspace(0, 1, 5)[:, None, None]
    interpolation, _ = path_energy_and_length((1 - chord) * poses[0] + chord * poses[1], topology)
    for name, result in block_geodesics.items():
        assert result.converged.all(), name
        assert result.energy[0] < 0.9 * interpolation, name
    for result in block_geodesics.values():
        assert np.allclose(result.points[0, [0, -1]], poses)


def test_newton_iteration_computes_the_limit_of_the_flow(block, block_geodesics):
    _, _, F = block
    newton, flow = block_geodesics["asymmetric"], block_geodesics["flow"]
    assert newton.converged.all() and flow.converged.all()
    # Both stop at the same rule (squared residual below 1e-8 per degree of freedom), each on its
    # own side of the fixed point: measured 8.6e-6 apart; a different curve would be ~1e-3 away
    # (the symmetric geodesic) or ~1e-1 (the interpolation).
    assert registered_error(newton.points[0], flow.points[0], geo.vertex_masses(flow.points[0, 0], F)) < 1e-4
    # The flow needs many more evaluations than the Newton iteration's few per level (measured 4:
    # the Jacobian of F is computed, not approximated by the metric, which took 13-25).
    assert sum(newton.steps) <= 8 and sum(newton.steps) < sum(flow.steps)


def test_three_shapes_are_the_elastic_average_of_the_ends(block):
    # One interior shape: Newton's steps descend its averaging energy (10) to the flow's fixed
    # point, the reduced average of the two ends.
    poses, topology, F = block
    basis = geodesic_subspace(poses, topology, size=14)
    newton = geodesic(poses[0], poses[1], topology=topology, shapes=3, basis=basis)
    flow = geodesic(poses[0], poses[1], topology=topology, shapes=3, basis=basis, method="flow")
    assert newton.converged.all() and flow.converged.all()
    assert registered_error(newton.points[0], flow.points[0], geo.vertex_masses(flow.points[0, 0], F)) < 1e-5


def test_jacobian_of_the_asymmetric_residual_matches_finite_differences(block, block_geodesics):
    from mocapclean.geodesic.reduced import ReducedCurveSpace

    poses, topology, _ = block
    basis = geodesic_subspace(poses, topology, size=14)
    n, d = topology.n_vertices, basis.dim
    space = ReducedCurveSpace(topology.elements, np.arange(n), basis)
    q = (block_geodesics["asymmetric"].points[0] - basis.reference).reshape(5, -1) @ basis.basis
    rng = np.random.default_rng(0)
    q[1:-1] += 1e-3 * rng.normal(size=(3, d))  # off the solution
    diagonal, lower, upper = (block[0] for block in space.jacobian(q[None]))
    eps = 1e-6
    base = space.evaluate(q[None], False)[2][0]
    for j in range(3):
        shifted = np.repeat(q[None], d, axis=0)
        shifted[:, j + 1] += eps * np.eye(d)
        columns = (space.evaluate(shifted, False)[2] - base) / eps  # (d, 3, d): by direction, shape, row
        for i, exact in (
            (j, diagonal[j]),
            (j + 1, lower[j + 1] if j < 2 else None),
            (j - 1, upper[j - 1] if j > 0 else None),
        ):
            if exact is not None:
                numeric = columns[:, i].T
                assert np.linalg.norm(exact - numeric) < 1e-4 * np.linalg.norm(numeric), (i, j)


def test_cubature_of_several_geodesics_jitters_each_alike(block):
    from mocapclean.geodesic.cubature import geodesic_cubature

    poses, topology, _ = block
    basis = geodesic_subspace(poses, topology, size=14)
    kwargs = dict(spacings=np.array([0.5, 0.25]), samples=8)
    # Every geodesic's training pairs take the same relative jitter: the second one used to get the
    # first one's jitter vectors as its size (a bezier --energy cubature level failed).
    pair = geodesic_cubature(poses[[0, 1]], poses[[1, 0]], basis, topology, **kwargs)
    for weights in (pair.edge_weights, pair.face_weights, pair.hinge_weights):
        assert weights.size > 0 and np.all(weights > 0)


def test_cubature_energy_gives_the_same_geodesic(block, block_geodesics):
    poses, topology, F = block
    basis = geodesic_subspace(poses, topology, size=14)
    cubature = geodesic(poses[0], poses[1], topology=topology, shapes=5, basis=basis, energy="cubature")
    full = block_geodesics["asymmetric"]
    chosen = len(cubature.cubature.edges) + len(cubature.cubature.faces) + len(cubature.cubature.hinges)
    assert cubature.converged.all() and chosen < len(topology.edges) + len(topology.faces) + len(topology.hinges)
    # Measured 2.7e-5 in length and 3.6e-5 relative L2 on this small block (the fit keeps most of
    # its elements; on the finger it keeps 871 of 16,000 and the length is 1.6% off, see docs/method.md).
    assert abs(cubature.length[0] - full.length[0]) < 1e-3 * full.length[0]
    assert registered_error(cubature.points[0], full.points[0], geo.vertex_masses(full.points[0, 0], F)) < 1e-3


def test_symmetric_geodesic_decreases_the_energy_of_interpolation_monotonically(block_geodesics):
    # The symmetric residual's globalized iteration backtracks on (4): it never increases it there.
    history = block_geodesics["symmetric"].energy_history[0]
    descent = history[: 1 + np.argmax(np.diff(history) > 0)] if np.any(np.diff(history) > 0) else history
    assert len(descent) > 2 and np.all(np.diff(descent) <= 1e-12 * history[0])


def test_symmetric_and_asymmetric_geodesics_agree(block, block_geodesics):
    _, _, F = block
    a, s = block_geodesics["asymmetric"].points[0], block_geodesics["symmetric"].points[0]
    masses = geo.vertex_masses(s[0], F)
    # Measured 3.0e-3 on this coarse 58-vertex block bent by 60 degrees, as at full order (3.0e-3
    # for 5 shapes, 3.2e-3 for 9, with the residual at 1e-12): the two definitions differ that much
    # here, it is no convergence or reduction error (Table 2: 5.2e-5 on the paper's finer block).
    assert registered_error(a, s, masses) < 5e-3
    full = registered_error(block_geodesics["full"].points[0], block_geodesics["full symmetric"].points[0], masses)
    assert abs(registered_error(a, s, masses) - full) < 0.1 * full


def test_symmetric_and_asymmetric_geodesics_are_as_close_as_table_2s(block, block_geodesics):
    # Table 2's lengths of the (10)- and (1)-geodesics differ by 0.87% (bending block), 0.23%
    # (centaur) and 5.8% (elephant); its L2 ratio divides by the norm of the positions, so it
    # depends on where the shapes sit (the paper does not say) and the length is the comparable
    # measure. Measured here 0.25% (0.26% and 0.20% on blocks of 34 and 128 vertices).
    _, _, F = block
    a, s = block_geodesics["asymmetric"], block_geodesics["symmetric"]
    assert 0.0 < a.length[0] / s.length[0] - 1.0 < 0.0087 * 0.5
    # The same two curves 10 block heights along the axis: the same shapes, the ratio 17x
    # smaller (measured 3.0e-3 -> 1.7e-4).
    masses = geo.vertex_masses(s.points[0, 0], F)
    near = registered_error(a.points[0], s.points[0], masses)
    far = registered_error(a.points[0] + [0.0, 0.0, 40.0], s.points[0] + [0.0, 0.0, 40.0], masses)
    assert far < 0.1 * near


def test_symmetric_geodesic_is_a_critical_point_of_the_energy():
    # 9 shapes on a 66-vertex block: the "second difference times metric" preconditioner that the
    # symmetric iteration had before stalled here after 64 iterations (J + J^T: 19 iterations
    # with the earlier linearized deformations, 9 with those of (1)).
    from tests.shapes import ProjectedCurves

    V, F = box_mesh(segments=(2, 2, 7), size=(1.0, 1.0, 4.0))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)
    topology = MeshTopology.from_triangles(F, len(V))
    basis = geodesic_subspace(poses, topology, size=14, averaging="symmetric")
    result = geodesic(poses[0], poses[1], topology=topology, shapes=9, basis=basis, averaging="symmetric")
    assert result.converged.all() and sum(result.steps) <= 30
    # The full-order evaluation, projected, agrees: the reduced gradient of (4) is at the stopping rule.
    space = ProjectedCurves(topology.elements, basis)
    q = (result.points - basis.reference).reshape(1, 9, -1) @ basis.basis
    _, _, gradient = space.evaluate(q, True)
    assert (gradient**2).sum() < 1e-8 * gradient.size


def test_symmetric_and_asymmetric_geodesics_approach_each_other_on_finer_meshes(block, block_geodesics):
    # A discretization difference shrinks as the mesh is refined. Measured on this block bent by
    # 60 degrees, 5 shapes, 14 vectors: 3.0e-3 (58 vertices), 2.3e-3 (128), 1.9e-3 (226), 1.5e-3
    # (506): slowly, far from Table 2's 1.4e-5 to 5.2e-5 (see docs/method.md).
    _, _, F = block
    coarse = registered_error(
        block_geodesics["asymmetric"].points[0],
        block_geodesics["symmetric"].points[0],
        geo.vertex_masses(block_geodesics["symmetric"].points[0, 0], F),
    )
    V, F = box_mesh(segments=(3, 3, 9), size=(1.0, 1.0, 4.0))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)
    topology = MeshTopology.from_triangles(F, len(V))
    a, s = (
        geodesic(
            poses[0],
            poses[1],
            averaging=averaging,
            topology=topology,
            shapes=5,
            basis=geodesic_subspace(poses, topology, size=14, averaging=averaging),
        )
        for averaging in ("asymmetric", "symmetric")
    )
    assert a.converged.all() and s.converged.all()
    fine = registered_error(a.points[0], s.points[0], geo.vertex_masses(s.points[0, 0], F))
    assert fine < 0.85 * coarse


@pytest.mark.parametrize("averaging", ["asymmetric", "symmetric"])
def test_reduced_and_full_order_geodesics_agree(block, block_geodesics, averaging):
    _, _, F = block
    reduced = block_geodesics[averaging]
    full = block_geodesics["full" if averaging == "asymmetric" else "full symmetric"]
    # The bar (the paper's on the finger): lengths within 0.1%. Measured 2.9e-5 (10) and
    # 8.9e-6 (1) with 14 vectors; and 4.8e-5 and 3.9e-5 relative L2 after registration.
    assert full.converged.all() and reduced.converged.all()
    assert abs(reduced.length[0] - full.length[0]) < 1e-3 * full.length[0]
    assert registered_error(reduced.points[0], full.points[0], geo.vertex_masses(full.points[0, 0], F)) < 2e-4


def test_bad_input_is_refused(block):
    poses, topology, _ = block
    from mocapclean.errors import InputError

    with pytest.raises(InputError):
        geodesic(poses[0], poses[1][:-1], topology=topology, shapes=4)
    with pytest.raises(InputError):
        geodesic(poses[0], poses[1], topology=topology, shapes=1)
    with pytest.raises(InputError):
        geodesic(poses[0], poses[1], topology=topology, shapes=4, averaging="mean")
    with pytest.raises(InputError):
        geodesic(poses[0], poses[1], topology=topology, shapes=4, energy="mean")
    with pytest.raises(InputError):
        geodesic(poses[0], poses[1], topology=topology, shapes=4, energy="ghost", ghost_vertices=2)


@pytest.mark.parametrize("symmetric", [True, False])
def test_block_tridiagonal_solve_matches_a_dense_solve(symmetric):
    from mocapclean.linalg import block_tridiagonal_solve

    rng = np.random.default_rng(3)
    G, J, r = 2, 5, 3
    A = rng.normal(size=(G, J * r, J * r))
    band = np.abs(np.subtract.outer(np.arange(J * r) // r, np.arange(J * r) // r)) <= 1
    # SPD or, for the general solve, non-symmetric and diagonally dominant; block tridiagonal.
    A = (A @ np.swapaxes(A, 1, 2) if symmetric else A) * band + J * r * np.eye(J * r)
    blocks = A.reshape(G, J, r, J, r).transpose(0, 1, 3, 2, 4)
    diagonal = blocks[:, np.arange(J), np.arange(J)]
    upper = blocks[:, np.arange(J - 1), np.arange(1, J)]
    lower = None if symmetric else blocks[:, np.arange(1, J), np.arange(J - 1)]
    b = rng.normal(size=(G, J, r))
    x = block_tridiagonal_solve(diagonal, upper, b, lower=lower)
    assert np.allclose(x.reshape(G, -1), np.linalg.solve(A, b.reshape(G, -1, 1))[..., 0], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("ghost_vertices", [113, 130, 150])
def test_ghost_energy_gives_nearly_the_same_geodesic(ghost_vertices):
    V, F = box_mesh(segments=(4, 4, 12), size=(1.0, 1.0, 4.0))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)
    topology = MeshTopology.from_triangles(F, len(V))
    basis = geodesic_subspace(poses, topology, size=14)
    full = geodesic(poses[0], poses[1], topology=topology, shapes=5, basis=basis)
    assert full.evaluation == "fine"  # 'auto' on a small mesh
    ghost = geodesic(
        poses[0], poses[1], topology=topology, shapes=5, basis=basis, energy="ghost", ghost_vertices=ghost_vertices
    )
    assert ghost.evaluation == "ghost" and ghost.converged.all()
    assert abs(ghost.ghost.n_vertices - ghost_vertices) <= 2
    # Measured on this 226-vertex block, ghosts of 114, 131 and 150 vertices: 5.2e-3, 4.5e-5 and
    # 1.8e-4 in length, 1.3e-3, 1.0e-3 and 0.9e-3 relative L2 (the error depends on the collapse).
    assert abs(ghost.length[0] - full.length[0]) < 1e-2 * full.length[0]
    assert registered_error(ghost.points[0], full.points[0], geo.vertex_masses(full.points[0, 0], F)) < 2.5e-3
    assert np.array_equal(ghost.points[0, [0, -1]], poses)


def test_exact_newton_steps_reach_the_same_geodesic(block, block_geodesics):
    # The rescue of stalled curves: Newton's steps on the exact Jacobian, no hand-over.
    from mocapclean.geodesic.newton import solve_curves
    from mocapclean.geodesic.reduced import ReducedCurveSpace

    poses, topology, _ = block
    basis = geodesic_subspace(poses, topology, size=14)
    space = ReducedCurveSpace(topology.elements, np.arange(topology.n_vertices), basis)
    solved = (block_geodesics["asymmetric"].points[0] - basis.reference).reshape(5, -1) @ basis.basis
    t = np.linspace(0.0, 1.0, 5)[:, None]
    chord = (1.0 - t) * solved[0] + t * solved[-1]
    default = solve_curves(space, chord[None], symmetric=False, tolerance=1e-8)
    # 1e-13: Newton's steps on the single-precision Jacobian level off at 6e-15 here.
    exact = solve_curves(space, chord[None], symmetric=False, tolerance=1e-13, definite=False, handover=0.0)
    assert default.converged.all() and exact.converged.all()

    # (10) is blind to a rigid motion of the averaged shape, so near-rigid directions of the
    # reduced space are soft and the stopping rule leaves up to 0.5 degrees of rotation in the
    # states (a full-order geodesic is 1.6 degrees away): compare the shapes after registration.
    # Measured 5.5e-6 (default) and 3.1e-6 (the geodesic of the fixture).
    def shapes(states):
        return basis.reference + (states @ basis.basis.T).reshape(len(states), -1, 3)

    masses = geo.vertex_masses(poses[0], topology.faces)
    assert registered_error(shapes(default.states[0]), shapes(exact.states[0]), masses) < 5e-5
    assert registered_error(block_geodesics["asymmetric"].points[0], shapes(exact.states[0]), masses) < 5e-5


def test_a_batch_solves_each_curve_as_if_alone(block):
    # Every decision of the iteration (the blend's masses, damping, hand-over, stalls, the
    # iteration budget) is a curve's own: batching geodesics (a Bezier level) changes none of
    # them. A batch and a lone solve differ only by rounding (BLAS sums in another order on
    # another CPU), which single-precision Jacobians carry into the soft directions: most into
    # the rigid ones that (10) leaves free (hence a loose raw bound), little after a rigid fit of
    # each shape. A borrowed decision (another curve's blend masses) moves a curve by about 6e-3,
    # far above both bounds.
    _, topology, _ = block
    V, _ = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 4.0))
    directions = np.array([[1.0, 0, 0], [0, 1.0, 0], [1.0, 1.0, 0] / np.sqrt(2)])
    firsts = bend(V, [np.pi / 3, np.pi / 4, np.pi / 6], direction=directions)
    lasts = bend(V, [0.0, 0.0, 0.0], direction=directions)
    basis = geodesic_subspace(np.concatenate([firsts, lasts]), topology, size=16)
    common = dict(topology=topology, shapes=6, basis=basis)
    together = geodesics(firsts, lasts, **common)
    assert together.converged.all()
    alone = [geodesics(firsts[g : g + 1], lasts[g : g + 1], **common) for g in range(3)]
    assert len({result.steps for result in alone}) > 1  # the curves differ in their iterations
    masses = geo.vertex_masses(V, topology.faces)
    for g, result in enumerate(alone):
        assert np.allclose(result.points[0], together.points[g], rtol=0, atol=1e-3 * np.ptp(V))
        assert registered_error(result.points[0], together.points[g], masses) < 1e-5


class _NoZeroSpace:
    """A two-shape curve space whose residual ``F = (q_1^2 + 1, q_2)`` has no zero: ``|F|^2`` has a minimum of 1."""

    full_order = False

    def __init__(self):
        self.evaluations = 0

    def evaluate(self, states, symmetric):
        self.evaluations += 1
        q = states[:, 1:-1, 0]
        F = np.stack([q[:, 0] ** 2 + 1.0, q[:, 1]], axis=1)[..., None]
        return np.einsum("gir,gir->g", F, F), np.zeros(len(states)), F

    def jacobian(self, states, *, curvature=True, definite=True):
        q = states[:, 1:-1, 0]
        diagonal = np.stack([2.0 * q[:, 0], np.ones(len(q))], axis=1)[..., None, None]
        return diagonal, np.zeros_like(diagonal), np.zeros_like(diagonal)


def test_a_stalled_accelerated_iteration_stops_instead_of_repeating_its_step():
    # Near q_1 = 0 Newton's step on F_1 is far uphill: the accelerated iteration falls back to the
    # best curve, and from there its plain step (no history, the same matrix) would be the same
    # trial again. A matrix built at the best curve and such a step: the curve has stalled (11
    # evaluations, 8 iterations; 15 and 10 when it repeated the step until the stall count).
    from mocapclean.geodesic.newton import solve_curves

    space = _NoZeroSpace()
    result = solve_curves(space, np.array([[[0.0], [10.0], [3.0], [0.0]]]), symmetric=False, tolerance=1e-8)
    assert not result.converged[0]
    assert result.ratio[0] == pytest.approx(0.5, rel=1e-2)  # at the minimum of |F|^2 / 2
    assert result.iterations <= 8 and space.evaluations <= 11


class _LinearSpace:
    """A two-shape curve space with ``F = 2 q`` and the matrix ``4``: each plain step halves ``q``."""

    full_order = False

    def __init__(self):
        self.jacobians = 0

    def evaluate(self, states, symmetric):
        F = 2.0 * states[:, 1:-1]
        return np.einsum("gir,gir->g", F, F), np.zeros(len(states)), F

    def jacobian(self, states, *, curvature=True, definite=True):
        self.jacobians += 1
        diagonal = np.full(states[:, 1:-1].shape + (1,), 4.0)
        return diagonal, np.zeros_like(diagonal), np.zeros_like(diagonal)


@pytest.mark.parametrize("start, jacobians", [(1e-3, 1), (1.0, 5)])
def test_a_curve_that_starts_close_to_its_solution_takes_one_matrix(start, jacobians):
    # Within 1e4 times the tolerance (a fine level refined from a converged coarser one: a Bezier
    # curve's auxiliary geodesics) the accelerated iteration alone converges, on one matrix; from
    # further away the globalized steps build one each until the residual has dropped 100x, and
    # the hand-over one more (5 here; 5 from close too, before).
    from mocapclean.geodesic.newton import solve_curves

    space = _LinearSpace()
    result = solve_curves(space, np.array([[[0.0], [start], [-start], [0.0]]]), symmetric=False, tolerance=1e-8)
    assert result.converged.all()
    assert space.jacobians == jacobians
