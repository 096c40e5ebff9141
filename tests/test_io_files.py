"""Atomic output and single-mesh / OBJ-sequence readers."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from conftest import grid_mesh
from mocapclean.errors import InputError, MeshError, OutputError
from mocapclean.io import atomic_output
from mocapclean.io.mesh_files import read_mesh_file, read_obj_sequence


def test_atomic_output_renames_on_success_and_cleans_up_on_failure(tmp_path):
    target = tmp_path / "report.json"
    target.write_text("old")
    with atomic_output(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".json") and not tmp.exists()
        tmp.write_text("new")
    assert target.read_text() == "new"
    with pytest.raises(ValueError):
        with atomic_output(target) as tmp:
            tmp.write_text("partial")
            raise ValueError("boom")
    assert target.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    with pytest.raises(OutputError, match="cannot create a file in"):
        with atomic_output(tmp_path / "missing" / "out.json"):
            pass


def obj_text(points, faces) -> str:
    vertices = "".join(f"v {x} {y} {z}\n" for x, y, z in points)
    return vertices + "vt 0 0\n" + "".join(f"f {a + 1}/1/1 {b + 1}/1/1 {c + 1}/1/1\n" for a, b, c in faces)


def test_obj_sequence_plain_and_gz(tmp_path):
    rest, faces = grid_mesh(quads=False)
    frames = [rest, rest + 1.0]
    (tmp_path / "f0.obj").write_text(obj_text(frames[0], faces))
    (tmp_path / "f1.obj.gz").write_bytes(gzip.compress(obj_text(frames[1], faces).encode()))
    points, read_faces = read_obj_sequence([tmp_path / "f0.obj", tmp_path / "f1.obj.gz"])
    np.testing.assert_allclose(points, np.stack(frames))
    np.testing.assert_array_equal(read_faces, faces)
    (tmp_path / "f2.obj").write_text(obj_text(rest[:-1], faces[:2]))
    with pytest.raises(MeshError, match="f2.obj: the vertex count changes from 20 to 19"):
        read_obj_sequence([tmp_path / "f0.obj", tmp_path / "f2.obj"])
    (tmp_path / "quad.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    with pytest.raises(InputError, match="only triangular faces"):
        read_obj_sequence([tmp_path / "quad.obj"])


def test_read_ply(tmp_path):
    rest, faces = grid_mesh(quads=False)
    header = (
        f"ply\nformat ascii 1.0\nelement vertex {len(rest)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = "".join(f"{x} {y} {z}\n" for x, y, z in rest) + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces)
    (tmp_path / "pose.ply").write_text(header + body)
    points, read_faces = read_mesh_file(tmp_path / "pose.ply")
    np.testing.assert_allclose(points, rest, atol=1e-6)
    np.testing.assert_array_equal(read_faces, faces)
    (tmp_path / "pose.fbx").write_text("x")
    with pytest.raises(InputError, match="not a mesh file"):
        read_mesh_file(tmp_path / "pose.fbx")
