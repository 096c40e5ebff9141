"""Cleaning noisy captures with the default config: every frame converges and gets better, no new jumps.

A small creature-like motion (pymeshlab's cow coarsened to 600 vertices, a bend and twist along
the body and a sway) under each noise kind of :func:`mocapclean.demo_data.corrupt`, cleaned by the
shipped ``mocap_denoise.toml`` untuned (a small ghost mesh, to stay fast).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from mocapclean import demo_data
from mocapclean.clean import CleanModel, clean_curve
from mocapclean.config import CleanConfig, load_config
from mocapclean.energy import MeshTopology
from shapes import coarse_sample_mesh

CONFIG = Path(__file__).resolve().parents[1] / "sample_configs" / "mocap_denoise.toml"
FRAMES = 32
LEVEL = 0.003


@functools.lru_cache(maxsize=1)
def _rest():
    return coarse_sample_mesh(600)


@functools.lru_cache(maxsize=1)
def _motion():
    rest, faces, diagonal = _rest()
    return demo_data._animate(rest, np.arange(FRAMES) / 24.0, diagonal), faces


def _config(**overrides):
    return CleanConfig(**{**load_config(CONFIG), "ghost_vertices": 200, **overrides})


def _frame_error(points, clean):
    return np.sqrt(np.mean(np.sum((points - clean) ** 2, axis=2), axis=1))


def _acceleration(points):
    return np.sqrt(np.mean(np.sum((points[2:] - 2 * points[1:-1] + points[:-2]) ** 2, axis=2), axis=1))


def new_jumps(output, source, *, reach=3, margin=1.05):
    """Frames whose RMS acceleration exceeds ``margin`` times the input's largest within ``reach`` frames.

    A cleaning that adds no discontinuity keeps every frame's acceleration within what the input
    had nearby; the margin allows for the rounding of a float32 cache.
    """
    a_out, a_in = _acceleration(output), _acceleration(source)
    padded = np.pad(a_in, reach, mode="edge")
    local = np.max(np.lib.stride_tricks.sliding_window_view(padded, 2 * reach + 1), axis=1)
    return np.flatnonzero(a_out > margin * local) + 1


@functools.cache
def _cleaned(kind):
    clean, faces = _motion()
    noisy = demo_data.corrupt(clean, faces, kind, LEVEL, seed=1)
    topology = MeshTopology.from_triangles(faces, clean.shape[1])
    return clean, noisy, clean_curve(noisy, topology, _config())


@pytest.mark.parametrize("kind", demo_data.NOISE_KINDS)
def test_every_frame_converges_gets_better_and_has_no_new_jump(kind):
    clean, noisy, result = _cleaned(kind)
    assert result.converged.all()
    before, after = _frame_error(noisy, clean), _frame_error(result.points, clean)
    if kind == "shake":
        # Shake is six random numbers per frame: a frame that happened to be shaken little gets
        # some of its neighbours' shake from any smoother (here a few of 32 frames, up to 2.6x).
        assert np.max(after / before) < 3.0
    else:
        # Per-vertex noise: every frame's error concentrates, and every frame gets better; frames
        # without noise (between pops) may gain rounding, 1e-5 of the diagonal.
        worse = np.flatnonzero(after >= before + 1e-5 * result.bbox_diagonal)
        assert worse.size == 0, f"frames made worse: {worse}"
    assert np.sqrt(np.mean(after**2)) < 0.8 * np.sqrt(np.mean(before**2))
    assert new_jumps(result.points, noisy).size == 0


def test_pops_are_replaced_by_their_neighbours_and_reported():
    clean, noisy, result = _cleaned("pops")
    popped = np.flatnonzero(_frame_error(noisy, clean) > 0)
    assert sorted(result.choices["pops"]) == popped.tolist()
    before, after = _frame_error(noisy, clean), _frame_error(result.points, clean)
    # What remains is the motion's own curvature between the neighbours (fast motion, 24 fps).
    assert np.all(after[popped] < 0.5 * before[popped])


def test_strengths_follow_the_noise():
    _, _, white = _cleaned("white")
    clean, faces = _motion()
    topology = MeshTopology.from_triangles(faces, clean.shape[1])
    untouched = clean_curve(clean, topology, _config())
    # A clean animation: no flow chosen, no vertex moved by more than 1e-5 of the diagonal (the
    # fourth differences of its fast sway read as noise of 1e-5 of the diagonal, and the rigid
    # channel's quadratic kernel passes such motion).
    assert untouched.choices["restore"] == 1.0 and untouched.choices["denoise_rank"] is None
    assert np.max(np.linalg.norm(untouched.points - clean, axis=2)) < 1e-5 * untouched.bbox_diagonal
    assert white.choices["noise_level"] > 100 * untouched.choices["noise_level"]
    _, _, shaken = _cleaned("shake")
    assert shaken.choices["rigid_strength"] > 0.0


@pytest.mark.parametrize("speed", [4.0, 8.0])
def test_fast_clean_motion_is_kept(speed):
    # The motion played 4 and 8 times faster (its bob then has a period of 3 frames): fourth
    # differences read it as noise; the frames' spectrum and the periodogram tell it is not.
    rest, faces, diagonal = _rest()
    fast = demo_data._animate(rest, speed * np.arange(FRAMES) / 24.0, diagonal)
    result = clean_curve(fast, MeshTopology.from_triangles(faces, len(rest)), _config(), qa="none")
    assert result.choices["restore"] == 1.0
    assert result.choices["rigid_strength"] == 0.0 or result.choices["rigid_share"] == 0.0
    assert np.max(np.linalg.norm(result.points - fast, axis=2)) < 1e-5 * diagonal


def test_reduced_and_full_order_agree_on_noisy_frames():
    clean, faces = _motion()
    noisy = demo_data.corrupt(clean, faces, "white", LEVEL, seed=2)[:12]
    topology = MeshTopology.from_triangles(faces, clean.shape[1])
    # A restoring force given, so that the flow runs (on this short clip 'auto' would not).
    config = _config(restore=0.3, rigid="keep", ghost_vertices=300)
    reduced = clean_curve(noisy, topology, config)
    full = clean_curve(noisy, topology, config, solver="full")
    assert reduced.converged.all() and full.converged.all()
    # rigid='keep', and both flows' shapes are registered onto the same reference: no fit needed.
    gap = np.max(np.linalg.norm(reduced.points - full.points, axis=2), axis=1) / reduced.bbox_diagonal
    assert np.all(gap < 1e-3), gap


def test_frames_the_reduced_solve_leaves_are_solved_again_on_the_whole_ghost_mesh(monkeypatch):
    clean, faces = _motion()
    noisy = demo_data.corrupt(clean, faces, "white", LEVEL, seed=3)[:16]
    topology = MeshTopology.from_triangles(faces, clean.shape[1])
    config = _config(restore=0.3)
    on_ghost = clean_curve(noisy, topology, dataclasses.replace(config, reduced_energy="ghost"), qa="none")
    starve = CleanModel.window_solver

    def starved(model, shapes):
        # The cubature solve gets one iteration per averaging problem: noisy frames need more.
        solver = starve(model, shapes)
        solver.max_iterations = 1
        return solver

    monkeypatch.setattr(CleanModel, "window_solver", starved)
    result = clean_curve(noisy, topology, config, qa="none")
    assert result.converged.all() and on_ghost.converged.all()
    assert len(result.choices["fallback_frames"]) > 0
    # Each problem the starved solve leaves is solved on the whole ghost mesh in its step; those
    # it solves in one iteration keep the cubature's answer: within the bound of the
    # reduced solve's accuracy (1e-3 of the diagonal) of the flow on the ghost.
    gap = np.linalg.norm(result.points - on_ghost.points, axis=2).max()
    assert gap < 1e-3 * result.bbox_diagonal
    # Without the fallback the starved frames are left unconverged.
    monkeypatch.setattr(CleanModel, "fallback_solver", lambda model, shapes: None)
    assert not clean_curve(noisy, topology, config, qa="none").converged.all()


def _busy_motion(n_frames=24, modes=20, seed=11):
    """Fast motion of many modes in few frames (a gallop's kind): smooth bends of the rest shape,
    each at its own 0.15-0.45 cycles a frame, of 1 % of the diagonal."""
    rest, faces, diagonal = _rest()
    rng = np.random.default_rng(seed)
    centred = (rest - rest.mean(axis=0)) / diagonal
    waves = rng.normal(size=(modes, 3)) * 0.75
    directions = rng.normal(size=(modes, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    spatial = np.sin(2 * np.pi * centred @ waves.T + rng.uniform(0, 2 * np.pi, modes))  # (n, modes)
    t = np.arange(n_frames)[:, None]
    temporal = np.sin(2 * np.pi * rng.uniform(0.15, 0.45, modes) * t + rng.uniform(0, 2 * np.pi, modes))
    motion = 0.01 * diagonal * np.einsum("tk,nk,kc->tnc", temporal, spatial, directions)
    return rest + motion, faces, diagonal


def test_fast_motion_of_many_modes_in_a_short_clip_is_kept():
    # 20 modes in 24 frames: the frames' spectrum is all motion and so are their fourth
    # differences; only noise rough in space can be told apart, and this motion has none.
    busy, faces, diagonal = _busy_motion()
    topology = MeshTopology.from_triangles(faces, busy.shape[1])
    result = clean_curve(busy, topology, _config(), qa="none")
    assert np.max(np.linalg.norm(result.points - busy, axis=2)) < 1e-3 * diagonal
    # With noise on every vertex, no frame gets worse than it came in.
    noisy = demo_data.corrupt(busy, faces, "white", LEVEL, seed=4)
    out = clean_curve(noisy, topology, _config(), qa="none").points
    assert np.all(_frame_error(out, busy) <= _frame_error(noisy, busy))


@pytest.mark.parametrize("name", ["transition_smoothing", "strong_fairing"])
def test_the_fairing_configs_converge_and_lower_the_jitter_of_a_noisy_capture(name):
    """The configs without a restoring force on a noisy capture: every frame converges, the jitter
    falls well below the input's and no frame inside the range gets an acceleration above what the
    input had nearby."""
    clean, faces = _motion()
    noisy = demo_data.corrupt(clean, faces, "white", LEVEL, seed=11)
    topology = MeshTopology.from_triangles(faces, noisy.shape[1])
    path = CONFIG.parent / f"{name}.toml"
    config = CleanConfig(**{**load_config(path), "ghost_vertices": 200, "steps": 24})
    result = clean_curve(noisy, topology, config, qa="none")
    assert result.converged.all()
    assert _acceleration(result.points).mean() < 0.5 * _acceleration(noisy).mean()
    # The range's ends are held, so the faired motion may meet them at an angle; inside, no jump.
    jumps = new_jumps(result.points, noisy)
    assert np.all((jumps == 1) | (jumps == FRAMES - 2))


def test_the_cubature_takes_at_most_the_configured_elements_per_kind():
    clean, faces = _motion()
    noisy = demo_data.corrupt(clean, faces, "white", LEVEL, seed=5)[:12]
    topology = MeshTopology.from_triangles(faces, clean.shape[1])
    wide = clean_curve(noisy, topology, _config(), qa="none")
    capped = clean_curve(noisy, topology, _config(cubature_elements=5), qa="none")
    # Three kinds (edges, faces, hinges), at most 5 each; uncapped the fit takes more.
    assert 3 <= capped.model.n_cubature_elements <= 15 < wide.model.n_cubature_elements
    assert capped.converged.all()
