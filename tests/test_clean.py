"""Library orchestration of ``mocapclean clean`` on small meshes (full-order solver, few frames)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import grid_mesh
from mocapclean.clean import clean_curve, jitter
from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology


def _noisy_wave(n_frames=14, seed=0):
    rest, faces = grid_mesh(5, 4, quads=False)
    t = np.arange(n_frames)[:, None]
    clean = np.repeat(rest[None], n_frames, axis=0)
    clean[:, :, 1] = 0.4 * np.sin(0.25 * t + 0.6 * rest[None, :, 0])
    noise = 0.02 * np.random.default_rng(seed).standard_normal(clean.shape)
    return clean, clean + noise, MeshTopology.from_triangles(faces, len(rest))


CONFIG = dict(steps=6, tau=0.8, restore=0.2, rigid="keep", solver_tol=1e-6, solver_max_iter=30)


def test_restore_one_returns_the_input():
    _, noisy, topology = _noisy_wave()
    result = clean_curve(noisy, topology, CleanConfig(**{**CONFIG, "restore": 1.0}), solver="full")
    np.testing.assert_allclose(result.points, noisy, atol=1e-12)
    assert result.converged.all()
    np.testing.assert_allclose(result.metrics_out.gradient_norm, result.metrics_in.gradient_norm, equal_nan=True)


def test_cleaning_denoises_within_the_noise():
    clean, noisy, topology = _noisy_wave()
    result = clean_curve(noisy, topology, CleanConfig(**CONFIG), solver="full")
    diagonal = result.bbox_diagonal

    def error(points):
        return np.sqrt(np.mean(np.sum((points - clean) ** 2, axis=2)))

    assert result.converged.all()
    assert error(result.points) < 0.8 * error(noisy)
    assert jitter(result.points, diagonal) < 0.5 * jitter(noisy, diagonal)
    assert np.nansum(result.metrics_out.gradient_norm) < np.nansum(result.metrics_in.gradient_norm) / 5
    # No vertex moves further than the noise (plus the motion's own curvature) could explain.
    assert result.displacement_max.max() < 5 * 0.02 * np.sqrt(3)
    assert np.isnan(result.metrics_in.gradient_norm[[0, -1]]).all()
    assert np.isnan(result.metrics_in.energy[-1]) and np.isfinite(result.metrics_in.energy[:-1]).all()


@pytest.mark.parametrize("energy", ["cubature", "ghost"])
def test_reduced_cleaning_denoises_with_either_energy(energy):
    """The reduced solver on cubature elements (default) or the whole ghost denoises like full order."""
    clean, noisy, topology = _noisy_wave()
    config = CleanConfig(**CONFIG, reduced_energy=energy)
    result = clean_curve(noisy, topology, config, solver="reduced")
    assert result.model.reduced.parameters["energy"] == energy
    assert (result.model.reduced.cubature is not None) == (energy == "cubature")
    full = clean_curve(noisy, topology, CleanConfig(**CONFIG), solver="full")

    def error(points):
        return np.sqrt(np.mean(np.sum((points - clean) ** 2, axis=2)))

    assert result.converged.all()
    assert error(result.points) < 0.8 * error(noisy)
    assert abs(error(result.points) - error(full.points)) < 0.1 * error(full.points)


def test_windowed_and_parallel_equal_whole():
    _, noisy, topology = _noisy_wave(n_frames=34)
    whole = clean_curve(noisy, topology, CleanConfig(**CONFIG), solver="full")
    windowed = clean_curve(noisy, topology, CleanConfig(**CONFIG, window=22, overlap=18), solver="full")
    parallel = clean_curve(noisy, topology, CleanConfig(**CONFIG, window=22, overlap=18), solver="full", jobs=2)
    assert windowed.n_windows == 4
    tolerance = 1e-3 * whole.bbox_diagonal
    assert np.abs(windowed.points - whole.points).max() < tolerance
    # Worker processes compute each window as the serial run does, but their BLAS may sum in
    # another order: equal to far below the solver's tolerance.
    np.testing.assert_allclose(
        parallel.points, windowed.points, rtol=0, atol=CONFIG["solver_tol"] * whole.bbox_diagonal
    )
    # No extra jitter at the window border.
    assert jitter(windowed.points, whole.bbox_diagonal) <= jitter(whole.points, whole.bbox_diagonal) * 1.01


def test_rigid_channel_smooths_whole_body_shake():
    clean, _, topology = _noisy_wave()
    shake = 0.05 * np.random.default_rng(3).standard_normal((len(clean), 1, 3))
    shaken = clean + shake
    result = clean_curve(shaken, topology, CleanConfig(**{**CONFIG, "rigid": "smooth", "restore": 0.99}), solver="full")
    # A restoring force near 1 keeps the shapes; the rigid channel alone removes most of the shake
    # (frames held exactly, restore 1, keep their rigid placement too).
    assert np.abs(result.points - clean).mean() < 0.75 * np.abs(shake).mean()


def test_too_short_overlap_is_refused():
    _, noisy, topology = _noisy_wave(n_frames=26)
    with pytest.raises(Exception, match="overlap"):
        clean_curve(
            noisy, topology, CleanConfig(**{**CONFIG, "restore": 0.0, "steps": 20}, window=16, overlap=4), solver="full"
        )


@pytest.mark.parametrize("quads", [False, True])
def test_curve_metrics_equal_the_reference_energies_and_gradient_of_4(quads):
    from mocapclean.clean import curve_metrics
    from mocapclean.energy import shells_energy
    from mocapclean.flow.curve import gradient_norms, segment_energies

    rest, faces = grid_mesh(5, 4, quads=quads)
    counts = np.full(len(faces), faces.shape[1])
    topology = MeshTopology.from_polygons(counts, faces.ravel(), len(rest))
    points = _noisy_wave(n_frames=9)[1][:, : len(rest)]
    # A nearly collapsed triangle in one frame: its rest divisors are floored (the mean's derivative).
    points[4, 7] = points[4, 8] + 1e-7
    whole = curve_metrics(points, topology, first=0, stop=9, n_frames=9)
    np.testing.assert_allclose(whole.gradient_norm[1:-1], gradient_norms(points, topology.elements)[1:-1], rtol=1e-10)
    assert np.isnan(whole.gradient_norm[[0, -1]]).all() and np.isnan(whole.energy[-1])
    np.testing.assert_allclose(whole.energy[:-1], segment_energies(points, topology.elements), rtol=1e-12)
    np.testing.assert_allclose(
        whole.energy_back[:-1], shells_energy(points[1:], points[:-1], topology.elements), rtol=1e-12
    )
    second = points[2:] - 2 * points[1:-1] + points[:-2]
    np.testing.assert_allclose(whole.jitter[1:-1], np.sqrt(np.mean(np.sum(second**2, axis=2), axis=1)), rtol=1e-12)
    # A chunk with its context frames measures the same as the whole curve.
    part = curve_metrics(points[2:7], topology, first=3, stop=6, n_frames=9)
    for name in ("energy", "energy_back", "gradient_norm", "jitter"):
        np.testing.assert_allclose(getattr(part, name), getattr(whole, name)[3:6], rtol=1e-12)


def test_region_jitter_is_per_component_and_fast_qa_measures_every_eighth_frame():
    from mocapclean.clean import SAMPLED_STRIDE, curve_metrics, mesh_regions

    rest, faces = grid_mesh(3, 3, quads=False)
    # Two copies of the grid side by side: two components; only the second one shakes.
    two = np.concatenate([rest, rest + [10.0, 0.0, 0.0]])
    topology = MeshTopology.from_triangles(np.concatenate([faces, faces + len(rest)]), len(two))
    labels, names = mesh_regions(topology, two)
    assert names == ("component 1", "component 2") and np.bincount(labels).tolist() == [16, 16]
    points = np.repeat(two[None], 20, axis=0)
    shaking = labels == labels[-1]
    points[:, shaking, 1] += 0.01 * np.random.default_rng(0).standard_normal((20, 16))
    metrics = curve_metrics(points, topology, first=0, stop=20, n_frames=20, regions=labels, stride=SAMPLED_STRIDE)
    calm, shaky = metrics.region_jitter[1:-1, labels[0]], metrics.region_jitter[1:-1, labels[-1]]
    assert np.all(calm == 0.0) and np.all(shaky > 0.0)
    np.testing.assert_allclose(metrics.jitter[1:-1] ** 2, (calm**2 + shaky**2) / 2)
    measured = np.flatnonzero(np.isfinite(metrics.energy))
    assert measured.tolist() == [0, 8, 16] and np.flatnonzero(np.isfinite(metrics.gradient_norm)).tolist() == [8, 16]
    one_piece = MeshTopology.from_triangles(faces, len(rest))
    labels, names = mesh_regions(one_piece, rest)
    assert names[0] == "cluster 1" and len(names) == len(np.unique(labels)) > 1


def test_qa_none_measures_only_displacement_and_convergence():
    _, noisy, topology = _noisy_wave()
    full = clean_curve(noisy, topology, CleanConfig(**CONFIG), solver="full")
    none = clean_curve(noisy, topology, CleanConfig(**CONFIG), solver="full", qa="none")
    np.testing.assert_array_equal(none.points, full.points)
    np.testing.assert_array_equal(none.displacement_max, full.displacement_max)
    assert np.isnan(none.metrics_in.energy).all() and np.isnan(none.metrics_out.jitter).all()
    assert np.isfinite(full.metrics_out.jitter[1:-1]).all() and (full.frame_diagonals > 0).all()


@pytest.mark.filterwarnings("error")
def test_a_mesh_whose_triangles_have_no_area_is_cleaned():
    # Four points on a line far from the origin (what float32 leaves of a tiny quad at 1e4):
    # every triangle has zero area, so the rigid fit cannot weigh the vertices by area.
    line = np.array([[1e4, 1e4, 1e4], [1e4, 1e4, 1e4], [1e4 + 1e-3, 1e4, 1e4], [1e4 + 1e-3, 1e4, 1e4]])
    points = np.repeat(line[None], 6, axis=0)
    points[3, 2, 0] += 1e-3
    topology = MeshTopology.from_triangles(np.array([[0, 1, 2], [0, 2, 3]]), 4)
    result = clean_curve(points, topology, CleanConfig(steps=2, restore=0.5), solver="full", qa="none")
    assert np.all(np.isfinite(result.points)) and result.points.shape == points.shape
