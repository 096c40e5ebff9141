"""The full-order smoothing flow (2), the restoring force (section 7) and elastic averaging (10)/(1)."""

import numpy as np
import pytest

from mocapclean.energy import MeshTopology, shells_energy
from mocapclean.flow.averaging import elastic_average
from mocapclean.flow.curve import geodesic_energy, geodesic_gradient, gradient_norms, segment_energies
from mocapclean.flow.flow import SPEED_SEGMENTS, flow_weights, fused_weights, local_speeds, smoothing_flow
from shapes import bend, box_mesh, twisting_block


def _rotation(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.fixture(scope="module")
def small_block():
    V, F = box_mesh((2, 2, 6), (1.0, 1.0, 3.0))
    return V, MeshTopology.from_triangles(F, len(V))


@pytest.fixture(scope="module")
def noisy_curve(small_block):
    V, topology = small_block
    angles = np.linspace(-0.6, 0.6, 9)
    rng = np.random.default_rng(3)
    points = bend(V, angles, direction=0) + 0.01 * rng.normal(size=(9,) + V.shape)
    return points, topology


def _register(a, b):
    """``b`` rigidly aligned onto ``a`` (Kabsch)."""
    ca, cb = a.mean(0), b.mean(0)
    U, _, Wt = np.linalg.svd((b - cb).T @ (a - ca))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Wt))])
    return (b - cb) @ (U @ D @ Wt) + ca


def test_average_of_one_shape_is_that_shape(small_block):
    V, topology = small_block
    target = bend(V, [0.4])[0]
    average = elastic_average(np.stack([target, V]), np.array([1.0, 0.0]), topology=topology, init=V)
    assert np.abs(_register(target, average) - target).max() < 1e-6


def test_average_moves_rigidly_with_its_examples(small_block):
    V, topology = small_block
    examples = bend(V, [-0.3, 0.2, 0.5])
    weights = np.array([0.2, 0.5, 0.3])
    average = elastic_average(examples, weights, topology=topology)
    R, t = _rotation([1, 2, 3], 0.7), np.array([0.3, -1.0, 2.0])
    moved = elastic_average(examples @ R.T + t, weights, topology=topology)
    assert np.abs(_register(average, moved) - average).max() < 1e-6

    # The average is a minimizer: it beats every example as a candidate.
    def objective(y):
        return (weights * shells_energy(examples, y[None], topology.elements)).sum()

    assert all(objective(average) < objective(e) for e in examples)


def test_symmetric_and_asymmetric_averages_are_close(small_block):
    V, topology = small_block
    examples = bend(V, [0.1, 0.2, 0.3])
    weights = np.array([0.25, 0.5, 0.25])
    a = elastic_average(examples, weights, topology=topology)
    s = elastic_average(examples, weights, topology=topology, averaging="symmetric")
    assert np.linalg.norm(_register(a, s) - a) / np.linalg.norm(a) < 1e-3
    assert not np.allclose(a, s, atol=1e-12)


def test_flow_decreases_geodesic_energy_monotonically(noisy_curve):
    points, topology = noisy_curve
    result = smoothing_flow(points, topology=topology, steps=6, tau=0.25)
    energies = result.history["geodesic_energy"]
    assert np.all(np.diff(energies) < 0), energies
    assert result.converged.all()
    assert geodesic_energy(result.points, topology.elements) == pytest.approx(energies[-1], rel=1e-9)
    # Fixed ends.
    assert np.array_equal(result.points[[0, -1]], points[[0, -1]])


def test_one_step_is_the_elastic_average_of_neighbours(noisy_curve):
    points, topology = noisy_curve
    tau = 0.4
    result = smoothing_flow(points, topology=topology, steps=1, tau=tau)
    i = 4
    expected = elastic_average(
        points[i - 1 : i + 2], np.array([tau / 2, 1 - tau, tau / 2]), topology=topology, init=points[i]
    )
    assert np.abs(result.points[i] - expected).max() < 1e-6


def test_restore_one_returns_the_input_and_zero_is_the_plain_flow(noisy_curve):
    points, topology = noisy_curve
    pinned = smoothing_flow(points, topology=topology, steps=3, tau=0.5, restore=1.0)
    assert np.array_equal(pinned.points, points)
    plain = smoothing_flow(points, topology=topology, steps=2, tau=0.5)
    restored = smoothing_flow(points, topology=topology, steps=2, tau=0.5, restore=0.0)
    assert np.array_equal(plain.points, restored.points)
    half = smoothing_flow(points, topology=topology, steps=2, tau=0.5, restore=0.5)
    # A restoring force keeps the curve nearer its original than the plain flow does.
    assert np.linalg.norm(half.points - points) < 0.8 * np.linalg.norm(plain.points - points)


def test_pinned_keyframe_stays_while_others_move(noisy_curve):
    points, topology = noisy_curve
    rho = np.zeros(len(points))
    rho[4] = 1.0
    result = smoothing_flow(points, topology=topology, steps=2, tau=0.5, restore=rho)
    assert np.abs(result.points[4] - points[4]).max() < 1e-9
    assert np.abs(result.points[3] - points[3]).max() > 1e-3


def test_rigidly_moving_curve_is_stationary(small_block):
    V, topology = small_block
    shape = bend(V, [0.5])[0]
    frames = np.stack([shape @ _rotation([0, 1, 1], 0.2 * k).T + [0.1 * k, 0, 0] for k in range(5)])
    assert np.abs(geodesic_gradient(frames, topology.elements)).max() < 1e-10
    result = smoothing_flow(frames, topology=topology, steps=2, tau=0.5)
    assert np.abs(result.points - frames).max() < 1e-9


def test_flow_limit_satisfies_the_geodesic_equation(small_block):
    V, topology = small_block
    rng = np.random.default_rng(0)
    points = bend(V, np.linspace(0.0, 0.8, 5)) + 0.01 * rng.normal(size=(5,) + V.shape)
    before = gradient_norms(points, topology.elements)
    result = smoothing_flow(points, topology=topology, steps=40, tau=1.0)
    after = gradient_norms(result.points, topology.elements)
    assert after[1:-1].max() < 1e-2 * before[1:-1].max()


def test_length_weights_keep_the_proportions_of_segments(small_block):
    V, topology = small_block
    # Uneven timing along a bend: a slow start and a fast end.
    angles = 0.1 + 0.8 * np.linspace(0, 1, 7) ** 2
    points = bend(V, angles)
    uniform = smoothing_flow(points, topology=topology, steps=5, tau=1.0)
    length = smoothing_flow(points, topology=topology, steps=5, tau=1.0, weights="length")
    e0 = np.sqrt(segment_energies(points, topology.elements))

    def retiming(p):
        ratio = np.log(np.sqrt(segment_energies(p, topology.elements)) / e0)
        return np.ptp(ratio)

    # The plain flow equalizes segment energies; the length weights keep their proportions.
    assert retiming(length.points) < 0.25 * retiming(uniform.points)


def test_local_speeds_follow_the_speed_and_not_one_segment():
    """The length weights read the speed over a few segments: a steady change of speed stays, a
    single long segment (noise on a capture) is spread over its neighbours."""
    ramp = 1.0 + 0.1 * np.arange(12)
    np.testing.assert_allclose(local_speeds(ramp, closed=False), ramp)
    np.testing.assert_allclose(local_speeds(ramp[:3], closed=False), ramp[:3])
    spike = np.ones(12)
    spike[6] = 6.0
    speeds = local_speeds(spike, closed=False)
    assert speeds.max() == pytest.approx(1.0 + 5.0 / SPEED_SEGMENTS)
    # Closed curves wrap: every segment counts SPEED_SEGMENTS times, so the total stays.
    closed = local_speeds(np.roll(spike, 5), closed=True)
    assert closed.sum() == pytest.approx(spike.sum())


def test_weights_of_a_step():
    restore = np.array([0.0, 0.5, 0.0, 0.0])
    neighbours, weights, frames = flow_weights(
        None, 4, tau=0.5, restore=restore, closed=False, free_ends=False, length_weights=False
    )
    assert frames.tolist() == [1, 2]
    assert neighbours.tolist() == [[0, 1, 2], [1, 2, 3]]
    np.testing.assert_allclose(weights.sum(1), 1.0)
    np.testing.assert_allclose(weights[0], [0.125, 0.25, 0.125, 0.5])
    _, weights, frames = flow_weights(
        None, 4, tau=0.5, restore=np.zeros(4), closed=True, free_ends=False, length_weights=False
    )
    assert frames.tolist() == [0, 1, 2, 3]
    neighbours, weights, frames = flow_weights(
        None, 4, tau=0.5, restore=np.zeros(4), closed=False, free_ends=True, length_weights=False
    )
    np.testing.assert_allclose(weights[0], [0.0, 0.75, 0.25, 0.0])
    np.testing.assert_allclose(weights.sum(1), 1.0)
    # Length weights: the neighbour across the shorter segment weighs more.
    _, weights, _ = flow_weights(
        np.array([1.0, 3.0, 1.0]), 4, tau=1.0, restore=np.zeros(4), closed=False, free_ends=False, length_weights=True
    )
    np.testing.assert_allclose(weights[0], [0.75, 0.0, 0.25, 0.0])
    _, weights, frames = flow_weights(
        None, 4, tau=0.5, restore=np.array([0, 1.0, 0, 0]), closed=False, free_ends=False, length_weights=False
    )
    assert frames.tolist() == [2]


@pytest.mark.parametrize(
    "closed, free_ends, T", [(False, False, 11), (False, True, 11), (True, False, 11), (True, False, 4)]
)
def test_fused_weights_compose_the_steps(closed, free_ends, T):
    """On points of a vector space (where an average is the weighted sum) one fused solve of m
    steps is m steps: with restoring forces, a pinned frame, fixed or free ends, closed curves
    (and one too short for the band, which then spans the whole curve)."""
    rng = np.random.default_rng(7)
    restore = rng.uniform(0.0, 0.6, T)
    restore[T // 2] = 1.0
    neighbours, weights, frames = flow_weights(
        rng.uniform(0.5, 2.0, T if closed else T - 1),
        T,
        tau=0.5,
        restore=restore,
        closed=closed,
        free_ends=free_ends,
        length_weights=True,
    )
    original = rng.normal(size=(T, 2))
    for m in (1, 2, 3):
        y = rng.normal(size=(T, 2))
        stepped = y.copy()
        for _ in range(m):
            stepped[frames] = np.einsum("bk,bkc->bc", weights[:, :3], stepped[neighbours]) + (
                weights[:, 3:] * original[frames]
            )
        examples, current, restoring = fused_weights(neighbours, weights, frames, T, fused=m, closed=closed)
        assert examples.shape[1] == (min(2 * m + 1, T) if closed else 2 * m + 1)
        assert (current >= 0).all() and (restoring >= 0).all()
        np.testing.assert_allclose(current.sum(1) + restoring.sum(1), 1.0, rtol=1e-12)
        fused = np.einsum("bk,bkc->bc", current, y[examples]) + np.einsum("bk,bkc->bc", restoring, original[examples])
        # The same sums in another order: rounding only.
        np.testing.assert_allclose(fused, stepped[frames], rtol=0, atol=1e-12)


def test_fused_flow_takes_fewer_solves_and_smooths_like_the_steps(noisy_curve):
    """A fused flow solves ceil(steps / fused) times; its averages of nearby shapes land near the
    steps' (an elastic average is nearly linear over a few frames of a slow bend)."""
    points, topology = noisy_curve
    stepped = smoothing_flow(points, topology=topology, steps=4, tau=0.5)
    fused = smoothing_flow(points, topology=topology, steps=4, tau=0.5, fused=3)
    assert fused.history["iterations"].shape == (2, len(points))
    assert fused.converged.all()
    # Averages are defined up to a rigid motion: compare registered frames.
    apart = max(np.abs(_register(a, b) - a).max() for a, b in zip(stepped.points, fused.points))
    move = max(np.abs(_register(a, b) - a).max() for a, b in zip(points, stepped.points))
    assert apart < 0.05 * move  # measured 0.012
    with pytest.raises(ValueError, match="fused"):
        smoothing_flow(points, topology=topology, steps=1, fused=0)


def test_a_fallback_solves_what_the_solver_leaves_and_its_iterations_count(noisy_curve):
    """Problems a one-iteration solver leaves are solved again by the fallback, in their step;
    the history counts both solvers' iterations."""
    from mocapclean.reduce.model import ReducedModel

    points, topology = noisy_curve
    model = ReducedModel.from_curve(points, topology, energy="ghost")
    plain = smoothing_flow(points, topology=topology, steps=2, tau=0.5, solver=model.solver_for(points))
    starved = model.solver_for(points)
    starved.max_iterations = 1
    result = smoothing_flow(
        points, topology=topology, steps=2, tau=0.5, solver=starved, fallback=lambda: model.solver_for(points)
    )
    assert result.converged.all() and result.rescued.any()
    # More than the starved solver's one iteration: the fallback's are counted too.
    assert (result.history["iterations"][:, result.rescued] > 1).any()
    # The fallback restarts each problem from the step's start: the same flow, to its tolerance.
    assert np.abs(result.points - plain.points).max() < 1e-4 * np.ptp(points)


def test_twisting_block_contracts_to_a_constant_curve():
    """Figure 4: a closed curve of 6 shapes, tau = 0.6, is constant after 10 steps."""
    points, topology = twisting_block(6)
    result = smoothing_flow(points, topology=topology, steps=10, tau=0.6, closed=True)
    energies = result.history["geodesic_energy"]
    assert np.all(np.diff(energies) < 0)
    assert energies[-1] < 1e-3 * energies[0]
    shapes = result.points
    spread = max(np.abs(_register(shapes[0], s) - shapes[0]).max() for s in shapes)
    assert spread < 0.02 * np.ptp(points[0], axis=0).max()


def test_bending_block_loses_its_corner():
    """Figure 3 at full order on a coarser block: the gradient spike at the upright frame falls 10x."""
    V, F = box_mesh((2, 2, 8), (1.0, 1.0, 4.0))
    topology = MeshTopology.from_triangles(F, len(V))
    t = np.linspace(-1, 1, 31)
    directions = np.where((t < 0)[:, None], [[-1.0, 0, 0]], [[0, 1.0, 0]])
    points = bend(V, np.pi / 3 * np.abs(t), direction=directions)
    before = gradient_norms(points, topology.elements)
    assert before.argmax() == 15 and before[15] > 20 * np.median(before[1:-1])
    result = smoothing_flow(points, topology=topology, steps=40, tau=0.5)
    after = gradient_norms(result.points, topology.elements)
    assert after[15] < before[15] / 10


def test_bad_parameters_are_rejected(noisy_curve):
    points, topology = noisy_curve
    for kwargs in (
        {"tau": 0.0},
        {"tau": 1.5},
        {"restore": 1.5},
        {"restore": -0.1},
        {"steps": -1},
        {"averaging": "mean"},
        {"weights": "equal"},
    ):
        with pytest.raises(ValueError):
            smoothing_flow(points, topology=topology, **{"steps": 1, **kwargs})
    with pytest.raises(ValueError):
        smoothing_flow(points[:2], topology=topology, steps=1)
    bad = points.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(ValueError):
        smoothing_flow(bad, topology=topology, steps=1)


def test_frame_to_frame_oscillation_is_damped_below_half_steps_and_kept_at_full_steps(small_block):
    """A step of (2) is ``x_i <- A((1 - tau) x_i, tau/2 x_{i-1}, tau/2 x_{i+1})``: a frame-to-frame
    (Nyquist) oscillation between two bends keeps the factor ``1 - 2 tau``, so ``tau = 1/2``
    removes it in one step while ``tau = 1`` only flips its sign."""
    V, topology = small_block
    angles = 0.4 + 0.05 * (-1.0) ** np.arange(9)
    points = bend(V, angles, direction=0)

    def oscillation(curve):
        # An average is defined up to a rigid motion: compare registered shapes.
        shapes = np.array([_register(points[4], s) for s in curve])
        return np.abs(shapes[2:-2] - 0.5 * (shapes[1:-3] + shapes[3:-1])).max()

    before = oscillation(points)
    for tau in (1.0, 0.75, 0.5):
        after = oscillation(smoothing_flow(points, topology=topology, steps=1, tau=tau).points)
        # The elastic average of two bends is the bend of the averaged angle to about 3e-5 relative.
        assert after == pytest.approx(abs(1.0 - 2.0 * tau) * before, abs=1e-3 * before)
