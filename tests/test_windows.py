"""Window planning and stitching: coverage, partition of unity, and windowed == whole."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapclean.flow.windows import influence_radius, plan_windows, stitch


def _flow(frames, *, steps, tau, restore):
    """A per-frame operation with local temporal support: the linearised flow with fixed ends."""
    x = frames.copy()
    for _ in range(steps):
        x[1:-1] = (1 - restore) * (0.5 * tau * (x[:-2] + x[2:]) + (1 - tau) * x[1:-1]) + restore * frames[1:-1]
    return x


def _capture(n_frames, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None, None]
    base = rng.normal(size=(1, 50, 3))
    return base + 0.3 * np.sin(0.05 * t + base) + rng.normal(scale=0.05, size=(n_frames, 50, 3))


def _windowed(frames, plan, **flow):
    return stitch(plan, [_flow(frames[w.read_slice], **flow) for w in plan])


@settings(max_examples=200, deadline=None)
@given(
    n_frames=st.integers(1, 400),
    window=st.integers(8, 120),
    overlap_fraction=st.floats(0.0, 0.95),
)
def test_plan_covers_partitions_and_sums_to_one(n_frames, window, overlap_fraction):
    overlap = max(3, int(overlap_fraction * window))
    if overlap >= window:
        return
    plan = plan_windows(n_frames, window=window, overlap=overlap)
    total = np.zeros(n_frames)
    for w in plan:
        assert 0 <= w.read[0] < w.read[1] <= n_frames and w.read[1] - w.read[0] <= window
        assert w.read[0] <= w.contribute[0] < w.contribute[1] <= w.read[1]
        assert w.weights.shape == (w.read[1] - w.read[0],)
        assert np.all((w.weights >= 0) & (w.weights <= 1))
        total[w.read_slice] += w.weights
        positive = np.flatnonzero(w.weights > 0) + w.read[0]
        assert (positive[0], positive[-1] + 1) == w.contribute
    np.testing.assert_allclose(total, 1.0, atol=1e-12)
    # Consecutive windows overlap by exactly `overlap` frames.
    for a, b in zip(plan, plan[1:]):
        assert a.read[1] - b.read[0] == overlap
    # Emit ranges partition the capture, in order, and no later window touches emitted frames.
    assert plan[0].emit[0] == 0 and plan[-1].emit[1] == n_frames
    for k, (a, b) in enumerate(zip(plan, plan[1:])):
        assert a.emit[1] == b.emit[0]
        assert all(c.contribute[0] >= a.emit[1] for c in plan[k + 1 :])
    assert plan[-1].read[1] == n_frames


def test_interior_borders_are_discarded_and_capture_ends_are_kept():
    plan = plan_windows(300, window=100, overlap=40, margin=8)
    assert plan[0].weights[0] == 1.0 and plan[-1].weights[-1] == 1.0
    for w in plan[1:]:
        assert np.all(w.weights[:8] == 0.0) and w.weights[8] > 0.0
    for w in plan[:-1]:
        assert np.all(w.weights[-8:] == 0.0) and w.weights[-9] > 0.0


def test_crossfade_is_smooth():
    plan = plan_windows(200, window=100, overlap=48, margin=4)
    weights = plan[1].weights[:48]
    ramp = weights[4:44]
    assert np.all(np.diff(ramp) > 0)
    # A raised cosine: its steps are small at both ends of the fade (no kink where it starts).
    steps = np.diff(np.r_[0.0, ramp, 1.0])
    assert steps[0] < 0.2 * steps.max() and steps[-1] < 0.2 * steps.max()


def test_short_capture_is_one_window():
    (w,) = plan_windows(50, window=64, overlap=16)
    assert w.read == w.contribute == w.emit == (0, 50)
    np.testing.assert_array_equal(w.weights, 1.0)


@pytest.mark.parametrize("steps,tau,restore", [(25, 0.8, 0.4), (50, 1.0, 0.0), (10, 0.5, 0.1)])
def test_windowed_equals_whole_when_margin_covers_the_influence_radius(steps, tau, restore):
    frames = _capture(400)
    whole = _flow(frames, steps=steps, tau=tau, restore=restore)
    radius = influence_radius(steps=steps, tau=tau, restore=restore, tol=1e-4)
    plan = plan_windows(400, window=max(96, 6 * radius), overlap=4 * radius, margin=radius)
    assert len(plan) > 2
    windowed = _windowed(frames, plan, steps=steps, tau=tau, restore=restore)
    discrepancy = np.max(np.abs(whole - frames))
    assert np.max(np.abs(windowed - whole)) < 1e-3 * discrepancy


def test_too_small_a_margin_shows_the_seams():
    frames = _capture(400)
    whole = _flow(frames, steps=50, tau=1.0, restore=0.0)
    plan = plan_windows(400, window=96, overlap=8, margin=1)
    windowed = _windowed(frames, plan, steps=50, tau=1.0, restore=0.0)
    assert np.max(np.abs(windowed - whole)) > 1e-2 * np.max(np.abs(whole - frames))


def test_influence_radius_grows_with_steps_and_shrinks_with_restore():
    assert influence_radius(steps=0, tau=1.0, restore=0.0) == 1
    assert influence_radius(steps=100, tau=1.0, restore=0.0) > influence_radius(steps=25, tau=1.0, restore=0.0)
    assert influence_radius(steps=25, tau=0.8, restore=0.4) < influence_radius(steps=25, tau=0.8, restore=0.0)
    assert influence_radius(steps=10, tau=1.0, restore=0.0) <= 10


def test_stitch_a_streamed_range_from_the_windows_that_touch_it():
    frames = _capture(300)
    plan = plan_windows(300, window=100, overlap=40)
    results = [_flow(frames[w.read_slice], steps=5, tau=1.0, restore=0.0) for w in plan]
    full = stitch(plan, results)
    for k, w in enumerate(plan):
        touching = [j for j in range(k + 1) if plan[j].read[1] > w.emit[0]]
        part = stitch([plan[j] for j in touching], [results[j] for j in touching], frames=w.emit)
        np.testing.assert_allclose(part, full[w.emit[0] : w.emit[1]], atol=1e-12)


def test_stitch_rejects_incomplete_coverage_and_bad_shapes():
    plan = plan_windows(300, window=100, overlap=40)
    results = [np.zeros((w.read[1] - w.read[0], 4)) for w in plan]
    with pytest.raises(ValueError, match="not fully covered"):
        stitch(plan[:1], results[:1], frames=(0, 100))
    with pytest.raises(ValueError, match="result has shape"):
        stitch(plan, [np.zeros((3, 4))] + results[1:])
    with pytest.raises(ValueError, match="one result per window"):
        stitch(plan, results[:-1])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_frames=0, window=10, overlap=2),
        dict(n_frames=100, window=10, overlap=10),
        dict(n_frames=100, window=10, overlap=-1),
        dict(n_frames=100, window=10, overlap=2),
        dict(n_frames=100, window=20, overlap=8, margin=4),
        dict(n_frames=100, window=20, overlap=8, margin=0),
    ],
)
def test_invalid_plans_are_rejected(kwargs):
    with pytest.raises(ValueError):
        plan_windows(**kwargs)
