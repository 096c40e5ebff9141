"""Rigid channel: Kabsch split, recombination and smoothing on SO(3)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocapclean.energy.geometry import vertex_masses
from mocapclean.flow.rigid import combine_rigid, smooth_rigid, split_rigid


def _angle_between(a, b):
    """Geodesic angle (radians) between rotation stacks (T, 3, 3)."""
    return np.linalg.norm((Rotation.from_matrix(a).inv() * Rotation.from_matrix(b)).as_rotvec(), axis=1)


def _smooth_trajectory(n_frames):
    t = np.linspace(0.0, 1.0, n_frames)
    rotvecs = np.stack([0.8 * np.sin(2.0 * t), 0.5 * t**2, 0.3 * np.cos(1.5 * t)], axis=1)
    translations = np.stack([t, 0.2 * np.sin(3.0 * t), t**2], axis=1)
    return Rotation.from_rotvec(rotvecs).as_matrix(), translations


@pytest.fixture
def body():
    rng = np.random.default_rng(1)
    shape = rng.normal(size=(200, 3)) * [2.0, 1.0, 0.5]
    masses = rng.uniform(0.5, 2.0, size=200)
    return shape - masses @ shape / masses.sum(), masses


def test_exact_recovery_of_a_known_rigid_trajectory(body):
    shape, masses = body
    rotations = Rotation.random(40, random_state=2).as_matrix()
    translations = np.random.default_rng(3).normal(size=(40, 3))
    points = combine_rigid(np.broadcast_to(shape, (40, *shape.shape)), rotations, translations)
    split = split_rigid(points, masses=masses, reference=shape)
    np.testing.assert_allclose(split.rotations, rotations, atol=1e-10)
    np.testing.assert_allclose(split.translations, translations, atol=1e-10)
    np.testing.assert_allclose(split.shapes, np.broadcast_to(shape, split.shapes.shape), atol=1e-10)


def test_default_reference_is_the_first_frame(body):
    shape, masses = body
    rotations = Rotation.random(5, random_state=4).as_matrix()
    points = combine_rigid(np.broadcast_to(shape, (5, *shape.shape)), rotations, np.zeros((5, 3)))
    split = split_rigid(points, masses=masses)
    np.testing.assert_allclose(split.rotations[0], np.eye(3), atol=1e-10)
    np.testing.assert_allclose(split.rotations, rotations @ rotations[0].T, atol=1e-10)


def test_round_trip_of_a_deforming_motion_is_identity(body):
    shape, masses = body
    rng = np.random.default_rng(5)
    points = shape + rng.normal(scale=0.3, size=(30, *shape.shape)) + rng.normal(size=(30, 1, 3))
    split = split_rigid(points, masses=masses)
    np.testing.assert_allclose(combine_rigid(split.shapes, split.rotations, split.translations), points, atol=1e-12)
    np.testing.assert_allclose(masses @ split.shapes / masses.sum(), 0.0, atol=1e-12)
    np.testing.assert_allclose(masses @ split.reference / masses.sum(), 0.0, atol=1e-12)


def test_rotations_are_proper_even_for_mirrored_frames(body):
    shape, _ = body
    mirrored = shape * [-1.0, 1.0, 1.0]
    split = split_rigid(np.stack([shape, mirrored]), reference=shape)
    np.testing.assert_allclose(np.linalg.det(split.rotations), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        split.rotations @ np.swapaxes(split.rotations, 1, 2), np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-12
    )


def test_the_registered_shape_is_the_best_rigid_fit(body):
    shape, masses = body
    rng = np.random.default_rng(6)
    frame = shape + rng.normal(scale=0.2, size=shape.shape)
    split = split_rigid(frame[None], masses=masses, reference=shape)
    best = masses @ np.sum((split.shapes[0] - split.reference) ** 2, axis=1)
    for perturbation in Rotation.from_rotvec(rng.normal(scale=0.05, size=(20, 3))).as_matrix():
        assert masses @ np.sum((split.shapes[0] @ perturbation - split.reference) ** 2, axis=1) > best


def test_smoothing_reduces_rotation_and_translation_jitter():
    rotations, translations = _smooth_trajectory(120)
    rng = np.random.default_rng(7)
    noisy_r = (
        Rotation.from_matrix(rotations) * Rotation.from_rotvec(rng.normal(scale=0.02, size=(120, 3)))
    ).as_matrix()
    noisy_t = translations + rng.normal(scale=0.02, size=(120, 3))
    smooth_r, smooth_t = smooth_rigid(noisy_r, noisy_t, strength=3.0)
    assert np.sqrt(np.mean(_angle_between(smooth_r, rotations) ** 2)) < 0.5 * np.sqrt(
        np.mean(_angle_between(noisy_r, rotations) ** 2)
    )
    assert np.sqrt(np.mean((smooth_t - translations) ** 2)) < 0.5 * np.sqrt(np.mean((noisy_t - translations) ** 2))
    # No bias at the ends: the first and last frames improve too, on average over a few frames.
    ends = np.r_[0:4, 116:120]
    assert np.mean(_angle_between(smooth_r, rotations)[ends]) < np.mean(_angle_between(noisy_r, rotations)[ends])


def test_smooth_trajectory_is_kept():
    # Slow motion (0.8 rad over 120 frames) changes by the Gaussian bias sigma^2 / 2 * curvature only.
    rotations, translations = _smooth_trajectory(120)
    smooth_r, smooth_t = smooth_rigid(rotations, translations, strength=3.0)
    assert np.max(_angle_between(smooth_r, rotations)) < 2e-3
    assert np.max(np.abs(smooth_t - translations)) < 2e-3


def test_constant_velocity_passes_exactly_including_the_ends():
    frames = np.arange(60)[:, None]
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    base = Rotation.from_rotvec([0.3, -1.0, 0.2])
    rotations = (base * Rotation.from_rotvec(0.05 * frames * axis)).as_matrix()
    translations = 0.1 * frames * [1.0, -2.0, 0.5] + 3.0
    smooth_r, smooth_t = smooth_rigid(rotations, translations, strength=5.0)
    assert np.max(_angle_between(smooth_r, rotations)) < 1e-9
    np.testing.assert_allclose(smooth_t, translations, atol=1e-9)


def test_smoothing_does_not_depend_on_the_reference_gauge():
    rng = np.random.default_rng(8)
    rotations = Rotation.from_rotvec(rng.normal(scale=0.1, size=(50, 3))).as_matrix()
    gauge = Rotation.random(random_state=9).as_matrix()
    plain, _ = smooth_rigid(rotations, np.zeros((50, 3)), strength=2.0)
    gauged, _ = smooth_rigid(rotations @ gauge, np.zeros((50, 3)), strength=2.0)
    np.testing.assert_allclose(gauged, plain @ gauge, atol=1e-9)


def test_zero_strength_and_single_frame_are_identity():
    rotations, translations = _smooth_trajectory(10)
    for r, t, strength in [(rotations, translations, 0.0), (rotations[:1], translations[:1], 3.0)]:
        out_r, out_t = smooth_rigid(r, t, strength=strength)
        np.testing.assert_array_equal(out_r, r)
        np.testing.assert_array_equal(out_t, t)


def test_tiny_strength_is_finite_and_near_identity():
    rotations, translations = _smooth_trajectory(10)
    out_r, out_t = smooth_rigid(rotations, translations, strength=0.01)
    np.testing.assert_allclose(out_r, rotations, atol=1e-12)
    np.testing.assert_allclose(out_t, translations, atol=1e-12)


def test_area_masses_weight_the_fit_toward_the_surface_that_carries_area():
    # A plate (large area) and a far tiny triangle (little area) that moves: the fit follows the plate.
    rng = np.random.default_rng(11)
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(6.0), indexing="ij"), -1).reshape(-1, 2)
    points = np.c_[grid, np.zeros(36)]
    quads = (np.arange(5)[:, None] * 6 + np.arange(5)[None, :]).ravel()
    faces = np.r_[np.c_[quads, quads + 6, quads + 7], np.c_[quads, quads + 7, quads + 1]]
    points = np.r_[points, [[20.0, 0.0, 0.0], [20.01, 0.0, 0.0], [20.0, 0.01, 0.0]]]
    faces = np.r_[faces, [[36, 37, 38]]]
    masses = vertex_masses(points, faces)
    moved = points.copy()
    moved[36:] += [0.0, 0.0, 5.0]
    moved += rng.normal(scale=1e-6, size=moved.shape)
    weighted = split_rigid(moved[None], masses=masses, reference=points)
    uniform = split_rigid(moved[None], reference=points)
    assert (
        _angle_between(weighted.rotations, np.eye(3)[None])[0]
        < 0.01 * _angle_between(uniform.rotations, np.eye(3)[None])[0]
    )


def test_split_of_a_batch_equals_the_split_of_each_frame():
    # Speed is measured in bench/, not here: a batch must give each frame's own split.
    rng = np.random.default_rng(10)
    points = rng.normal(size=(40, 300, 3))
    split = split_rigid(points, reference=points[0])
    for t in (0, 17, 39):
        alone = split_rigid(points[t : t + 1], reference=points[0])
        np.testing.assert_allclose(split.rotations[t], alone.rotations[0], atol=1e-12)
        np.testing.assert_allclose(split.shapes[t], alone.shapes[0], atol=1e-12)


@pytest.mark.parametrize(
    "call",
    [
        lambda: split_rigid(np.zeros((4, 3))),
        lambda: split_rigid(np.full((2, 4, 3), np.nan)),
        lambda: split_rigid(np.zeros((2, 4, 3)), masses=np.zeros(4)),
        lambda: split_rigid(np.zeros((2, 4, 3)), masses=-np.ones(4)),
        lambda: split_rigid(np.zeros((2, 4, 3)), reference=np.zeros((5, 3))),
        lambda: smooth_rigid(np.zeros((3, 3, 3)), np.zeros((2, 3)), strength=1.0),
        lambda: smooth_rigid(np.broadcast_to(np.eye(3), (3, 3, 3)), np.zeros((3, 3)), strength=-1.0),
        lambda: combine_rigid(np.zeros((2, 4, 3)), np.broadcast_to(np.eye(3), (3, 3, 3)), np.zeros((3, 3))),
    ],
)
def test_invalid_input_is_rejected(call):
    with pytest.raises(ValueError):
        call()


def _smoothed_with_peak(rotations, translations, strength):
    """``smooth_rigid``'s result and the peak of the memory it allocated (bytes, tracemalloc)."""
    import tracemalloc

    tracemalloc.start()
    try:
        smooth = smooth_rigid(rotations, translations, strength=strength)
        return smooth, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_huge_strength_costs_no_more_than_the_capture_and_fits_one_line():
    # sigma far beyond the capture: every frame weighs alike, so each translation is the
    # least-squares line through all frames, and the kernel is no wider than the capture.
    rng = np.random.default_rng(12)
    frames = np.arange(30.0)
    translations = np.outer(frames, [0.5, -1.0, 2.0]) + rng.normal(scale=0.1, size=(30, 3))
    rotations = np.broadcast_to(np.eye(3), (30, 3, 3))
    (_, smooth_t), peak = _smoothed_with_peak(rotations, translations, 1e12)
    design = np.c_[np.ones(30), frames]
    line = design @ np.linalg.lstsq(design, translations, rcond=None)[0]
    np.testing.assert_allclose(smooth_t, line, atol=1e-9)
    assert peak < 2**20


def test_a_kernel_as_wide_as_a_long_capture_is_smoothed_in_bounded_memory():
    # 300 frames with every frame in every kernel (180,000 pairs of frame and neighbour, some
    # 60 MB at once) in chunks of frames: constant angular and linear velocity pass unchanged.
    frames = np.arange(300.0)
    rotations = Rotation.from_rotvec(np.outer(3e-3 * frames, [0.6, 0.0, 0.8])).as_matrix()
    translations = np.outer(frames, [0.1, 0.2, -0.3])
    (smooth_r, smooth_t), peak = _smoothed_with_peak(rotations, translations, 1e6)
    assert _angle_between(smooth_r, rotations).max() < 1e-9
    np.testing.assert_allclose(smooth_t, translations, atol=1e-8)
    assert peak < 32 * 2**20


def test_smooth_rigid_share_blends_the_kernel_with_the_identity():
    rng = np.random.default_rng(2)
    T = 30
    rotations = Rotation.from_rotvec(rng.normal(scale=0.05, size=(T, 3))).as_matrix()
    translations = rng.normal(size=(T, 3))
    full_r, full_t = smooth_rigid(rotations, translations, strength=1.5)
    none_r, none_t = smooth_rigid(rotations, translations, strength=1.5, share=0.0)
    half_r, half_t = smooth_rigid(rotations, translations, strength=1.5, share=0.5)
    np.testing.assert_array_equal(none_r, rotations)
    np.testing.assert_array_equal(none_t, translations)
    # Translations are linear in the kernel: exactly halfway (to rounding).
    np.testing.assert_allclose(half_t, 0.5 * (full_t + translations), atol=1e-12)
    # Rotations are a weighted mean on SO(3): close to halfway for small angles.
    assert np.all(
        np.linalg.norm(half_r - rotations, axis=(1, 2)) < np.linalg.norm(full_r - rotations, axis=(1, 2)) + 1e-12
    )
    with pytest.raises(ValueError):
        smooth_rigid(rotations, translations, strength=1.5, share=1.5)
