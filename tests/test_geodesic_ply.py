"""The numpy PLY reader of the geodesic command's mesh files: ascii and binary, fallbacks."""

import numpy as np
import pytest

from mocapclean.io.mesh_files import read_mesh_file, read_ply
from tests.shapes import box_mesh


def _header(fmt, n, m, index="vertex_indices", coordinate="float"):
    return (
        f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {n}\n"
        + "".join(f"property {coordinate} {c}\n" for c in "xyz")
        + f"element face {m}\nproperty list uchar int {index}\nend_header\n"
    ).encode()


@pytest.fixture
def mesh():
    V, F = box_mesh(segments=(2, 2, 3))
    return V + [0.1234567, -2.5, 7.0], F


def test_ascii_ply(tmp_path, mesh):
    V, F = mesh
    body = "".join(f"{float(a)!r} {float(b)!r} {float(c)!r}\n" for a, b, c in V) + "".join(
        f"3 {a} {b} {c}\n" for a, b, c in F
    )
    path = tmp_path / "a.ply"
    path.write_bytes(_header("ascii", len(V), len(F), index="vertex_index", coordinate="double") + body.encode())
    points, faces = read_mesh_file(path)
    assert np.array_equal(points, V) and np.array_equal(faces, F) and faces.dtype == np.int64


@pytest.mark.parametrize("order,fmt", [("<", "binary_little_endian"), (">", "binary_big_endian")])
def test_binary_ply(tmp_path, mesh, order, fmt):
    V, F = mesh
    face = np.zeros(len(F), dtype=[("count", "u1"), ("index", order + "i4", 3)])
    face["count"], face["index"] = 3, F
    path = tmp_path / "b.ply"
    path.write_bytes(_header(fmt, len(V), len(F)) + V.astype(order + "f4").tobytes() + face.tobytes())
    points, faces = read_ply(path)
    assert np.array_equal(points, V.astype(np.float32)) and np.array_equal(faces, F)


def test_other_layouts_fall_back(tmp_path, mesh):
    V, F = mesh
    # Quads are not read here (the general loader triangulates them).
    body = "".join(f"{a} {b} {c}\n" for a, b, c in V) + "4 0 1 2 3\n"
    path = tmp_path / "q.ply"
    path.write_bytes(_header("ascii", len(V), 1) + body.encode())
    assert read_ply(path) is None
