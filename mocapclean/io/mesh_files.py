"""Single meshes and OBJ frame sequences: poses for geodesics, research data for benchmarks."""

from __future__ import annotations

import gzip
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mocapclean.errors import InputError, MeshError
from mocapclean.io import checks

#: Formats read by :func:`read_mesh_file`.
MESH_EXTENSIONS = (".ply", ".obj", ".off")
_VERTEX = re.compile(rb"^v[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.MULTILINE)
_FACE = re.compile(rb"^f[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)[ \t\r]*$", re.MULTILINE)
_FACE_ANY = re.compile(rb"^f[ \t]", re.MULTILINE)


def read_mesh_file(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh from a ``.ply``, ``.obj`` or ``.off`` file.

    PLY files with ``x, y, z`` vertex properties and a face list property (``vertex_indices`` or
    ``vertex_index``), ascii or binary, are parsed with numpy (:func:`read_ply`: no pymeshlab
    import, which costs more than the parse); other PLY layouts and the other formats go
    through pymeshlab. Vertices come in file order (neither loader merges nor cleans them), so
    two poses of one asset keep their correspondence.

    Returns
    -------
    points : numpy.ndarray
        float64, shape (n, 3).
    faces : numpy.ndarray
        int64, shape (m, 3); polygons are triangulated by the loader.

    Raises
    ------
    InputError
        A missing or unreadable file, or one of another format.
    MeshError
        NaN or infinite points, or bad face indices.
    """
    file = checks.require_input_file(path)
    if file.suffix.lower() not in MESH_EXTENSIONS:
        raise InputError(f"{file}: not a mesh file (expected {', '.join(MESH_EXTENSIONS)})")
    if file.suffix.lower() == ".ply":
        parsed = read_ply(file)
        if parsed is not None:
            _check_mesh(*parsed, where=str(file))
            return parsed
    import pymeshlab

    meshes = pymeshlab.MeshSet()
    try:
        meshes.load_new_mesh(str(file))
    except pymeshlab.PyMeshLabException as error:
        raise InputError(f"{file}: cannot be read as a mesh ({' '.join(str(error).split())})") from None
    mesh = meshes.current_mesh()
    points = np.array(mesh.vertex_matrix(), dtype=np.float64)
    faces = np.array(mesh.face_matrix(), dtype=np.int64)
    _check_mesh(points, faces, where=str(file))
    return points, faces


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """Parse a PLY triangle mesh with numpy, or return None for a layout it does not handle.

    Handled: ascii, binary little- and big-endian; a ``vertex`` element with ``x, y, z`` among
    scalar properties, then a ``face`` element whose only property is the vertex list, all faces
    triangles; no other elements. Anything else (other elements, extra face properties, polygons)
    returns None so that the caller falls back to a general loader.

    Returns
    -------
    (points, faces) : float64 (n, 3) and int64 (m, 3) arrays, or None
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' magic or 'end_header')")
    body = data[data.index(b"\n", end) + 1 :]
    fmt: str | None = None
    elements: list[tuple[str, int, list[list[str]]]] = []  # (name, count, properties)
    for line in data[:end].decode("ascii", "replace").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
    names = [name for name, _, _ in elements]
    if names != ["vertex", "face"] or fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        return None
    (_, n, vprops), (_, m, fprops) = elements
    if any(p[0] == "list" or p[0] not in _PLY_TYPES for p in vprops) or len(fprops) != 1 or fprops[0][0] != "list":
        return None
    columns = [p[1] for p in vprops]
    if not {"x", "y", "z"} <= set(columns) or fprops[0][3] not in ("vertex_indices", "vertex_index"):
        return None
    xyz = [columns.index(c) for c in "xyz"]
    count_type, index_type = _PLY_TYPES.get(fprops[0][1]), _PLY_TYPES.get(fprops[0][2])
    if count_type is None or index_type is None:
        return None
    if fmt == "ascii":
        try:
            values = np.array(body.split(), dtype=np.float64)
        except ValueError:
            return None  # not numbers: the general loader reports the file
        width = len(columns)
        if values.size != n * width + 4 * m:
            return None  # polygons, or a short file: let the general loader say which
        points = values[: n * width].reshape(n, width)[:, xyz]
        faces = values[n * width :].reshape(m, 4)
        if not np.all(faces[:, 0] == 3):
            return None
        return np.ascontiguousarray(points), faces[:, 1:].astype(np.int64)
    order = "<" if fmt == "binary_little_endian" else ">"
    vertex = np.dtype([(f"p{i}", order + _PLY_TYPES[p[0]]) for i, p in enumerate(vprops)])
    face = np.dtype([("count", order + count_type), ("index", order + index_type, 3)])
    if len(body) < n * vertex.itemsize + m * face.itemsize:
        return None
    records = np.frombuffer(body, dtype=vertex, count=n)
    points = np.stack([records[f"p{i}"].astype(np.float64) for i in xyz], axis=1)
    triangles = np.frombuffer(body, dtype=face, count=m, offset=n * vertex.itemsize)
    if not np.all(triangles["count"] == 3):
        return None
    return points, triangles["index"].astype(np.int64)


def read_obj_sequence(paths: Sequence[str | os.PathLike]) -> tuple[np.ndarray, np.ndarray]:
    """Read OBJ frames (plain or ``.obj.gz``) of one triangle mesh into one array.

    Only ``v`` and triangular ``f`` lines are parsed (``f 1/1/1 2/2/2 3/3/3`` forms included),
    with regular expressions over the whole file and numpy conversion, no per-line Python.

    Parameters
    ----------
    paths : sequence of path
        The frames, in order. The faces are taken from the first frame and every frame must
        have the same vertex count.

    Returns
    -------
    points : numpy.ndarray
        float64, shape (T, n, 3).
    faces : numpy.ndarray
        int64, shape (m, 3), 0-based.

    Raises
    ------
    InputError
        No paths, a missing file, or a frame without vertices or with non-triangular faces.
    MeshError
        A frame whose vertex count differs from the first, NaN points or bad face indices.
    """
    if not paths:
        raise InputError("read_obj_sequence: no OBJ files given")
    frames, faces = [], None
    for path in paths:
        file = checks.require_input_file(path)
        data = gzip.decompress(file.read_bytes()) if file.suffix.lower() == ".gz" else file.read_bytes()
        points = np.array(_VERTEX.findall(data), dtype=np.float64)
        if points.size == 0:
            raise InputError(f"{file}: no vertices ('v' lines) in the OBJ file")
        if faces is None:
            faces = _obj_faces(data, file)
            _check_mesh(points, faces, where=str(file))
        elif points.shape[0] != frames[0].shape[0]:
            raise MeshError(f"{file}: the vertex count changes from {frames[0].shape[0]} to {points.shape[0]}")
        frames.append(points)
    stacked = np.stack(frames)
    bad = ~np.isfinite(stacked).all(axis=(1, 2))
    if bad.any():
        raise MeshError(f"{paths[int(np.flatnonzero(bad)[0])]}: NaN or infinite points")
    assert faces is not None  # read from the first of the (non-empty) paths
    return stacked, faces


def _obj_faces(data: bytes, file: Path) -> np.ndarray:
    corners = _FACE.findall(data)
    if len(corners) != len(_FACE_ANY.findall(data)):
        raise InputError(f"{file}: only triangular faces are read from OBJ sequences")
    if not corners:
        return np.empty((0, 3), dtype=np.int64)
    # "12/5/7" -> 12: the vertex index is what precedes the first slash.
    tokens = np.array(corners, dtype=bytes)
    vertex = np.char.partition(tokens, b"/")[..., 0].astype(np.int64)
    n = len(_VERTEX.findall(data))
    # OBJ indices are 1-based, negative ones count back from the end.
    return np.where(vertex < 0, vertex + n, vertex - 1)


def _check_mesh(points: np.ndarray, faces: np.ndarray, *, where: str) -> None:
    if not np.isfinite(points).all():
        raise MeshError(f"{where}: NaN or infinite points")
    problems = checks.topology_problems(np.full(len(faces), 3, dtype=np.int64), faces.reshape(-1), len(points))
    if problems:
        raise MeshError(f"{where}: {problems[0]}")
