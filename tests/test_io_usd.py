"""USD adapter: reading animated meshes, windows, and the cleaned layer composed over the source."""

from __future__ import annotations

import os

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean import __version__, io
from mocapclean.errors import InputError, MeshError, OutputError
from mocapclean.io import usd

F32 = dict(rtol=0, atol=1e-5)


def composed(cleaned, source) -> Usd.Stage:
    """A stage whose root layer sublayers [cleaned, source], as a pipeline composes them."""
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(cleaned), str(source)]
    return Usd.Stage.Open(root)


def validation_errors(path) -> list[str]:
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    stage = Usd.Stage.Open(str(path))
    return [error.GetMessage() for error in context.Validate(stage)]


def test_read_info_reports_mesh_and_stage_metadata(triangle_usd):
    info = io.read_info(triangle_usd.path)
    assert info.format == "usd" and len(info.fingerprint) == 64
    assert (info.time_codes_per_second, info.frames_per_second) == (24.0, 24.0)
    assert (info.start_time, info.end_time, info.up_axis, info.meters_per_unit) == (1.0, 6.0, "Y", 0.01)
    (mesh,) = info.meshes
    assert mesh.prim == "/World/mesh" and mesh.cleanable and mesh.constant_topology
    assert (mesh.n_vertices, mesh.n_faces, mesh.polygon_sizes) == (20, 24, (3,))
    assert mesh.face_vertex_counts.dtype == np.int32 and mesh.face_vertex_indices.dtype == np.int32
    np.testing.assert_array_equal(mesh.face_vertex_indices, triangle_usd.faces.reshape(-1))
    np.testing.assert_array_equal(mesh.times, triangle_usd.times)
    assert info.mesh("/World/mesh") is mesh
    with pytest.raises(InputError, match="no animated mesh at prim /World/other"):
        info.mesh("/World/other")


def test_read_points_all_and_window(triangle_usd):
    points = io.read_points(triangle_usd.path, triangle_usd.prim)
    assert points.dtype == np.float64 and points.shape == (6, 20, 3)
    np.testing.assert_allclose(points, triangle_usd.points, **F32)
    window = io.read_points(triangle_usd.path, triangle_usd.prim, np.array([2.0, 3.0, 5.0]))
    np.testing.assert_allclose(window, triangle_usd.points[[1, 2, 4]], **F32)
    times, points = io.read_window(triangle_usd.path, triangle_usd.prim, 2, 4)
    np.testing.assert_array_equal(times, [2.0, 3.0, 4.0])
    np.testing.assert_allclose(points, triangle_usd.points[1:4], **F32)


def test_window_does_not_read_other_samples(tmp_path):
    rest, faces = grid_mesh()
    points = wave_motion(rest, 6)
    points[4, 3] = np.nan
    path = make_usd_cache(tmp_path, points, faces)
    np.testing.assert_allclose(io.read_points(path, "/World/mesh", [1.0, 2.0, 3.0]), points[:3], **F32)
    with pytest.raises(
        MeshError, match=r"cache.usda: /World/mesh: time 5: 1 points are NaN or infinite \(first: vertex 3\)"
    ):
        io.read_points(path, "/World/mesh")


def test_window_catches_vertex_count_of_another_window(tmp_path):
    rest, faces = grid_mesh()
    path = make_usd_cache(tmp_path, wave_motion(rest, 4), faces)
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/World/mesh").GetAttribute("points").Set(Vt.Vec3fArray.FromNumpy(np.zeros((25, 3))), 3.0)
    stage.Save()
    assert io.read_points(path, "/World/mesh", [3.0]).shape == (1, 25, 3)
    with pytest.raises(MeshError, match="time 3: the vertex count changes from 20 to 25"):
        io.read_points(path, "/World/mesh", [3.0], n_vertices=20)


def test_read_points_rejects_times_that_are_not_samples(triangle_usd):
    with pytest.raises(InputError, match=r"time 2.5 is not a time sample of the points \(samples 1..6"):
        io.read_points(triangle_usd.path, triangle_usd.prim, [2.0, 2.5])


@pytest.mark.parametrize(
    "prim, message",
    [
        ("/World/nothing", "no prim at /World/nothing"),
        ("/World", "is a Xform, not a Mesh"),
        ("World", "not an absolute prim path"),
    ],
)
def test_unknown_prim(triangle_usd, prim, message):
    with pytest.raises(InputError, match=message):
        io.read_points(triangle_usd.path, prim)


def test_round_trip_composes_over_source(triangle_usd, tmp_path):
    cleaned_points = triangle_usd.points * 1.5 + 0.25
    out = tmp_path / "cleaned.usda"
    io.write_cleaned(
        triangle_usd.path,
        out,
        {triangle_usd.prim: (triangle_usd.times, cleaned_points)},
        provenance={"alpha": 0.5, "iterations": [10, 20]},
    )
    stage = composed(out, triangle_usd.path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(triangle_usd.prim))
    for t, expected in zip(triangle_usd.times, cleaned_points):
        np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get(t)), expected, **F32)
        np.testing.assert_allclose(np.asarray(mesh.GetExtentAttr().Get(t)), [expected.min(0), expected.max(0)], **F32)
        assert mesh.GetNormalsAttr().Get(t) is None
    velocities = np.stack([np.asarray(mesh.GetVelocitiesAttr().Get(t)) for t in triangle_usd.times])
    np.testing.assert_allclose(
        velocities, np.gradient(cleaned_points, triangle_usd.times, axis=0) * 24.0, rtol=1e-4, atol=1e-3
    )
    # Topology and primvars come from the source, untouched.
    np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()), triangle_usd.faces.reshape(-1))
    assert mesh.GetPrim().GetAttribute("primvars:st").Get() is not None
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert [str(p.path) for p in layer.rootPrims] == ["/World"]
    assert all(
        spec.specifier == Sdf.SpecifierOver
        for spec in (layer.GetPrimAtPath("/World"), layer.GetPrimAtPath(triangle_usd.prim))
    )
    assert set(layer.GetPrimAtPath(triangle_usd.prim).attributes.keys()) == {
        "points",
        "extent",
        "normals",
        "velocities",
    }
    assert layer.GetAttributeAtPath(f"{triangle_usd.prim}.points").typeName == Sdf.ValueTypeNames.Point3fArray
    assert (layer.timeCodesPerSecond, layer.framesPerSecond, layer.startTimeCode, layer.endTimeCode) == (24, 24, 1, 6)
    assert layer.pseudoRoot.GetInfo("upAxis") == "Y" and layer.pseudoRoot.GetInfo("metersPerUnit") == 0.01
    assert layer.defaultPrim == "World" and list(layer.subLayerPaths) == []
    provenance = layer.customLayerData["mocapclean"]
    assert provenance["version"] == __version__
    assert provenance["source"]["sha256"] == io.read_info(triangle_usd.path).fingerprint
    assert provenance["source"]["path"] == str(triangle_usd.path.resolve())
    assert provenance["parameters"]["alpha"] == 0.5 and list(provenance["parameters"]["iterations"]) == [10, 20]
    assert provenance["meshes"][triangle_usd.prim]["samples"] == 6
    assert validation_errors(out) == []


def test_quad_mesh_keeps_quads_and_crate_format(quad_usd, tmp_path):
    info = io.read_info(quad_usd.path)
    assert info.meshes[0].polygon_sizes == (4,) and info.meshes[0].n_faces == 12
    out = tmp_path / "cleaned.usdc"
    io.write_cleaned(quad_usd.path, out, {quad_usd.prim: (quad_usd.times, quad_usd.points[::-1])}, provenance={})
    assert out.read_bytes()[:8] == b"PXR-USDC"
    stage = composed(out, quad_usd.path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(quad_usd.prim))
    np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexCountsAttr().Get()), np.full(12, 4))
    for t, expected in zip(quad_usd.times, quad_usd.points[::-1]):
        np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get(t)), expected, **F32)


def test_dot_usd_output_is_crate(quad_usd, tmp_path):
    out = tmp_path / "cleaned.usd"
    io.write_cleaned(quad_usd.path, out, {quad_usd.prim: (quad_usd.times, quad_usd.points)}, provenance={})
    assert out.read_bytes()[:8] == b"PXR-USDC"


def test_sublayer_source_opens_standalone(triangle_usd, tmp_path):
    (tmp_path / "out").mkdir()
    out = tmp_path / "out" / "cleaned.usda"
    new = triangle_usd.points + 1.0
    io.write_cleaned(
        triangle_usd.path, out, {triangle_usd.prim: (triangle_usd.times, new)}, provenance={}, sublayer_source=True
    )
    assert list(Sdf.Layer.FindOrOpen(str(out)).subLayerPaths) == ["../cache.usda"]
    stage = Usd.Stage.Open(str(out))
    points = stage.GetPrimAtPath(triangle_usd.prim).GetAttribute("points")
    np.testing.assert_allclose(np.asarray(points.Get(4.0)), new[3], **F32)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert validation_errors(out) == []


def test_partial_write_holds_exactly_the_given_samples(triangle_usd, tmp_path):
    out = tmp_path / "cleaned.usda"
    new = triangle_usd.points[2:4] + 5.0
    io.write_cleaned(triangle_usd.path, out, {triangle_usd.prim: (triangle_usd.times[2:4], new)}, provenance={})
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert layer.ListTimeSamplesForPath(f"{triangle_usd.prim}.points") == [3.0, 4.0]
    assert layer.ListTimeSamplesForPath(f"{triangle_usd.prim}.extent") == [3.0, 4.0]


def test_partial_write_with_fill_plays_source_outside(triangle_usd, tmp_path):
    out = tmp_path / "cleaned.usda"
    new = triangle_usd.points[2:4] + 5.0
    io.write_cleaned(
        triangle_usd.path,
        out,
        {triangle_usd.prim: (triangle_usd.times[2:4], new)},
        provenance={},
        fill_from_source=True,
    )
    stage = composed(out, triangle_usd.path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(triangle_usd.prim))
    expected = triangle_usd.points.copy()
    expected[2:4] = new
    for t, frame in zip(triangle_usd.times, expected):
        np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get(t)), frame, **F32)
    assert mesh.GetNormalsAttr().Get(1.0) is not None and mesh.GetNormalsAttr().Get(3.0) is None


def test_layer_offsets_apply_when_reading_and_writing(triangle_usd, tmp_path):
    shot = tmp_path / "shot.usda"
    layer = Sdf.Layer.CreateNew(str(shot))
    layer.subLayerPaths.append(triangle_usd.path.name)
    layer.subLayerOffsets[0] = Sdf.LayerOffset(offset=100.0, scale=2.0)
    layer.Save()
    info = io.read_info(shot)
    np.testing.assert_array_equal(info.meshes[0].times, 100.0 + 2.0 * triangle_usd.times)
    points = io.read_points(shot, triangle_usd.prim, info.meshes[0].times)
    np.testing.assert_allclose(points, triangle_usd.points, **F32)
    out = tmp_path / "cleaned.usda"
    io.write_cleaned(shot, out, {triangle_usd.prim: (info.meshes[0].times, points * 2)}, provenance={})
    stage = composed(out, shot)
    np.testing.assert_allclose(
        np.asarray(stage.GetPrimAtPath(triangle_usd.prim).GetAttribute("points").Get(104.0)),
        triangle_usd.points[1] * 2,
        **F32,
    )


def test_instanced_skinned_and_static_meshes_are_reported(tmp_path):
    rest, faces = grid_mesh()
    asset = make_usd_cache(tmp_path, wave_motion(rest, 3), faces, name="asset.usda", prim="/Asset/mesh")
    stage = Usd.Stage.CreateNew(str(tmp_path / "scene.usda"))
    instance = stage.DefinePrim("/World/instance")
    instance.GetReferences().AddReference(asset.name, "/Asset")
    instance.SetInstanceable(True)
    static = UsdGeom.Mesh.Define(stage, "/World/static")
    static.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(rest))
    UsdSkel.Root.Define(stage, "/World/char")
    skeleton = UsdSkel.Skeleton.Define(stage, "/World/char/skel")
    animation = UsdSkel.Animation.Define(stage, "/World/char/skel/anim")
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])
    skinned = UsdGeom.Mesh.Define(stage, "/World/char/body")
    skinned.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(rest))
    binding = UsdSkel.BindingAPI.Apply(skinned.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    stage.Save()
    info = io.read_info(tmp_path / "scene.usda")
    assert info.meshes == ()
    notes = "\n".join(info.skipped)
    assert "/World/instance/mesh: instanced (under instanceable prim /World/instance)" in notes
    assert "/World/static: static (0 time samples of points)" in notes
    assert "/World/char/body: UsdSkel-skinned (skeleton /World/char/skel, animation /World/char/skel/anim)" in notes
    with pytest.raises(MeshError, match="no animated mesh"):
        info.cleanable_meshes()
    with pytest.raises(MeshError, match="instanced"):
        io.read_points(tmp_path / "scene.usda", "/World/instance/mesh")


def test_bad_topology_is_a_problem_not_an_exception(tmp_path):
    rest, faces = grid_mesh()
    bad = faces.copy()
    bad[2, 1] = bad[2, 0]
    bad[5, 3] = 99
    path = make_usd_cache(tmp_path, wave_motion(rest, 3), bad)
    (mesh,) = io.read_info(path).meshes
    assert not mesh.cleanable
    assert mesh.problems == (
        "1 faces use vertex indices outside 0..19 (first: face 5, index 99)",
        f"1 faces repeat a vertex (first: face 2, vertex {faces[2, 0]})",
    )


def test_changing_topology_and_vertex_count_are_problems(tmp_path):
    rest, faces = grid_mesh()
    path = make_usd_cache(tmp_path, wave_motion(rest, 4), faces)
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/mesh"))
    indices = mesh.GetFaceVertexIndicesAttr()
    indices.Set(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)), 1.0)
    indices.Set(Vt.IntArray.FromNumpy(faces[:, ::-1].reshape(-1).astype(np.int32)), 3.0)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.zeros((21, 3))), 4.0)
    stage.Save()
    (info,) = io.read_info(path).meshes
    assert not info.constant_topology
    assert info.problems[:2] == (
        "time 4: the vertex count changes from 20 to 21",
        "time 3: the topology (faceVertexCounts/Indices) changes",
    )


def test_triangle_collapsing_in_some_frames_is_accepted(tmp_path):
    rest, faces = grid_mesh(quads=False)
    points = wave_motion(rest, 3)
    points[1, faces[0]] = points[1, faces[0][0]]
    path = make_usd_cache(tmp_path, points, faces)
    assert io.read_info(path).meshes[0].cleanable
    np.testing.assert_allclose(io.read_points(path, "/World/mesh"), points, **F32)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "the file is empty"),
        (b"this is not usd\n", "not a readable USD file"),
        (b'#usda 1.0\n(\n  upAxis = "Y"\ndef Mesh "m" {\n', "not a readable USD file"),
    ],
)
def test_malformed_files(tmp_path, content, message):
    path = tmp_path / "bad.usda"
    path.write_bytes(content)
    with pytest.raises(InputError, match=message):
        io.read_info(path)


def test_truncated_crate_file(quad_usd, tmp_path):
    path = tmp_path / "truncated.usdc"
    path.write_bytes(quad_usd.path.read_bytes()[:400])
    with pytest.raises(InputError, match="truncated.usdc: not a readable USD file .*truncated"):
        io.read_info(path)


def test_missing_file_and_unknown_extension(tmp_path):
    with pytest.raises(InputError, match="missing.usd: no such file"):
        io.read_info(tmp_path / "missing.usd")
    (tmp_path / "mesh.fbx").write_text("x")
    with pytest.raises(InputError, match="not a USD or Alembic file"):
        io.read_info(tmp_path / "mesh.fbx")


def test_refuses_to_overwrite_inputs(triangle_usd, tmp_path):
    request = {triangle_usd.prim: (triangle_usd.times, triangle_usd.points)}
    before = triangle_usd.path.read_bytes()
    with pytest.raises(OutputError, match="would overwrite the input"):
        io.write_cleaned(triangle_usd.path, triangle_usd.path, request, provenance={})
    os.symlink(triangle_usd.path, tmp_path / "link.usda")
    with pytest.raises(OutputError, match="would overwrite the input"):
        io.write_cleaned(triangle_usd.path, tmp_path / "link.usda", request, provenance={})
    shot = tmp_path / "shot.usda"
    layer = Sdf.Layer.CreateNew(str(shot))
    layer.subLayerPaths.append(triangle_usd.path.name)
    layer.Save()
    with pytest.raises(OutputError, match="would overwrite the input"):
        io.write_cleaned(shot, triangle_usd.path, request, provenance={})
    assert triangle_usd.path.read_bytes() == before


@pytest.mark.parametrize(
    "request_of, error, message",
    [
        (lambda c: {"/World/other": (c.times, c.points)}, InputError, "cache.usda: no prim at /World/other"),
        (
            lambda c: {c.prim: (c.times, c.points[:, :5])},
            MeshError,
            r"points have shape \(6, 5, 3\), expected \(6, 20, 3\)",
        ),
        (lambda c: {c.prim: (c.times[::-1], c.points)}, MeshError, "strictly ascending"),
        (
            lambda c: {c.prim: (c.times, np.where(np.arange(6)[:, None, None] == 3, np.inf, c.points))},
            MeshError,
            "time 4: cleaned points are NaN",
        ),
    ],
)
def test_bad_write_requests_leave_no_file(triangle_usd, tmp_path, request_of, error, message):
    out = tmp_path / "cleaned.usda"
    with pytest.raises(error, match=message):
        io.write_cleaned(triangle_usd.path, out, request_of(triangle_usd), provenance={})
    assert not out.exists()


def test_failure_while_writing_leaves_no_file(triangle_usd, tmp_path, monkeypatch):
    def fail(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(usd, "_author_mesh", fail)
    before = set(tmp_path.iterdir())
    with pytest.raises(RuntimeError, match="disk full"):
        io.write_cleaned(
            triangle_usd.path,
            tmp_path / "cleaned.usda",
            {triangle_usd.prim: (triangle_usd.times, triangle_usd.points)},
            provenance={},
        )
    assert set(tmp_path.iterdir()) == before


@pytest.mark.parametrize("name", ["cleaned.usdz", "cleaned.abc", "cleaned.txt"])
def test_output_format_must_be_a_usd_layer(triangle_usd, tmp_path, name):
    with pytest.raises(OutputError):
        io.write_cleaned(
            triangle_usd.path,
            tmp_path / name,
            {triangle_usd.prim: (triangle_usd.times, triangle_usd.points)},
            provenance={},
        )
    assert not (tmp_path / name).exists()
