"""Sample capture: real mesh, plausible smooth motion, capture-like noise, determinism, speed."""

import time

import numpy as np
import pytest

from mocapclean.demo_data import BENCH_NOISE_KINDS, NOISE_KINDS, SPLICE_BLEND, corrupt, sample_capture, sample_mesh
from mocapclean.energy.geometry import vertex_masses
from mocapclean.flow.rigid import split_rigid
from shapes import box_mesh


@pytest.fixture(scope="module")
def capture():
    return sample_capture(n_frames=96, seed=0)


def _second_difference_rms(frames):
    return np.sqrt(np.mean(np.sum((frames[2:] - 2 * frames[1:-1] + frames[:-2]) ** 2, axis=2)))


def test_the_mesh_is_pymeshlabs_cow():
    points, faces = sample_mesh()
    assert points.shape == (2904, 3) and faces.shape == (5804, 3)
    assert faces.min() == 0 and faces.max() == 2903
    assert np.all(vertex_masses(points, faces) > 0)


def test_shapes_and_metadata(capture):
    assert capture.clean.shape == capture.noisy.shape == (96, 2904, 3)
    assert capture.clean.dtype == capture.noisy.dtype == np.float64
    assert capture.fps == 24.0 and len(capture.spike_frames) == 2
    assert all(0 < f < 95 for f in capture.spike_frames)
    assert np.all(np.isfinite(capture.noisy))


def test_same_seed_same_capture_and_other_seed_other_noise(capture):
    again = sample_capture(n_frames=96, seed=0)
    np.testing.assert_array_equal(again.noisy, capture.noisy)
    other = sample_capture(n_frames=96, seed=1)
    np.testing.assert_array_equal(other.clean, capture.clean)
    assert not np.allclose(other.noisy, capture.noisy)


def test_noise_is_at_capture_level_with_spikes(capture):
    error = np.sqrt(np.mean(np.sum((capture.noisy - capture.clean) ** 2, axis=2), axis=1)) / capture.bbox_diagonal
    normal = np.delete(error, capture.spike_frames)
    assert 0.003 < np.median(normal) < 0.006
    assert np.all(error[list(capture.spike_frames)] > 3 * np.median(normal))


def test_clean_motion_is_smooth_and_the_noise_is_not(capture):
    # Frame-to-frame acceleration of the truth is far below that of the noisy capture.
    assert _second_difference_rms(capture.clean) < 0.1 * _second_difference_rms(capture.noisy)
    # ... but the truth does move: by a good part of the body over the clip.
    assert np.linalg.norm(capture.clean[-1] - capture.clean[0], axis=1).mean() > 0.1 * capture.bbox_diagonal


def test_motion_deforms_the_body_and_noise_shakes_it_whole(capture):
    masses = vertex_masses(capture.clean[0], capture.faces)
    clean = split_rigid(capture.clean, masses=masses)
    noisy = split_rigid(capture.noisy, masses=masses, reference=clean.reference)
    # Non-rigid: the registered shapes change over time by more than the noise.
    deformation = np.linalg.norm(clean.shapes - clean.reference, axis=2).max() / capture.bbox_diagonal
    assert deformation > 0.05
    # Whole-body jitter: the rigid trajectory of the noisy capture shakes from frame to frame.
    shake = _second_difference_rms(noisy.translations[:, None, :])
    assert shake > 4 * _second_difference_rms(clean.translations[:, None, :])
    assert 0.002 < shake / capture.bbox_diagonal < 0.01


def test_fast_enough_for_tests_and_the_demo():
    sample_capture(n_frames=8)
    start = time.perf_counter()
    sample_capture(n_frames=96, seed=3)
    assert time.perf_counter() - start < 1.0


def test_single_frame_without_spikes_and_invalid_arguments():
    assert sample_capture(n_frames=1, spikes=0).noisy.shape == (1, 2904, 3)
    with pytest.raises(ValueError):
        sample_capture(n_frames=0)
    with pytest.raises(ValueError):
        sample_capture(n_frames=3, spikes=2)
    with pytest.raises(ValueError):
        sample_capture(noise=-1.0)


def test_bench_kinds_add_the_splice_and_leave_the_test_kinds_alone():
    assert NOISE_KINDS == ("white", "regional", "pops", "shake")
    assert BENCH_NOISE_KINDS == NOISE_KINDS + ("corners",)
    with pytest.raises(ValueError, match="corners"):
        corrupt(np.zeros((8, 3, 3)), np.array([[0, 1, 2]]), "splice", 0.01)


def _turning_box(T):
    """The 452-vertex box turning slowly about z and drifting along x: a smooth clean motion."""
    points, faces = box_mesh()
    angle = 0.3 * np.arange(T)[:, None] / 24.0
    x, y = points[:, 0], points[:, 1]
    clean = np.stack(
        [
            np.cos(angle) * x - np.sin(angle) * y + 2.0 * angle,
            np.sin(angle) * x + np.cos(angle) * y,
            np.broadcast_to(points[:, 2], angle.shape[:1] + points[:, 2].shape),
        ],
        axis=2,
    )
    return clean, faces


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_corners_splice_a_rigidly_offset_take_with_two_velocity_corners(seed):
    T, level = 48, 0.005
    clean, faces = _turning_box(T)
    diagonal = float(np.linalg.norm(np.ptp(clean[0], axis=0)))
    noisy = corrupt(clean, faces, "corners", level, seed=seed)
    assert noisy.shape == clean.shape and noisy.dtype == np.float64
    np.testing.assert_array_equal(noisy, corrupt(clean, faces, "corners", level, seed=seed))
    moved = np.linalg.norm(noisy - clean, axis=2).max(axis=1) / diagonal
    # The first take is untouched up to the splice frame, drawn from the middle half (1e-15:
    # the identity rotation about the centroid rounds).
    splice = int(np.flatnonzero(moved > 1e-12)[0]) - 1
    assert T // 4 <= splice <= 3 * T // 4 - SPLICE_BLEND
    assert moved[: splice + 1].max() < 1e-12
    # Every frame is a rigid motion of the clean one (edge lengths kept) ...
    edges = faces[:, :2]
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(noisy[:, edges], axis=2), axis=3),
        np.linalg.norm(np.diff(clean[:, edges], axis=2), axis=3),
        rtol=1e-10,
    )
    # ... by an offset blended in linearly over SPLICE_BLEND frames, then held: the centroid
    # moves by level of the diagonal (the rotation is about the centroid), the vertices more.
    offset = (noisy - clean).mean(axis=1)
    shift = np.linalg.norm(offset, axis=1) / diagonal
    ramp = level * np.clip((np.arange(T) - splice) / SPLICE_BLEND, 0.0, 1.0)
    np.testing.assert_allclose(shift, ramp, rtol=1e-9, atol=1e-15)
    assert np.all(moved[splice + SPLICE_BLEND :] > level)
    # No jump in position, two corners: the offset's acceleration is at the blend's two ends,
    # a velocity change of level / SPLICE_BLEND of the diagonal per frame at each.
    kinks = np.linalg.norm(offset[2:] - 2 * offset[1:-1] + offset[:-2], axis=1) / diagonal
    assert (np.flatnonzero(kinks > 1e-12) + 1).tolist() == [splice, splice + SPLICE_BLEND]
    np.testing.assert_allclose(kinks[[splice - 1, splice + SPLICE_BLEND - 1]], level / SPLICE_BLEND, rtol=1e-9)
