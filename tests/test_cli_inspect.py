"""``mocapclean inspect`` through the CLI: listings, JSON, and every bad input (one line, exit 1)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pxr import Usd, UsdGeom, Vt

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean.cli import cli


def inspect(*args):
    return CliRunner().invoke(cli, ["inspect", *map(str, args)])


def error_line(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("mocapclean: error: ")
    return lines[0]


def test_listing(quad_usd):
    result = inspect(quad_usd.path)
    assert result.exit_code == 0, result.output
    assert f"{quad_usd.path}  (usd, 24 fps, 24 time codes/s, time codes 1..8, up Y, 0.01 m/unit)" in result.stdout
    assert (
        "/Asset/geo/body\n  20 vertices, 12 faces, polygon sizes 4\n  frames 1..8 (8 samples), topology constant\n  "
        "cleanable" in result.stdout
    )


def test_json_document(triangle_usd):
    result = inspect(triangle_usd.path, "--json")
    assert result.exit_code == 0
    document = json.loads(result.stdout)
    assert document["cleanable"] and document["frames_per_second"] == 24.0
    (mesh,) = document["meshes"]
    assert mesh | {"problems": None} == {
        "prim": "/World/mesh",
        "n_vertices": 20,
        "n_faces": 24,
        "polygon_sizes": [3],
        "first_time": 1.0,
        "last_time": 6.0,
        "n_samples": 6,
        "subframe_samples": False,
        "constant_topology": True,
        "cleanable": True,
        "problems": None,
        "verdict": "cleanable",
    }


def test_output_file_is_written_and_may_not_be_the_input(triangle_usd, tmp_path):
    out = tmp_path / "inspect.json"
    result = inspect(triangle_usd.path, "--output", out)
    assert result.exit_code == 0 and result.stdout == ""
    assert json.loads(out.read_text())["meshes"][0]["prim"] == "/World/mesh"
    before = triangle_usd.path.read_bytes()
    result = inspect(triangle_usd.path, "-o", triangle_usd.path)
    assert result.exit_code == 1
    assert "would overwrite the input" in error_line(result)
    assert triangle_usd.path.read_bytes() == before


def test_alembic(quad_abc):
    result = inspect(quad_abc.path)
    assert result.exit_code == 0, result.output
    assert "/body/bodyShape\n  20 vertices, 12 faces, polygon sizes 4\n  frames 1..6 (6 samples)" in result.stdout


def test_unknown_prim(triangle_usd):
    result = inspect(triangle_usd.path, "--prim", "/World/nothing")
    assert result.exit_code == 1
    assert error_line(result).endswith(
        "cache.usda: no animated mesh at prim /World/nothing (animated meshes: /World/mesh)"
    )


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("missing.usda", None, "missing.usda: no such file"),
        ("empty.usdc", b"", "empty.usdc: the file is empty"),
        ("text.usda", b"hello\n", "text.usda: not a readable USD file"),
        ("notusd.usd", b"\x00\x01binary", "notusd.usd: not a readable USD file"),
        ("notabc.abc", b"hello", "notabc.abc: not a readable Alembic archive"),
        ("mesh.obj", b"v 0 0 0\n", "mesh.obj: not a USD or Alembic file"),
    ],
)
def test_unreadable_files(tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    result = inspect(path)
    assert result.exit_code == 1
    assert message in error_line(result)


def test_truncated_file(quad_usd, tmp_path):
    path = tmp_path / "truncated.usdc"
    path.write_bytes(quad_usd.path.read_bytes()[:500])
    result = inspect(path)
    assert result.exit_code == 1
    assert "truncated.usdc: not a readable USD file" in error_line(result)


def test_no_animated_mesh(tmp_path):
    rest, faces = grid_mesh()
    path = make_usd_cache(tmp_path, rest[None], faces)
    result = inspect(path)
    assert result.exit_code == 1
    assert "no animated mesh\n\nskipped:\n  /World/mesh: static (1 time samples of points)" in result.stdout
    assert error_line(result).endswith(
        "cache.usda: no animated mesh (/World/mesh: static (1 time samples of points), nothing to clean)"
    )


def edited(path: Path, edit) -> Path:
    stage = Usd.Stage.Open(str(path))
    edit(UsdGeom.Mesh(stage.GetPrimAtPath("/World/mesh")))
    stage.Save()
    return path


def test_nan_points_found_by_verify(tmp_path):
    rest, faces = grid_mesh()
    points = wave_motion(rest, 5)
    points[2, 4] = np.nan
    path = make_usd_cache(tmp_path, points, faces)
    assert inspect(path).exit_code == 0
    result = inspect(path, "--verify")
    assert result.exit_code == 1
    assert "not cleanable: time 3: 1 points are NaN or infinite (first: vertex 4)" in result.stdout
    assert error_line(result).endswith(
        "cache.usda: no cleanable mesh: /World/mesh: time 3: 1 points are NaN or infinite (first: vertex 4)"
    )


def test_vertex_count_change(tmp_path):
    rest, faces = grid_mesh()
    path = make_usd_cache(tmp_path, wave_motion(rest, 5), faces)
    edited(path, lambda mesh: mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.zeros((22, 3))), 3.0))
    assert inspect(path).exit_code == 0
    result = inspect(path, "--verify")
    assert result.exit_code == 1
    assert error_line(result).endswith("/World/mesh: time 3: the vertex count changes from 20 to 22")


def test_topology_change(tmp_path):
    rest, faces = grid_mesh()
    path = make_usd_cache(tmp_path, wave_motion(rest, 4), faces)

    def edit(mesh):
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)), 1.0)
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces[::-1].reshape(-1).astype(np.int32)), 2.0)

    result = inspect(edited(path, edit))
    assert result.exit_code == 1
    assert "topology changes" in result.stdout
    assert error_line(result).endswith("/World/mesh: time 2: the topology (faceVertexCounts/Indices) changes")


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda f: f.__setitem__((1, 2), f[1, 0]), "faces repeat a vertex (first: face 1"),
        (lambda f: f.__setitem__((3, 1), 500), "faces use vertex indices outside 0..19 (first: face 3, index 500)"),
        (lambda f: f.__setitem__((0, 0), -1), "faces use vertex indices outside 0..19 (first: face 0, index -1)"),
    ],
)
def test_bad_face_indices(tmp_path, corrupt, message):
    rest, faces = grid_mesh()
    faces = faces.copy()
    corrupt(faces)
    path = make_usd_cache(tmp_path, wave_motion(rest, 3), faces)
    result = inspect(path, "--json")
    assert result.exit_code == 1
    assert message in json.loads(result.stdout)["meshes"][0]["verdict"]
    assert message in error_line(result)


def test_subprocess_entry_point(triangle_usd, tmp_path):
    executable = Path(sys.executable).with_name("mocapclean")
    good = subprocess.run(
        [executable, "inspect", triangle_usd.path, "--json"], capture_output=True, text=True, timeout=60
    )
    assert good.returncode == 0 and json.loads(good.stdout)["meshes"][0]["n_faces"] == 24
    bad = subprocess.run([executable, "inspect", tmp_path / "missing.usd"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1
    assert bad.stderr == f"mocapclean: error: {tmp_path / 'missing.usd'}: no such file\n"
    usage = subprocess.run([executable, "inspect"], capture_output=True, text=True, timeout=60)
    assert usage.returncode == 2
