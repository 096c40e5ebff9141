"""Reduced-order flow (paper, section 6) against the full-order flow, and its building blocks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mocapclean.energy import MeshTopology, combine_targets, rest_targets
from mocapclean.errors import InputError
from mocapclean.flow.curve import segment_energies
from mocapclean.flow.flow import smoothing_flow
from mocapclean.reduce.ghost import ghost_mesh
from mocapclean.reduce.model import ReducedModel
from mocapclean.reduce.problem import SymmetricTerms
from mocapclean.reduce.subspace import augmentation, pca_subspace
from shapes import bending_block, bent_mesh_sequence, sample_mesh


def _diagonal(points):
    return float(np.linalg.norm(np.ptp(points[0], axis=0)))


def _registered_error(a, b):
    """Largest vertex distance per frame after the best rigid fit (the energy is rigid-invariant,
    so the averages are defined up to a rigid motion; the paper registers shapes the same way)."""
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(np.einsum("tni,tnj->tij", a, b))
    U[:, :, -1] *= np.sign(np.linalg.det(U @ Vt))[:, None]
    return np.linalg.norm(a @ (U @ Vt) - b, axis=2).max(axis=1)


def _length(points, topology):
    return float(np.sqrt(segment_energies(points, topology.elements)).sum())


def _central_differences(function, x, h, *, axis):
    """``(function(x + h e) - function(x - h e)) / 2h`` along each unit vector ``e`` of the last axis of ``x``,
    stacked on ``axis``."""
    return np.stack([(function(x + h * e) - function(x - h * e)) / (2 * h) for e in np.eye(x.shape[-1])], axis=axis)


@pytest.fixture(scope="module")
def block():
    return bending_block(31)


@pytest.fixture(scope="module")
def cow():
    V, F = sample_mesh()
    return bent_mesh_sequence(V, F, 22)


@pytest.fixture(scope="module")
def small_cow():
    """The scanned cow coarsened to ~700 vertices, so the full-order oracle stays affordable."""
    V, F = sample_mesh()
    coarse = ghost_mesh(V, MeshTopology.from_triangles(F, len(V)), target_vertices=700)
    return bent_mesh_sequence(V[coarse.vertices], coarse.topology.faces, 20)


def test_subspace_represents_every_frame_exactly(block):
    points, _ = block
    subspace = pca_subspace(points)
    assert 10 <= subspace.dim <= 30
    U = subspace.basis
    assert np.allclose(U.T @ U, np.eye(subspace.dim), atol=1e-12)
    e = augmentation(subspace, points).reshape(len(points), -1)
    assert np.abs(e @ U).max() < 1e-12
    model = ReducedModel(
        topology=block[1], subspace=subspace, ghost=ghost_mesh(subspace.reference, block[1]), cubature=None
    )
    solver = model.solver_for(points)
    assert solver.dim == subspace.dim + 1
    assert np.abs(solver.decode(solver.encode(points)) - points).max() < 1e-9 * _diagonal(points)
    shared = ReducedModel(block[1], subspace, model.ghost, None, augment=False).solver_for(points)
    assert shared.dim == subspace.dim


def test_edge_vectors_are_the_decoded_frames_corner_differences(block):
    """The core's edge vectors, element- or frame-major, with the per-frame augmentation, are the
    differences of the decoded frames' element corners."""
    from mocapclean.energy import KINDS
    from mocapclean.reduce.kernel import KIND_GROUPS, ElementVectors

    points, topology = block
    subspace = pca_subspace(points)
    aug = augmentation(subspace, points)
    n, d = subspace.reference.shape[0], subspace.dim
    vectors = ElementVectors(topology.elements, subspace.basis.reshape(n, 3, d), subspace.reference, aug)
    frames = np.array([4, 1, 7])
    states = np.random.default_rng(5).standard_normal((len(frames), d + 1))
    X = subspace.decode(states[:, :d]) + states[:, d, None, None] * aug[frames]
    by_element = vectors.vectors(states, frames, by_element=True)
    by_frame = vectors.vectors(states, frames)
    for kind in KINDS:
        index = kind.index(topology.elements)
        for a, name in enumerate(KIND_GROUPS[kind.name], start=1):
            expected = (X[:, index[:, a]] - X[:, index[:, 0]]).transpose(2, 0, 1)  # (3, B, k)
            assert np.abs(by_frame[name] - expected).max() < 1e-12
            assert np.abs(by_element[name] - expected.transpose(0, 2, 1)).max() < 1e-12


def test_ghost_is_a_subset_and_the_restricted_basis_matches(cow):
    points, topology = cow
    model = ReducedModel.from_curve(points, topology, ghost_vertices=1000, energy="ghost")
    ghost = model.ghost
    assert 900 <= ghost.n_vertices <= 1100 and ghost.n_vertices < topology.n_vertices
    assert np.all(np.diff(ghost.vertices) > 0) and ghost.vertices[-1] < topology.n_vertices
    assert len(ghost.topology.nonmanifold_edges) == 0
    assert np.array_equal(np.unique(ghost.topology.faces), np.arange(ghost.n_vertices))
    solver = model.solver_for(points)
    # Same reduced coordinates on both meshes: the ghost positions are the fine ones at its vertices
    # (measured in the solver's unit).
    states = solver.encode(points) + 0.01 * np.random.default_rng(1).standard_normal((len(points), solver.dim))
    assert np.abs(solver.unit * solver.positions(states) - solver.decode(states)[:, ghost.vertices]).max() < 1e-12


def test_small_meshes_are_their_own_ghost(block):
    points, topology = block
    ghost = ghost_mesh(points[0], topology, target_vertices=1250)
    assert ghost.topology is topology and np.array_equal(ghost.vertices, np.arange(topology.n_vertices))


def test_ghost_of_flat_regions_has_no_slivers():
    from mocapclean.reduce import ghost as ghosts
    from shapes import bend, box_mesh

    V, F = box_mesh(segments=(20, 20, 60), size=(1.0, 1.0, 3.0))
    bent = bend(V, [np.pi / 3], direction=0)[0]
    topology = MeshTopology.from_triangles(F, len(V))
    # The plain quadric collapse of this bent box leaves a sliver (measured 8.4e-4 of the mean area) ...
    index, _, faces = ghosts._collapse(bent, topology, 400, planar=False)
    assert ghosts._sliver_ratio(bent[index], faces) < ghosts._SLIVER
    # ... which the ghost mesh collapses again with the planar term.
    ghost = ghost_mesh(bent, topology, target_vertices=400)
    assert ghosts._sliver_ratio(bent[ghost.vertices], ghost.topology.faces) >= ghosts._SLIVER
    assert abs(ghost.n_vertices - 400) < 40


def _compare(points, topology, model, steps):
    reduced = smoothing_flow(points, topology=topology, solver=model.solver_for(points), steps=steps, tau=0.5)
    full = smoothing_flow(points, topology=topology, steps=steps, tau=0.5)
    assert reduced.converged.all() and full.converged.all()
    length_full = _length(full.points, topology)
    # The flow must have moved the curve, or the comparison says nothing.
    assert _length(points, topology) - length_full > 1e-3 * length_full
    assert abs(_length(reduced.points, topology) - length_full) < 1e-3 * length_full
    assert _registered_error(reduced.points, full.points).max() < 1e-3 * _diagonal(points)


def test_reduced_flow_matches_full_order_on_the_bending_block(block):
    points, topology = block
    _compare(points, topology, ReducedModel.from_curve(points, topology, energy="ghost"), steps=2)


@pytest.mark.slow
def test_reduced_flow_on_a_ghost_matches_full_order_on_a_scanned_mesh(small_cow):
    points, topology = small_cow
    model = ReducedModel.from_curve(points, topology, ghost_vertices=300, energy="ghost")
    assert model.ghost.n_vertices < 0.5 * topology.n_vertices
    _compare(points, topology, model, steps=1)


def test_geodesic_energy_decreases_monotonically(block):
    points, topology = block
    solver = ReducedModel.from_curve(points, topology).solver_for(points)
    result = smoothing_flow(points, topology=topology, solver=solver, steps=5, tau=0.2)
    energy = result.history["geodesic_energy"]
    assert np.all(np.diff(energy) < 0)


def test_symmetric_average_is_stationary(block):
    points, topology = block
    solver = ReducedModel.from_curve(points, topology).solver_for(points)
    states = solver.encode(points)
    X = solver.positions(states)
    frames = np.arange(1, len(points) - 1)
    neighbours = np.stack([frames - 1, frames, frames + 1], axis=1)
    weights = np.tile([0.25, 0.5, 0.25], (frames.size, 1))
    targets = combine_targets(rest_targets(X, solver.elements).take(neighbours), weights)
    symmetric = SymmetricTerms(X[neighbours], weights)
    result = solver.minimize(targets, states[frames], frames=frames, symmetric=symmetric)
    assert result.converged.all()
    # Central differences of the objective in reduced coordinates vanish at the solution.
    h = 1e-6

    def energy(q):
        return solver._energy(q, frames, targets, symmetric)

    slopes = _central_differences(energy, result.states, h, axis=1)
    start = _central_differences(energy, states[frames], h, axis=1)
    assert np.abs(slopes).max() < 1e-4 * np.abs(start).max()
    assert np.all(energy(result.states) < energy(states[frames]))


def test_bfgs_reaches_the_newton_solution(block):
    points, topology = block
    model = ReducedModel.from_curve(points, topology)
    newton = smoothing_flow(points, topology=topology, solver=model.solver_for(points), steps=1)
    bfgs = smoothing_flow(points, topology=topology, solver=model.solver_for(points, method="bfgs"), steps=1)
    assert bfgs.converged.all()
    assert np.abs(bfgs.points - newton.points).max() < 1e-5 * _diagonal(points)


def test_cubature_is_a_weighted_subset_of_the_ghost_elements(block):
    points, topology = block
    cubature = ReducedModel.from_curve(points, topology, energy="cubature")
    elements, vertices = cubature.evaluation
    assert len(elements.hinges) < len(topology.hinges)
    assert max(cubature.cubature.errors.values()) <= cubature.parameters["cubature_tolerance"]
    assert np.all(elements.hinge_weights > 0) and len(vertices) == elements.n_vertices
    # A chosen element stands in for others, never for more elements than the kind has (flat
    # hinges' noise-level force columns once came out with weights near 1e16).
    for kind in ("edges", "faces", "hinges"):
        weights = getattr(
            cubature.cubature, {"edges": "edge_weights", "faces": "face_weights", "hinges": "hinge_weights"}[kind]
        )
        assert weights.max() < len(getattr(topology, kind))


def test_cubature_flow_matches_full_order_on_the_bending_block(block):
    points, topology = block
    _compare(points, topology, ReducedModel.from_curve(points, topology, energy="cubature"), steps=2)


@pytest.mark.slow
def test_cubature_flow_matches_full_order_on_a_scanned_mesh(small_cow):
    points, topology = small_cow
    model = ReducedModel.from_curve(points, topology, ghost_vertices=300, energy="cubature")
    elements, _ = model.evaluation
    assert len(elements.hinges) < 0.5 * len(model.ghost.topology.hinges)
    _compare(points, topology, model, steps=1)


@pytest.mark.parametrize("energy", ["ghost", "cubature"])
def test_reduced_gradient_and_hessian_match_finite_differences(block, energy):
    points, topology = block
    solver = ReducedModel.from_curve(points, topology, energy=energy).solver_for(points)
    states = solver.encode(points)
    X = solver.positions(states)
    frames = np.arange(1, len(points) - 1)
    neighbours = np.stack([frames - 1, frames, frames + 1], axis=1)
    averages = combine_targets(
        rest_targets(X, solver.elements).take(neighbours), np.tile([0.25, 0.5, 0.25], (frames.size, 1))
    )
    q = states[frames] + 1e-3 * np.random.default_rng(0).standard_normal((frames.size, solver.dim))
    _, _, gradient, _ = solver._derivatives(q, frames, averages, None, hessian=False)

    def energy_of(s):
        return solver._energy(s, frames, averages, None)

    h = 1e-6
    slopes = _central_differences(energy_of, q, h, axis=1)
    assert np.abs(slopes - gradient).max() < 1e-6 * np.abs(gradient).max()
    # At zero residual (each frame its own rest shape) Gauss-Newton is the exact Hessian.
    own = rest_targets(X[frames], solver.elements)
    _, _, _, hessian = solver._derivatives(states[frames], frames, own, None, hessian=True)

    def grad_at(s):
        return solver._derivatives(s, frames, own, None, hessian=False)[2]

    columns = _central_differences(grad_at, states[frames], h, axis=2)
    assert np.abs(columns - hessian).max() < 1e-5 * np.abs(hessian).max()


def test_collapse_barrier_gradient_matches_finite_differences(block, monkeypatch):
    from mocapclean.reduce import solver as reduced_solver
    from mocapclean.reduce.kernel import features

    points, topology = block
    model = ReducedModel.from_curve(points, topology, energy="ghost")
    frames = np.arange(1, len(points) - 1)
    solver = model.solver_for(points)
    states = solver.encode(points)
    X = solver.positions(states)
    averages = rest_targets(X[frames + 1], solver.elements)

    def barrier_of(V):
        values = features(V, derivatives=False)
        return solver._collapse_barrier(V, (values["n1"], values["n2"]), averages, None)[0]

    # The block's frames keep their triangles' areas: the barrier is not met.
    assert not barrier_of(solver._edge_vectors(states, slice(None))).any()
    # A threshold above the reference's areas makes about half the triangles meet it.
    monkeypatch.setattr(reduced_solver, "_COLLAPSE", 1.0)
    solver = model.solver_for(points)
    q = states[frames] + 1e-3 * np.random.default_rng(1).standard_normal((frames.size, solver.dim))
    V = solver._edge_vectors(q, slice(1, len(points) - 1))
    barrier = barrier_of(V)
    assert (barrier > 0).all()
    _, _, gradient, _ = solver._derivatives(q, frames, averages, None, hessian=False)
    slopes = _central_differences(lambda s: solver._energy(s, frames, averages, None), q, 1e-6, axis=1)
    assert np.abs(slopes - gradient).max() < 1e-6 * np.abs(gradient).max()


def test_asset_round_trip_and_topology_check(block, tmp_path):
    points, topology = block
    model = ReducedModel.from_curve(points, topology, energy="cubature")
    path = tmp_path / "asset.npz"
    model.save_asset(path)
    loaded = ReducedModel.load_asset(path, topology)
    assert np.array_equal(loaded.subspace.basis, model.subspace.basis)
    assert np.array_equal(loaded.evaluation[1], model.evaluation[1])
    assert loaded.parameters["energy"] == "cubature"
    a = model.solver_for(points[:5])
    b = loaded.solver_for(points[:5])
    assert np.array_equal(a.encode(points[:5]), b.encode(points[:5]))
    other = MeshTopology.from_triangles(topology.faces[:-2], topology.n_vertices)
    with pytest.raises(InputError, match="prepared for another mesh"):
        ReducedModel.load_asset(path, other)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable"):
        ReducedModel.load_asset(tmp_path / "bad.npz", topology)


def test_solver_rejects_wrong_state_shapes(block):
    points, topology = block
    solver = ReducedModel.from_curve(points, topology).solver_for(points)
    with pytest.raises(InputError):
        solver.decode(np.zeros((3, solver.dim)))
    with pytest.raises(InputError):
        ReducedModel.from_curve(points, topology, energy="exact")


@pytest.mark.parametrize("energy", ["ghost", "cubature"])
def test_reduced_hessian_is_exact_for_strongly_bent_hinges(block, energy):
    """Angle residuals above 0.01 rad bring the hinges' second-order term into the Hessian."""
    points, topology = block
    solver = ReducedModel.from_curve(points, topology, energy=energy).solver_for(points)
    frames = np.arange(1, len(points) - 1)
    states = solver.encode(points)[frames]
    own = rest_targets(solver.positions(states, frames), solver.elements)
    bent = dataclasses.replace(
        own,
        length_stiffness=0 * own.length_stiffness,
        area_stiffness=0 * own.area_stiffness,
        bend_target=own.bend_target + 0.05,
    )
    _, _, _, hessian = solver._derivatives(states, frames, bent, None, hessian=True)
    h = 1e-6

    def grad_at(s):
        return solver._derivatives(s, frames, bent, None, hessian=False)[2]

    columns = _central_differences(grad_at, states, h, axis=2)
    assert np.abs(columns - hessian).max() < 1e-5 * np.abs(hessian).max()


def test_gauss_newton_hands_what_it_leaves_to_the_exact_hinge_term(block, monkeypatch):
    """Pure bending with 0.05 rad residuals makes Gauss-Newton converge linearly: the problems it
    leaves after its iterations go on with the hinges' exact term, converging in fewer iterations
    than Gauss-Newton alone, while problems Gauss-Newton finishes never build a hinge Hessian."""
    from mocapclean.reduce import solver as reduced

    points, topology = block
    solver = ReducedModel.from_curve(points, topology).solver_for(points, max_iterations=100)
    frames = np.arange(1, len(points) - 1)
    states = solver.encode(points)[frames]
    own = rest_targets(solver.positions(states, frames), solver.elements)
    hard = frames % 2 == 0
    bent = dataclasses.replace(
        own,
        length_stiffness=0 * own.length_stiffness,
        area_stiffness=0 * own.area_stiffness,
        bend_target=own.bend_target + 0.05 * hard[:, None],
    )
    built = []
    hinge_curvature = reduced.ReducedSolver._hinge_curvature
    monkeypatch.setattr(
        reduced.ReducedSolver,
        "_hinge_curvature",
        lambda self, V, at, *args: (built.extend(at.tolist()), hinge_curvature(self, V, at, *args))[1],
    )
    both = solver.minimize(bent, states, frames=frames)
    assert both.converged.all() and set(built) <= set(frames[hard])
    monkeypatch.setattr(reduced, "GAUSS_NEWTON_ITERATIONS", 100)
    alone = solver.minimize(bent, states, frames=frames)
    assert alone.converged.all()
    assert both.iterations[hard].sum() < 0.75 * alone.iterations[hard].sum()
    # Both reach the same minimizers (to the tolerance, 1e-8 of the diagonal by default).
    assert np.abs(both.states - alone.states).max() < 1e-5 * _diagonal(points)


def test_reduced_hessian_takes_the_hinge_term_per_frame_and_hinge(block):
    """Hinges bent beyond 0.01 rad in some frames only: each frame's Hessian is still exact."""
    points, topology = block
    solver = ReducedModel.from_curve(points, topology).solver_for(points)
    frames = np.arange(1, len(points) - 1)
    states = solver.encode(points)[frames]
    own = rest_targets(solver.positions(states, frames), solver.elements)
    k = own.bend_target.shape[1]
    # Zero residual (no second-order term needed) except on a random third of the pairs.
    offset = 0.05 * (np.random.default_rng(2).random((frames.size, k)) < 1 / 3)
    bent = dataclasses.replace(
        own,
        length_stiffness=0 * own.length_stiffness,
        area_stiffness=0 * own.area_stiffness,
        bend_target=own.bend_target + offset,
    )
    _, _, _, hessian = solver._derivatives(states, frames, bent, None, hessian=True)
    h = 1e-6

    def grad_at(s):
        return solver._derivatives(s, frames, bent, None, hessian=False)[2]

    columns = _central_differences(grad_at, states, h, axis=2)
    assert np.abs(columns - hessian).max() < 1e-5 * np.abs(hessian).max()


def test_closed_form_angle_hessians_match_forward_mode():
    """The reduced solver's 9 x 9 hinge Hessians (by the edge vectors) are the geometry module's
    12 x 12 forward-mode Hessians, to rounding; a hinge with a degenerate edge gets zeros."""
    from mocapclean.energy import geometry as geo
    from mocapclean.reduce.kernel import angle_hessians

    rng = np.random.default_rng(3)
    # Folded, flat-ish and strongly bent hinges alike: random corners around a unit hinge.
    X = np.array([[0.0, 0, 0], [1, 0, 0], [0.4, 1, 0], [0.6, -1, 0]]) + 0.4 * rng.standard_normal((200, 4, 3))
    X[0, 1] = X[0, 0]
    reference = geo.dihedral_angle_hessians(X, np.arange(4)[None, :])[:, 0]  # (200, 12, 12)
    vectors = [(X[:, a] - X[:, 0]).T[None] for a in range(1, 4)]  # (k=1, 3, b=200)
    closed = angle_hessians(*vectors)[0].transpose(2, 0, 1)  # (200, 9, 9)
    # x -> (x1 - x0, x2 - x0, x3 - x0), so the 12 x 12 Hessian is P^T H P.
    P = np.kron(np.hstack([-np.ones((3, 1)), np.eye(3)]), np.eye(3))
    mapped = P.T @ closed @ P
    assert np.all(closed[0] == 0.0)
    scale = np.abs(reference[1:]).max(axis=(1, 2))
    assert np.all(np.abs(mapped[1:] - reference[1:]).max(axis=(1, 2)) < 1e-12 * scale)


def test_reduced_hinge_term_is_the_projected_element_hessians(block, monkeypatch):
    """The hinge term of the reduced Hessian, shared and augmentation coordinates alike, is
    ``sum_k c_k J_k^T (d2 theta_k) J_k`` of the geometry module's element Hessians, to rounding."""
    from mocapclean.energy import geometry as geo
    from mocapclean.reduce import solver as reduced

    points, topology = block
    model = ReducedModel.from_curve(points, topology, energy="cubature")
    solver = model.solver_for(points)
    frames = np.arange(1, len(points) - 1)
    states = solver.encode(points)[frames]
    rng = np.random.default_rng(4)
    residual = 0.05 * rng.standard_normal((frames.size, len(solver.elements.hinges)))
    residual[rng.random(residual.shape) < 0.5] = 0.0  # half the pairs below the threshold
    coefficient = rng.standard_normal(residual.shape)
    term = solver._hinge_curvature(solver._edge_vectors(states, frames), frames, coefficient, residual)
    X = solver.positions(states, frames)
    hessians = geo.dihedral_angle_hessians(X, solver.elements.hinges)  # (B, k, 12, 12)
    weight = np.where(np.abs(residual) > reduced._CURVATURE_RESIDUAL, coefficient, 0.0)
    # The hinges' corner Jacobians by the shared and the augmentation coordinates.
    corners = solver.vertices[solver.elements.hinges]  # (k, 4) fine vertices
    d = model.subspace.dim
    shared = model.subspace.basis.reshape(-1, 3, d)[corners].reshape(len(corners), 12, d)
    aug = augmentation(model.subspace, points)[:, corners].reshape(len(points), len(corners), 12)
    J = np.concatenate(
        [np.broadcast_to(shared, (frames.size,) + shared.shape), aug[frames][..., None]], axis=3
    )  # (B, k, 12, r)
    expected = np.einsum("bk,bkir,bkij,bkjs->brs", weight, J, hessians, J)
    assert np.abs(term - expected).max() < 1e-11 * np.abs(expected).max()
    # In chunks of a few frames (the pairs of a frame are never split), the same sums.
    monkeypatch.setattr(reduced, "_HINGE_CHUNK", 2 * int((np.abs(residual) > reduced._CURVATURE_RESIDUAL).sum(1).max()))
    chunked = solver._hinge_curvature(solver._edge_vectors(states, frames), frames, coefficient, residual)
    assert np.abs(chunked - expected).max() < 1e-11 * np.abs(expected).max()


def test_levenberg_marquardt_damping_stays_finite_where_steps_fall_below_rounding():
    # A model that predicts a decrease the objective never shows (it is flat, a little above the
    # start after every step): trials are rejected until the damped steps fall below the rounding
    # level and are accepted there; the damping must not overflow on the way (200 iterations).
    import warnings

    from mocapclean.reduce.levenberg import levenberg_marquardt
    from mocapclean.reduce.solver import _LocalModel

    def derivatives(rows, states, *, hessian):
        b = len(rows)
        return np.zeros(b), np.full(b, 1e-6), np.ones((b, 2)), np.tile(np.eye(2), (b, 1, 1))

    def energy(rows, states):
        return np.full(len(rows), 5e-7)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        states, converged, iterations = levenberg_marquardt(
            derivatives, energy, _LocalModel, np.zeros((3, 2)), tolerance=0.0, max_iterations=200
        )
    assert np.isfinite(states).all() and not converged.any()
