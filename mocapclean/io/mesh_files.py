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
    """Read a triangle mesh from a ``.ply``, ``.obj`` or ``.off`` file (through pymeshlab).

    Vertices come in file order (the loader neither merges nor cleans them), so two poses of
    one asset keep their correspondence.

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
    import pymeshlab

    file = checks.require_input_file(path)
    if file.suffix.lower() not in MESH_EXTENSIONS:
        raise InputError(f"{file}: not a mesh file (expected {', '.join(MESH_EXTENSIONS)})")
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
