"""The USD writers fed by windows of frames: crate layers saved in parts, with real pxr layers.

A crate output saved every ``flush_bytes`` must be the same layer as one saved once (points
float32-exact, extents, velocities across window borders, blocked attributes, metadata, prim
paths), take its frames lazily, and leave no file when a window fails.
"""

from __future__ import annotations

import weakref

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean import __version__, io
from mocapclean.errors import MeshError
from mocapclean.io import usd

N_FRAMES = 40
PRIM = "/World/mesh"


@pytest.fixture
def long_usd(tmp_path):
    """A 40-frame triangle grid with normals, velocities and UVs, and its points."""
    rest, faces = grid_mesh(5, 4, quads=False)
    points = wave_motion(rest, N_FRAMES, seed=3)
    return make_usd_cache(tmp_path, points, faces, normals=True, velocities=True, uvs=True), points


def windows(points: np.ndarray, size: int):
    """``points`` as consecutive windows of ``size`` frames (the last one shorter)."""
    for a in range(0, len(points), size):
        yield points[a : a + size]


def layer_text(path) -> str:
    return Sdf.Layer.FindOrOpen(str(path)).ExportToString()


@pytest.mark.parametrize("suffix", [".usdc", ".usd"])
@pytest.mark.parametrize(
    "options",
    [{}, {"fill_from_source": True}, {"keep": {PRIM: (14.0, 30.0)}}, {"sublayer_source": True}],
    ids=["all", "fill", "keep", "sublayer"],
)
def test_saved_in_parts_equals_saved_once(long_usd, tmp_path, suffix, options):
    source, points = long_usd
    times = np.arange(1.0, N_FRAMES + 1)
    if options.get("fill_from_source"):
        times, points = times[10:30], points[10:30]
    once, parts = tmp_path / f"once{suffix}", tmp_path / f"parts{suffix}"
    io.write_cleaned(source, once, {PRIM: (times, points)}, provenance={"alpha": 0.5}, flush_bytes=None, **options)
    io.write_cleaned(
        source, parts, {PRIM: (times, windows(points, 7))}, provenance={"alpha": 0.5}, flush_bytes=1, **options
    )
    assert parts.read_bytes()[:8] == b"PXR-USDC"
    # The same specs, samples (velocities across window borders included) and metadata.
    assert layer_text(parts) == layer_text(once)
    written = times if "keep" not in options else times[13:30]
    np.testing.assert_array_equal(
        io.read_cleaned_points(source, parts, PRIM, written),
        points[written.astype(int) - int(times[0])].astype(np.float32),
    )


def test_layer_saved_in_parts_keeps_paths_and_metadata(long_usd, tmp_path):
    source, points = long_usd
    out = tmp_path / "cleaned.usdc"
    times = np.arange(1.0, N_FRAMES + 1)
    io.write_cleaned(source, out, {PRIM: (times, windows(points, 6))}, provenance={"alpha": 0.5}, flush_bytes=1)
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert [str(p.path) for p in layer.rootPrims] == ["/World"]
    spec = layer.GetPrimAtPath(PRIM)
    assert spec.specifier == Sdf.SpecifierOver
    assert set(spec.attributes.keys()) == {"points", "extent", "normals", "velocities"}
    assert spec.attributes["points"].typeName == Sdf.ValueTypeNames.Point3fArray
    assert layer.ListTimeSamplesForPath(f"{PRIM}.points") == list(times)
    assert (layer.timeCodesPerSecond, layer.startTimeCode, layer.endTimeCode, layer.defaultPrim) == (
        24,
        1,
        N_FRAMES,
        "World",
    )
    assert layer.pseudoRoot.GetInfo("upAxis") == "Y" and layer.pseudoRoot.GetInfo("metersPerUnit") == 0.01
    data = layer.customLayerData["mocapclean"]
    assert data["version"] == __version__ and data["parameters"]["alpha"] == 0.5
    assert data["source"]["sha256"] == io.read_info(source).fingerprint
    mesh_data = data["meshes"][PRIM]
    assert (mesh_data["first"], mesh_data["last"], mesh_data["samples"]) == (1.0, N_FRAMES, N_FRAMES)
    assert list(mesh_data["blocked"]) == ["normals"]
    # Composed over the source: the cleaned points, velocities as numpy.gradient, no stale normals.
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(out), str(source)]
    stage = Usd.Stage.Open(root)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(PRIM))
    np.testing.assert_array_equal(np.stack([mesh.GetPointsAttr().Get(t) for t in times]), points.astype(np.float32))
    velocities = np.stack([mesh.GetVelocitiesAttr().Get(t) for t in times])
    np.testing.assert_allclose(velocities, np.gradient(points, times, axis=0) * 24.0, rtol=1e-5, atol=1e-4)
    assert mesh.GetNormalsAttr().Get(20.0) is None


def test_windows_are_taken_lazily_and_saved_as_they_come(long_usd, tmp_path):
    source, points = long_usd
    out = tmp_path / "cleaned.usdc"
    given: list[weakref.ref] = []
    sizes: list[int] = []

    def lazy():
        for k, a in enumerate(range(0, N_FRAMES, 5)):
            if k >= 2:
                # The writer looks one frame ahead, so it may still hold the last window, never an earlier one.
                assert given[k - 2]() is None, f"window {k - 2} still referenced when window {k} is taken"
                (partial,) = tmp_path.glob(".cleaned.mocapclean-*.tmp.usdc")
                sizes.append(partial.stat().st_size)
            window = points[a : a + 5].copy()
            given.append(weakref.ref(window))
            yield window

    io.write_cleaned(source, out, {PRIM: (np.arange(1.0, N_FRAMES + 1), lazy())}, provenance={}, flush_bytes=1)
    assert len(given) == N_FRAMES // 5
    # The samples went to disk window by window, not at the end.
    assert sizes == sorted(sizes) and len(set(sizes)) == len(sizes)
    np.testing.assert_array_equal(
        io.read_cleaned_points(source, out, PRIM, np.arange(1.0, N_FRAMES + 1)), points.astype(np.float32)
    )


def test_text_layer_takes_windows(long_usd, tmp_path):
    source, points = long_usd
    out = tmp_path / "cleaned.usda"
    times = np.arange(1.0, N_FRAMES + 1)
    io.write_cleaned(source, out, {PRIM: (times, windows(points, 9))}, provenance={})
    assert out.read_text().startswith("#usda")
    np.testing.assert_array_equal(io.read_cleaned_points(source, out, PRIM, times), points.astype(np.float32))


class Interrupted(Exception):
    pass


def failing(points: np.ndarray, after: int):
    yield from windows(points[: after * 5], 5)
    raise Interrupted("the producer failed")


@pytest.mark.parametrize(
    "frames, error, message",
    [
        (lambda p: failing(p, 4), Interrupted, "the producer failed"),
        (
            lambda p: windows(np.where(np.arange(N_FRAMES)[:, None, None] == 33, np.nan, p), 5),
            MeshError,
            "time 34: cleaned points are NaN or infinite",
        ),
        (lambda p: windows(p[:-3], 5), MeshError, "37 frames of points for 40 times"),
        (lambda p: windows(np.concatenate([p, p[:2]]), 5), MeshError, "more frames of points than the 40 times"),
        (
            lambda p: windows(p[:, :7], 5),
            MeshError,
            r"a window of points has shape \(5, 7, 3\), expected \(frames, 30, 3\)",
        ),
    ],
    ids=["raises", "nan", "too-few", "too-many", "shape"],
)
def test_failing_window_leaves_no_file_and_keeps_the_old_output(long_usd, tmp_path, frames, error, message):
    source, points = long_usd
    out = tmp_path / "cleaned.usdc"
    out.write_bytes(b"the previous output")
    before = set(tmp_path.iterdir())
    with pytest.raises(error, match=message):
        io.write_cleaned(
            source, out, {PRIM: (np.arange(1.0, N_FRAMES + 1), frames(points))}, provenance={}, flush_bytes=1
        )
    assert set(tmp_path.iterdir()) == before
    assert out.read_bytes() == b"the previous output"


def test_qa_layer_saved_in_parts_equals_saved_once(long_usd, tmp_path):
    source, points = long_usd
    times = np.arange(1.0, N_FRAMES + 1)
    displacement = np.linalg.norm(points - points[:1], axis=2)
    colors = np.stack([displacement, 1 - displacement, np.zeros_like(displacement)], axis=2).clip(0, 1)
    for name, flush in (("once.usdc", None), ("parts.usdc", 1)):
        usd.write_qa_layer(
            source, tmp_path / name, {PRIM: (times, displacement, colors)}, provenance={}, flush_bytes=flush
        )
    assert layer_text(tmp_path / "parts.usdc") == layer_text(tmp_path / "once.usdc")
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "parts.usdc"))
    np.testing.assert_array_equal(
        layer.QueryTimeSample(f"{PRIM}.primvars:displayColor", 17.0), colors[16].astype(np.float32)
    )
