"""Frames of one capture cleaned in different shots with its asset file come out the same.

``mocapclean prepare`` derives the asset as cleaning derives it from one capture
(:func:`mocapclean.clean.derive_asset`): reduced model, denoiser, restoring force and rigid
smoothing. A shot cleaned with the asset derives nothing of its own, so its frames depend on the
shot's extent only through the flow's reach from the shot's ends.
"""

from __future__ import annotations

import functools

import numpy as np

from mocapclean import demo_data
from mocapclean.chunks import reach
from mocapclean.clean import clean_curve, derive_asset
from mocapclean.energy import MeshTopology
from test_clean_noisy import _config, _rest

FRAMES = 72


@functools.lru_cache(maxsize=1)
def _capture():
    rest, faces, diagonal = _rest()
    clean = demo_data._animate(rest, np.arange(FRAMES) / 24.0, diagonal)
    return demo_data.corrupt(clean, faces, "white", 0.003, seed=2), MeshTopology.from_triangles(faces, len(rest))


def _asset(tmp_path, points, topology, config):
    path = tmp_path / "asset.npz"
    derive_asset([points], topology, config).save_asset(path)
    return path


def test_a_capture_cleaned_with_its_asset_is_cleaned_as_without_one(tmp_path):
    points, topology = _capture()
    config = _config()
    alone = clean_curve(points, topology, config, qa="none")
    with_asset = clean_curve(points, topology, config, qa="none", asset=_asset(tmp_path, points, topology, config))
    assert with_asset.choices["noise_model"] == "asset" and alone.choices["noise_model"] == "capture"
    assert with_asset.choices["denoise_rank"] == alone.choices["denoise_rank"] > 0
    # The same computation on the same numbers (an asset file stores float64 exactly); the
    # tolerance allows only for a BLAS that sums in another order between calls.
    assert np.abs(with_asset.points - alone.points).max() < 1e-9 * alone.bbox_diagonal


def test_overlapping_shots_cleaned_with_the_asset_agree_away_from_their_ends(tmp_path):
    points, topology = _capture()
    config = _config()
    asset = _asset(tmp_path, points, topology, config)
    whole = clean_curve(points, topology, config, qa="none", asset=asset)
    first, second = (0, 40), (32, FRAMES)
    shots = [clean_curve(points[a:b], topology, config, qa="none", asset=asset) for a, b in (first, second)]
    assert all(shot.converged.all() for shot in shots) and whole.converged.all()
    margin = reach(config)
    for (a, b), shot in zip((first, second), shots):
        inner = np.arange(a + margin if a > 0 else 0, b - margin if b < FRAMES else b)
        assert inner.size > 0
        gap = np.linalg.norm(shot.points[inner - a] - whole.points[inner], axis=2).max()
        # The bound: the same frames within 1e-3 of the diagonal in any shot.
        assert gap < 1e-3 * whole.bbox_diagonal, (a, b, gap / whole.bbox_diagonal)
    # Without the asset each shot derives its own denoiser and subspace, and they differ more.
    alone = clean_curve(points[: first[1]], topology, config, qa="none")
    inner = np.arange(first[1] - margin)
    own = np.linalg.norm(alone.points[inner] - whole.points[inner], axis=2).max()
    assert own > 1e-3 * whole.bbox_diagonal
