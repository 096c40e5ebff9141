"""The flow's examples: noise level, low-rank denoising, pops and strengths chosen from the data."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocapclean.flow import denoise


def _low_rank_motion(n_frames=60, n_points=400, rank=3, seed=0):
    """A smooth motion of ``rank`` modes: ``(T, n, 3)``, unit-scale coordinates."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(n_points, 3))
    modes = rng.normal(size=(rank, n_points, 3)) * 0.3
    t = np.arange(n_frames) / n_frames
    weights = np.stack([np.sin(2 * np.pi * (k + 1) * 0.5 * t + k) for k in range(rank)], axis=1)
    return rest + np.einsum("tk,knc->tnc", weights, modes)


def test_noise_level_recovers_white_noise_and_ignores_smooth_motion():
    clean = _low_rank_motion()
    rng = np.random.default_rng(1)
    sigma = 0.01
    noisy = clean + rng.normal(scale=sigma, size=clean.shape)
    # Per vertex the median of 168 fourth differences (about 10% sampling error), then the median
    # over vertices: within 5% (the median of a per-vertex median is biased by about 1%).
    assert denoise.noise_level([noisy]) == pytest.approx(sigma, rel=0.05)
    assert denoise.noise_level([noisy[:, :, 0]]) == pytest.approx(sigma, rel=0.05)
    assert denoise.spectral_noise_level(noisy) == pytest.approx(sigma, rel=0.05)
    # A cubic in time has no fourth difference at all.
    t = np.arange(30.0)[:, None, None]
    cubic = 1.0 + t * 0.1 + t**2 * 0.01 + t**3 * 1e-3 + np.zeros((1, 5, 3))
    assert denoise.noise_level([cubic]) < 1e-10
    assert denoise.noise_level([noisy[:4]]) == 0.0


def test_low_rank_frames_remove_white_noise_from_every_frame_and_keep_clean_frames():
    clean = _low_rank_motion()
    rng = np.random.default_rng(2)
    noisy = clean + rng.normal(scale=0.02, size=clean.shape)
    lowrank = denoise.LowRankFrames.fit(noisy, 0.02, max_rank=30)
    assert lowrank.rank == 3
    out, kept = lowrank.denoise(noisy)
    before = np.sqrt(np.mean(np.sum((noisy - clean) ** 2, axis=2), axis=1))
    after = np.sqrt(np.mean(np.sum((out - clean) ** 2, axis=2), axis=1))
    # The residual outside the 3 modes is noise: (nearly) dropped (its energy over 1200 directions
    # fluctuates by 4% per frame, so a few frames keep a few percent); what remains is the mean's
    # noise (1/sqrt(60) of it) and that of the estimated modes: measured 0.26-0.38 of the error.
    assert np.all(kept < 0.2) and np.median(kept) == 0.0
    assert np.max(after / before) < 0.5
    # Without noise nothing is taken away.
    exact = denoise.LowRankFrames.fit(clean, denoise.noise_level([clean]), max_rank=30)
    np.testing.assert_allclose(exact.denoise(clean)[0], clean, atol=1e-9)


def test_residual_detail_above_the_noise_is_kept():
    clean = _low_rank_motion(rank=2)
    rng = np.random.default_rng(3)
    # Frame 20 has detail no principal component of the others carries, 30x the noise.
    detail = np.zeros_like(clean)
    detail[20] = rng.normal(scale=0.3, size=clean.shape[1:])
    noisy = clean + detail + rng.normal(scale=0.01, size=clean.shape)
    lowrank = denoise.LowRankFrames.fit(np.delete(noisy, 20, axis=0), 0.01, max_rank=30)
    out, kept = lowrank.denoise(noisy)
    assert kept[20] > 0.99
    assert np.sqrt(np.mean((out[20] - clean[20] - detail[20]) ** 2)) < 0.02


def test_find_pops_finds_a_single_frame_pop_but_not_fast_smooth_motion():
    clean = _low_rank_motion()
    rng = np.random.default_rng(4)
    noisy = clean + rng.normal(scale=0.005, size=clean.shape)
    noisy[17] += rng.normal(scale=0.03, size=clean.shape[1:])
    sigma = denoise.noise_level([noisy])
    np.testing.assert_array_equal(denoise.find_pops(noisy, sigma), [17])
    # Fast oscillation (a period of 6 frames) is not a pop: neighbouring frames are alike.
    t = np.arange(60)[:, None, None]
    fast = clean + 0.5 * np.sin(2 * np.pi * t / 6.0)
    assert denoise.find_pops(fast, denoise.noise_level([fast])).size == 0


def test_flow_transfer_passes_constant_curves_and_straight_lines_inside():
    H = denoise.flow_transfer(20, steps=8, tau=0.5, restore=0.1)
    np.testing.assert_allclose(H.sum(axis=1), 1.0, atol=1e-12)
    line = np.arange(20.0)
    # Straight lines pass unchanged away from the (free) ends.
    np.testing.assert_allclose((H @ line)[8:-8], line[8:-8], atol=1e-9)
    np.testing.assert_allclose(denoise.flow_transfer(20, steps=8, tau=0.5, restore=1.0), np.eye(20))


def test_choose_restore_keeps_clean_motion_and_smooths_noisy_slow_motion():
    t = np.linspace(0, 1, 80)
    slow = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * 0.5 * t)], axis=1)
    restore, risks = denoise.choose_restore([slow], steps=8, tau=0.5, scale=2.0)
    assert restore == 1.0 and risks.shape == (len(denoise.RESTORE_CANDIDATES),)
    noisy = slow + np.random.default_rng(5).normal(scale=0.05, size=slow.shape)
    chosen, _ = denoise.choose_restore([noisy], steps=8, tau=0.5, scale=2.0)
    assert chosen < 0.3
    assert denoise.choose_restore([noisy], steps=0, tau=0.5, scale=2.0)[0] == 1.0


def test_choose_rigid_strength_smooths_shake_only():
    T = 60
    angles = np.linspace(0, 1.0, T)
    rotations = Rotation.from_rotvec(angles[:, None] * [0.0, 0.0, 1.0]).as_matrix()
    translations = np.stack([np.linspace(0, 2, T), np.zeros(T), np.zeros(T)], axis=1)
    assert denoise.choose_rigid_strength(rotations, translations, radius=1.0)[0] == 0.0
    rng = np.random.default_rng(6)
    shaken = Rotation.from_rotvec(rng.normal(scale=0.01, size=(T, 3))).as_matrix() @ rotations
    strength, _ = denoise.choose_rigid_strength(shaken, translations + rng.normal(scale=0.01, size=(T, 3)), radius=1.0)
    assert strength >= 1.0


def test_choose_rigid_strength_keeps_fast_periodic_motion():
    # A sway of three frames' period and a bob: clean, but fourth differences read it as noise.
    T = 48
    t = np.arange(T)
    rotations = Rotation.from_rotvec((0.1 * np.sin(2 * np.pi * t / 3.0))[:, None] * [0.0, 1.0, 0.0]).as_matrix()
    translations = np.stack([0.02 * t, 0.05 * np.sin(2 * np.pi * t / 5.0), np.zeros(T)], axis=1)
    assert denoise.noise_level([translations[:, 1]]) > 1e-3
    assert denoise.periodogram_noise_level(translations[:, 1]) < 0.1 * denoise.noise_level([translations[:, 1]])
    assert denoise.choose_rigid_strength(rotations, translations, radius=1.0)[0] == 0.0


def test_rigid_smoothing_share_follows_the_risk_a_smoother_removes():
    # Broadband motion that is all signal: the estimate reads it as noise, but smoothing it costs
    # about as much as it would remove.
    rng = np.random.default_rng(3)
    T = 48
    walk = np.cumsum(np.cumsum(rng.normal(size=(T, 3)), axis=0), axis=0) * 1e-3
    rough = walk + 0.3 * np.sin(2 * np.pi * np.outer(np.arange(T), [0.11, 0.17, 0.23]))
    _, risks = denoise.choose_rigid_strength(np.broadcast_to(np.eye(3), (T, 3, 3)), rough, radius=1.0)
    assert risks.min() > 0.6 * risks[0] and denoise.smoothing_share(risks) == 0.0
    # Noise on a slow trajectory: the smoother removes most of its risk, and is applied in full.
    slow = np.outer(np.linspace(0.0, 1.0, T), [1.0, 0.5, -0.25])
    # (SURE's gain on such a trajectory is 0.7-1.1 over seeds 0-4; 0.99 for this one.)
    noisy = slow + np.random.default_rng(0).normal(scale=0.05, size=walk.shape)
    _, risks = denoise.choose_rigid_strength(np.broadcast_to(np.eye(3), (T, 3, 3)), noisy, radius=1.0)
    assert denoise.smoothing_share(risks) == 1.0


def test_periodogram_noise_level_reads_white_noise():
    rng = np.random.default_rng(4)
    # The median of 100 exponential values: within 20 % (about 2.5 standard errors).
    series = rng.normal(scale=0.3, size=400) + np.linspace(0.0, 5.0, 400)
    assert denoise.periodogram_noise_level(series) == pytest.approx(0.3, rel=0.2)
    assert denoise.periodogram_noise_level(series[:7]) == 0.0


def test_choose_restore_scales_coordinate_noise_by_the_noise_share():
    # A fast clean motion whose fourth differences read as noise: with the share of it that the
    # frames' spectrum confirms (none), no flow is chosen.
    t = np.arange(40)
    fast = np.stack([np.sin(2 * np.pi * t / 4.5), np.cos(2 * np.pi * t / 6.0)], axis=1)
    assert denoise.choose_restore([fast], steps=8, tau=0.5, scale=2.0)[0] < 1.0
    assert denoise.choose_restore([fast], steps=8, tau=0.5, scale=2.0, noise_share=1e-6)[0] == 1.0


def test_components_near_the_noise_are_shrunk_not_cut():
    # A rank-3 motion whose third component stands just above the noise bulk, and one below it.
    rng = np.random.default_rng(8)
    S, m, sigma = 40, 600, 0.01
    bulk = sigma * np.sqrt(m)  # the noise's singular values reach about sigma (sqrt(m) + sqrt(S))
    directions = np.linalg.qr(rng.normal(size=(m, 4)))[0]
    scores = np.linalg.qr(rng.normal(size=(S, 4)))[0]
    strengths = np.array([30.0, 10.0, 1.6, 0.8]) * bulk
    clean = (scores * strengths) @ directions.T
    frames = (clean + rng.normal(scale=sigma, size=clean.shape)).reshape(S, m // 3, 3)
    lowrank = denoise.LowRankFrames.fit(frames, sigma, max_rank=10)
    # Strong components are nearly kept, the weak one is shrunk, the one below the bulk dropped
    # (and whatever components the noise itself made just above the bulk are shrunk to little).
    assert lowrank.gains[0] > 0.99 and lowrank.gains[1] > 0.95
    assert 0.05 < lowrank.gains[2] < 0.8
    denoised, _ = lowrank.denoise(frames)
    err = np.linalg.norm(denoised.reshape(S, -1) - clean) / np.linalg.norm(frames.reshape(S, -1) - clean)
    assert err < 0.5


def _grid_mesh(side=24):
    """A flat ``side x side`` grid of unit spacing: points ``(side^2, 3)`` and its edges ``(e, 2)``."""
    i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    points = np.stack([i.ravel(), j.ravel(), np.zeros(side * side)], axis=1).astype(np.float64)
    index = i * side + j
    edges = np.concatenate(
        [
            np.stack([index[:-1].ravel(), index[1:].ravel()], axis=1),
            np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], axis=1),
        ]
    )
    return points, edges


def test_spatial_noise_level_sees_rough_noise_and_not_fast_smooth_motion():
    points, edges = _grid_mesh()
    rng = np.random.default_rng(4)
    T = 24
    # Fast motion smooth in space: waves over the grid whose phases move by 0.4 cycles a frame.
    t = np.arange(T)[:, None, None]
    phase = 2 * np.pi * (0.4 * t + points[None, :, :1] / 24.0 + np.array([0.0, 0.3, 0.6]))
    moving = points + 0.05 * np.sin(phase)
    sigma = 0.01
    # Fourth differences read the motion as noise; their one-ring Laplacian keeps (1 - cos k) / 2
    # of a wave of k = 2 pi / 24 a grid step: 1.7 %.
    assert denoise.noise_level([moving]) > 5 * sigma
    assert denoise.spatial_noise_level([moving], edges, len(points)) < 0.03 * denoise.noise_level([moving])
    noisy = moving + rng.normal(scale=sigma, size=moving.shape)
    # Noise independent between vertices is measured whole (the motion's roughness, 12 % of the
    # noise's, adds under 1 % in quadrature), within the sampling error of a median of 60 values a vertex.
    rough = denoise.spatial_noise_level([noisy], edges, len(points))
    assert rough == pytest.approx(sigma, rel=0.1)
    # What is left after the motion's own roughness at most: never more than measured, never negative.
    assert 0.0 <= denoise.rough_noise(rough, denoise.noise_level([noisy])) <= rough
    assert denoise.rough_noise(0.01, 1.0) == 0.0


def test_motion_fills_frames_tells_high_rank_motion_from_noise():
    clean = _low_rank_motion(n_frames=24, rank=3)
    rng = np.random.default_rng(5)
    noisy = clean + rng.normal(scale=0.01, size=clean.shape)
    assert not denoise.motion_fills_frames(noisy, 0.01)
    busy = _low_rank_motion(n_frames=24, rank=20)
    assert denoise.motion_fills_frames(busy + rng.normal(scale=0.01, size=busy.shape), 0.01)
    assert not denoise.motion_fills_frames(busy, 0.0)
