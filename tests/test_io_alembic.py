"""Alembic adapter: sample selection, time codes, round trip, missing extra."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from conftest import grid_mesh, make_abc_cache, wave_motion
from mocapclean import io
from mocapclean.errors import InputError, MeshError, MissingExtraError, OutputError

alembic3d = pytest.importorskip("alembic3d")
from alembic3d.Abc import GetArchiveInfo, IArchive, ISampleSelector, WrapExistingFlag  # noqa: E402
from alembic3d.AbcGeom import IPolyMesh, IXform  # noqa: E402

F32 = dict(rtol=0, atol=1e-5)


def positions_property(path, name="/body/bodyShape"):
    obj = IArchive(str(path)).getTop()
    for part in name.strip("/").split("/"):
        obj = obj.getChild(part)
    return IPolyMesh(obj, WrapExistingFlag.kWrapExisting).getSchema().getPositionsProperty()


def test_get_value_int_is_an_index_and_sample_selector_int_is_a_time(quad_abc):
    """Pins the binding behaviour the adapter relies on (samples at 1/24, 2/24, ... s)."""
    prop = positions_property(quad_abc.path)
    np.testing.assert_allclose(np.asarray(prop.getValue(2)), quad_abc.points[2], **F32)
    # ISampleSelector(2) means t = 2 s, after the last sample: it selects the last one.
    np.testing.assert_allclose(np.asarray(prop.getValue(ISampleSelector(2))), quad_abc.points[-1], **F32)


def test_read_info_in_frames(quad_abc):
    info = io.read_info(quad_abc.path)
    assert info.format == "alembic" and info.frames_per_second == 24.0 == info.time_codes_per_second
    assert (info.start_time, info.end_time) == (1.0, 6.0)
    (mesh,) = info.meshes
    assert mesh.prim == "/body/bodyShape" and mesh.cleanable and mesh.constant_topology
    assert (mesh.n_vertices, mesh.n_faces, mesh.polygon_sizes) == (20, 12, (4,))
    np.testing.assert_array_equal(mesh.times, quad_abc.times)


def test_read_points_window_and_copies(quad_abc):
    points = io.read_points(quad_abc.path, quad_abc.prim)
    np.testing.assert_allclose(points, quad_abc.points, **F32)
    window = io.read_points(quad_abc.path, quad_abc.prim, [2.0, 5.0])
    np.testing.assert_allclose(window, quad_abc.points[[1, 4]], **F32)
    window[:] = 0.0
    np.testing.assert_allclose(io.read_points(quad_abc.path, quad_abc.prim, [2.0, 5.0]), quad_abc.points[[1, 4]], **F32)
    times, points = io.read_window(quad_abc.path, quad_abc.prim, 3, 4)
    np.testing.assert_array_equal(times, [3.0, 4.0])
    with pytest.raises(InputError, match="time 2.5 is not a sample time"):
        io.read_points(quad_abc.path, quad_abc.prim, [2.5])


def test_subframe_acyclic_sampling(tmp_path):
    rest, faces = grid_mesh()
    points = wave_motion(rest, 5)
    seconds = np.array([0.0, 0.25, 1.0, 1.25, 2.0]) / 24.0
    path = make_abc_cache(tmp_path, points, faces, seconds=seconds)
    (mesh,) = io.read_info(path).meshes
    np.testing.assert_allclose(mesh.times, [0.0, 0.25, 1.0, 1.25, 2.0])
    np.testing.assert_allclose(io.read_points(path, mesh.prim, mesh.times[[1, 3]]), points[[1, 3]], **F32)
    out = tmp_path / "cleaned.abc"
    io.write_cleaned(path, out, {mesh.prim: (mesh.times, points + 1)}, provenance={})
    (again,) = io.read_info(out).meshes
    np.testing.assert_allclose(again.times, mesh.times)
    np.testing.assert_allclose(io.read_points(out, mesh.prim), points + 1, **F32)


def test_round_trip_keeps_hierarchy_topology_and_uvs(quad_abc, tmp_path):
    out = tmp_path / "cleaned.abc"
    new = quad_abc.points * 2.0
    io.write_cleaned(quad_abc.path, out, {quad_abc.prim: (quad_abc.times, new)}, provenance={"alpha": 0.5})
    info = io.read_info(out)
    (mesh,) = info.meshes
    np.testing.assert_array_equal(mesh.times, quad_abc.times)
    np.testing.assert_array_equal(mesh.face_vertex_indices, quad_abc.faces.reshape(-1))
    assert mesh.polygon_sizes == (4,)
    np.testing.assert_allclose(io.read_points(out, quad_abc.prim), new, **F32)
    archive = IArchive(str(out))
    xform = IXform(archive.getTop().getChild("body"), WrapExistingFlag.kWrapExisting).getSchema()
    assert tuple(xform.getValue().getTranslation()) == (1.0, 2.0, 3.0)
    schema = IPolyMesh(
        archive.getTop().getChild("body").getChild("bodyShape"), WrapExistingFlag.kWrapExisting
    ).getSchema()
    assert schema.getUVsParam().valid() and len(schema.getUVsParam().getIndexedValue().getVals()) == 48
    assert '"alpha": 0.5' in GetArchiveInfo(archive)["userDescription"]
    assert io.read_info(quad_abc.path).fingerprint in GetArchiveInfo(archive)["userDescription"]


def test_partial_write(quad_abc, tmp_path):
    out = tmp_path / "cleaned.abc"
    io.write_cleaned(
        quad_abc.path, out, {quad_abc.prim: (quad_abc.times[1:4], quad_abc.points[1:4] + 1)}, provenance={}
    )
    (mesh,) = io.read_info(out).meshes
    np.testing.assert_array_equal(mesh.times, [2.0, 3.0, 4.0])
    np.testing.assert_allclose(io.read_points(out, quad_abc.prim), quad_abc.points[1:4] + 1, **F32)


def test_windows_of_frames_are_written_as_they_come(quad_abc, tmp_path):
    out = tmp_path / "cleaned.abc"
    new = quad_abc.points * 2.0
    io.write_cleaned(
        quad_abc.path, out, {quad_abc.prim: (quad_abc.times, (new[a : a + 4] for a in range(0, 6, 4)))}, provenance={}
    )
    np.testing.assert_array_equal(io.read_points(out, quad_abc.prim), new.astype(np.float32))
    with pytest.raises(MeshError, match="5 frames of points for 6 times"):
        io.write_cleaned(
            quad_abc.path, tmp_path / "short.abc", {quad_abc.prim: (quad_abc.times, iter([new[:5]]))}, provenance={}
        )
    with pytest.raises(MeshError, match="more frames of points than the 6 times"):
        io.write_cleaned(
            quad_abc.path, tmp_path / "long.abc", {quad_abc.prim: (quad_abc.times, iter([new, new[:1]]))}, provenance={}
        )
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".abc") == ["cache.abc", "cleaned.abc"]


def test_bad_inputs(quad_abc, tmp_path):
    with pytest.raises(OutputError, match="would overwrite the input"):
        io.write_cleaned(
            quad_abc.path, quad_abc.path, {quad_abc.prim: (quad_abc.times, quad_abc.points)}, provenance={}
        )
    with pytest.raises(InputError, match="no object /body/nothing"):
        io.read_points(quad_abc.path, "/body/nothing")
    with pytest.raises(InputError, match="/body is not a PolyMesh"):
        io.read_points(quad_abc.path, "/body")
    truncated = tmp_path / "truncated.abc"
    truncated.write_bytes(quad_abc.path.read_bytes()[:100])
    with pytest.raises(InputError, match="truncated.abc: not a readable Alembic archive"):
        io.read_info(truncated)
    out = tmp_path / "nan.abc"
    bad = quad_abc.points.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(MeshError, match="time 3: cleaned points are NaN"):
        io.write_cleaned(quad_abc.path, out, {quad_abc.prim: (quad_abc.times, bad)}, provenance={})
    assert not out.exists()


def test_nan_points_in_the_source(tmp_path):
    rest, faces = grid_mesh()
    points = wave_motion(rest, 4)
    points[2, 7, 1] = np.inf
    path = make_abc_cache(tmp_path, points, faces)
    with pytest.raises(
        MeshError, match=r"cache.abc: /body/bodyShape: time 3: 1 points are NaN or infinite \(first: vertex 7\)"
    ):
        io.read_points(path, "/body/bodyShape")


def test_missing_extra_is_reported(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "alembic3d", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'mocapclean\[alembic\]'"):
        io.read_info(tmp_path / "cache.abc")
