"""Chunks of a shot: ``clean --frames --handles``, ``assemble``, and ranges blended into the source.

Small meshes and the full-order solver, so that the file runs in seconds.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean import chunks
from mocapclean.cli import cli
from mocapclean.config import CleanConfig

FAST = ["--solver", "full", "--steps", "3", "--restore", "0.3", "--quiet"]
PRIM = "/World/mesh"


@pytest.fixture
def shot(tmp_path):
    rest, faces = grid_mesh(4, 3, quads=False)
    points = wave_motion(rest, 40, seed=4)
    return make_usd_cache(tmp_path, points, faces, normals=True, velocities=True), points


def _invoke(*args):
    return CliRunner().invoke(cli, [*map(str, args)], catch_exceptions=False)


def composed(layer, source, times):
    """Points of the mesh on a stage of ``layer`` over ``source``, at ``times``."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    stage.GetRootLayer().subLayerPaths = [str(layer), str(source)]
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(PRIM)).GetPointsAttr()
    return np.array([np.asarray(attr.Get(float(t))) for t in times], dtype=np.float64)


def _diagonal(points):
    flat = points.reshape(-1, 3)
    return float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0)))


def _chunked(path, tmp_path, ranges, shot_range):
    """Clean each range with default handles clipped to ``shot_range``, as the batch pipeline does."""
    reach = chunks.reach(CleanConfig(steps=3, restore=0.3))
    layers = []
    for a, b in ranges:
        layer = tmp_path / f"chunk_{a:g}.usda"
        handles = f"{min(reach, a - shot_range[0])}:{min(reach, shot_range[1] - b)}"
        result = _invoke("clean", path, "--frames", f"{a}:{b}", "--handles", handles, "-o", layer, *FAST)
        assert result.exit_code == 0, result.output
        layers.append(layer)
    return layers


@pytest.mark.parametrize("frames", [None, (5, 30)], ids=["whole-shot", "part-of-the-shot"])
def test_chunked_and_assembled_equals_cleaning_the_whole_shot(shot, tmp_path, frames):
    path, points = shot
    whole = tmp_path / "whole.usda"
    result = _invoke("clean", path, "-o", whole, *FAST, *(["--frames", f"{frames[0]}:{frames[1]}"] if frames else []))
    assert result.exit_code == 0, result.output
    lo, hi = frames or (1, 40)
    edges = np.linspace(lo, hi + 1, 4).round().astype(int)
    layers = _chunked(path, tmp_path, [(a, b - 1) for a, b in zip(edges[:-1], edges[1:])], (lo, hi))
    out = tmp_path / "shot.usdc"
    # Given out of order: assembling sorts them by time.
    result = _invoke("assemble", *layers[::-1], "-o", out)
    assert result.exit_code == 0, result.output
    times = np.arange(1, 41)
    difference = np.abs(composed(out, path, times) - composed(whole, path, times)).max()
    assert difference < 1e-3 * _diagonal(points)
    report = json.loads(out.with_suffix(".report.json").read_text())
    summary = report["meshes"][0]["summary"]
    assert summary["frame_range"] == [lo, hi] and summary["n_frames"] == hi - lo + 1
    assert [f["time"] for f in report["meshes"][0]["frames"]] == list(range(lo, hi + 1))


def test_a_chunk_holds_only_its_frames(shot, tmp_path):
    from pxr import Sdf

    path, _ = shot
    layer = tmp_path / "chunk.usda"
    result = _invoke("clean", path, "--frames", "10:20", "--handles", "4", "-o", layer, *FAST)
    assert result.exit_code == 0, result.output
    assert Sdf.Layer.FindOrOpen(str(layer)).ListTimeSamplesForPath(f"{PRIM}.points") == list(range(10, 21))
    report = json.loads(layer.with_suffix(".report.json").read_text())
    assert report["meshes"][0]["summary"]["frame_range"] == [10, 20]
    assert report["parameters"]["handles"] == [4, 4]


def test_a_range_blends_into_the_source_at_both_ends(shot, tmp_path):
    path, points = shot
    out = tmp_path / "range.usda"
    result = _invoke("clean", path, "--frames", "10:25", "-o", out, *FAST)
    assert result.exit_code == 0, result.output
    times = np.arange(1, 41)
    played = composed(out, path, times)
    cleaned = np.linalg.norm(played - points, axis=2).max(axis=1)
    # The range's end frames are the source's (no jump into the untouched frames); inside it is cleaned.
    assert cleaned[9] < 1e-6 and cleaned[24] < 1e-6
    assert cleaned[16] > 1e-3 * _diagonal(points)
    step = np.linalg.norm(np.diff(played, axis=0), axis=2).max(axis=1)
    source_step = np.linalg.norm(np.diff(points, axis=0), axis=2).max(axis=1)
    assert step[25] == pytest.approx(source_step[25], abs=1e-6) and step[8] == pytest.approx(source_step[8], abs=1e-6)
    # The cross-fade does not make a new corner: no step in the range beyond the largest of the source's.
    assert step[9:25].max() <= source_step[9:25].max() + 1e-6


@pytest.mark.parametrize(
    "ranges, message",
    [
        ([(1, 15), (17, 40)], "leave a gap: samples 16..16 are in neither"),
        ([(1, 20), (18, 40)], "overlap"),
    ],
    ids=["gap", "overlap"],
)
def test_chunks_with_a_gap_or_an_overlap_are_refused_in_one_line(shot, tmp_path, ranges, message):
    path, _ = shot
    layers = _chunked(path, tmp_path, ranges, (1, 40))
    out = tmp_path / "shot.usda"
    result = _invoke("assemble", *layers, "-o", out)
    assert result.exit_code == 1 and message in result.output
    assert all(str(layer) in result.output for layer in layers)
    assert len(result.output.strip().splitlines()) == 1 and not out.exists()


def test_assemble_refuses_a_layer_that_is_not_a_chunk(shot, tmp_path):
    path, _ = shot
    whole = tmp_path / "whole.usda"
    assert _invoke("clean", path, "-o", whole, *FAST).exit_code == 0
    result = _invoke("assemble", whole, "-o", tmp_path / "shot.usda")
    assert result.exit_code == 1 and "not a chunk layer" in result.output


def test_plan_chunks_partitions_the_range():
    plan = chunks.plan_chunks(100, 30, limit=(10, 95))
    assert plan[0][0] == 10 and plan[-1][1] == 95
    assert all(b == c for (_, b), (c, _) in zip(plan, plan[1:]))
    assert {b - a for a, b in plan} <= {28, 29}
    assert chunks.plan_chunks(5, 48) == [(0, 5)]


def test_read_range_clips_its_handles_and_blends_only_inside_the_capture():
    span = chunks.read_range(50, (10, 20), (8, 8), limit=(5, 50))
    assert span.read == (5, 28) and span.blend_start and span.blend_end
    assert not chunks.read_range(50, (0, 50), (8, 8)).blend_start
    weights = chunks.blend_weights(20, 5, at_start=True, at_end=False)
    assert weights[0] == 0.0 and weights[5:].min() == 1.0 and np.all(np.diff(weights) >= 0)


@pytest.mark.parametrize("handles", ["x", "-2", "1:2:3"])
def test_bad_handles_are_refused_in_one_line(shot, tmp_path, handles):
    path, _ = shot
    result = _invoke("clean", path, "--frames", "10:20", "--handles", handles, "-o", tmp_path / "c.usda", *FAST)
    assert result.exit_code == 1 and f"--handles '{handles}'" in result.output
    assert len(result.output.strip().splitlines()) == 1 and not (tmp_path / "c.usda").exists()
