"""Validation shared by the cache adapters: files, topology, points and write requests.

Every message is one line of the form ``FILE: PRIM: time T: what is wrong``.
"""

from __future__ import annotations

import errno
import hashlib
import os
import stat
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from mocapclean.errors import InputError, MeshError, OutputError
from mocapclean.io.types import MeshInfo

_CHUNK = 1 << 20


def require_input_file(path: str | os.PathLike) -> Path:
    """Check that ``path`` is an existing, readable, non-empty regular file.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    file = Path(path)
    try:
        mode = file.stat().st_mode
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise InputError(f"{file}: a symlink loop (the link points back at itself)") from None
        if error.errno == errno.ENOENT:
            raise InputError(f"{file}: no such file") from None
        raise InputError(f"{file}: cannot be read: {error.strerror}") from None
    if not stat.S_ISREG(mode):
        raise InputError(f"{file}: not a regular file" + (" (a directory)" if stat.S_ISDIR(mode) else ""))
    try:
        with open(file, "rb") as handle:
            first = handle.read(1)
    except OSError as error:
        raise InputError(f"{file}: cannot be read: {error.strerror}") from None
    if not first:
        raise InputError(f"{file}: the file is empty")
    return file


def fingerprint(path: str | os.PathLike) -> str:
    """sha256 hex digest of the file bytes, read in 1 MiB chunks (caches can be many GiB)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def refuse_overwrite(output: str | os.PathLike, inputs: Sequence[str | os.PathLike]) -> None:
    """Raise :class:`OutputError` when ``output`` is (the same file as) one of ``inputs``.

    Paths are compared resolved, and with :func:`os.path.samefile` when both exist, so a
    relative path, a symlink or a hard link to an input is refused too.
    """
    out = Path(output)
    resolved = resolved_path(out, OutputError)
    for source in inputs:
        src = Path(source)
        same = resolved == resolved_path(src, InputError)
        if not same and out.exists() and src.exists():
            same = os.path.samefile(out, src)
        if same:
            raise OutputError(f"{out}: the output would overwrite the input {src}; choose another output path")


def resolved_path(path: str | os.PathLike, error: type = InputError) -> Path:
    """``path`` made absolute with its symlinks resolved; ``error`` (one line) on a symlink loop."""
    try:
        return Path(path).resolve()
    except RuntimeError:
        raise error(f"{path}: a symlink loop (the link points back at itself)") from None
    except OSError as failure:
        raise error(f"{path}: cannot be resolved: {failure.strerror}") from None


def check_outputs(outputs: Sequence[str | os.PathLike], reads: Sequence[str | os.PathLike]) -> None:
    """Check, before anything is computed, that every output can be written without losing data.

    Parameters
    ----------
    outputs : list of path-like
        Every file the command writes.
    reads : list of path-like
        Every file the command reads: the input, every layer of its stage, the config, the asset.

    Raises
    ------
    OutputError
        An output that is a file read, two outputs that are one file, an output that is a
        directory, or an output directory that is missing or not writable.
    """
    seen: dict[Path, Path] = {}
    for output in outputs:
        out = Path(output)
        refuse_overwrite(out, reads)
        resolved = resolved_path(out, OutputError)
        if resolved in seen:
            raise OutputError(f"{out}: the same file as the output {seen[resolved]}; choose distinct output paths")
        seen[resolved] = out
        if resolved.is_dir():
            raise OutputError(f"{out}: is a directory, expected a file path")
        parent = resolved.parent
        if not parent.is_dir():
            raise OutputError(f"{out}: the directory {parent} does not exist")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"{out}: the directory {parent} is not writable")


def topology_problems(counts: np.ndarray, indices: np.ndarray, n_vertices: int) -> list[str]:
    """Reasons why a face list cannot be cleaned; empty when it is sound.

    Parameters
    ----------
    counts : numpy.ndarray
        int, shape (n_faces,): vertices per face.
    indices : numpy.ndarray
        int, shape (sum(counts),): vertex indices, face after face.
    n_vertices : int
        Number of points.

    Returns
    -------
    list of str
        Messages such as ``"face 12 repeats vertex 7"`` (the first offender of each kind and
        how many there are).
    """
    problems = []
    if counts.size == 0:
        return ["the mesh has no faces"]
    small = np.flatnonzero(counts < 3)
    if small.size:
        problems.append(
            f"{small.size} faces have fewer than 3 vertices (first: face {small[0]}, {counts[small[0]]} vertices)"
        )
        return problems
    if int(counts.sum()) != indices.size:
        return [f"faceVertexCounts sum to {int(counts.sum())} but there are {indices.size} faceVertexIndices"]
    face_of_corner = np.repeat(np.arange(counts.size), counts)
    bad = np.flatnonzero((indices < 0) | (indices >= n_vertices))
    if bad.size:
        problems.append(
            f"{np.unique(face_of_corner[bad]).size} faces use vertex indices outside 0..{n_vertices - 1} "
            f"(first: face {face_of_corner[bad[0]]}, index {indices[bad[0]]})"
        )
    order = np.lexsort((indices, face_of_corner))
    faces, verts = face_of_corner[order], indices[order]
    dup = np.flatnonzero((faces[1:] == faces[:-1]) & (verts[1:] == verts[:-1]))
    if dup.size:
        problems.append(
            f"{np.unique(faces[dup]).size} faces repeat a vertex (first: face {faces[dup[0]]}, vertex {verts[dup[0]]})"
        )
    if not problems and counts.max() == 3 and not _has_a_hinge(indices.reshape(-1, 3)):
        problems.append(
            "no edge is shared by exactly two triangles: the bending energy needs at least one hinge "
            "(a single triangle, or triangles joined at vertices or non-manifold edges only)"
        )
    return problems


def _has_a_hinge(triangles: np.ndarray) -> bool:
    """Whether some edge has exactly two triangles (a hinge of the bending energy)."""
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    return bool(np.any(np.unique(edges, axis=0, return_counts=True)[1] == 2))


def mesh_info(
    prim: str,
    counts: np.ndarray,
    indices: np.ndarray,
    times: np.ndarray,
    *,
    first: np.ndarray,
    n_last: int,
    topology_changed_at: float | None,
    topology_names: str,
) -> MeshInfo:
    """The :class:`~mocapclean.io.types.MeshInfo` of a mesh read by an adapter, with its problems.

    ``first``: the points ``(n, 3)`` of the first sample; ``n_last``: the vertex count of the
    last; ``topology_changed_at``: the first time whose topology differs from the first sample's
    (None if constant); ``topology_names``: the format's names of the topology arrays, for the message.
    """
    n_first = len(first)
    problems = []
    if times.size < 3:
        problems.append(f"only {times.size} time samples of points; cleaning needs at least 3")
    if n_last != n_first:
        problems.append(f"time {times[-1]:g}: the vertex count changes from {n_first} to {n_last}")
    if topology_changed_at is not None:
        problems.append(f"time {topology_changed_at:g}: the topology ({topology_names}) changes")
    if n_first and np.isfinite(first).all() and not np.ptp(first, axis=0).any():
        problems.append(f"time {times[0]:g}: all points coincide (the mesh has no extent)")
    problems += topology_problems(counts, indices, n_first)
    return MeshInfo(
        prim=prim,
        n_vertices=n_first,
        n_faces=int(counts.size),
        face_vertex_counts=counts,
        face_vertex_indices=indices,
        times=times,
        polygon_sizes=tuple(int(s) for s in np.unique(counts)),
        constant_topology=topology_changed_at is None,
        problems=tuple(problems),
    )


def check_points(points: np.ndarray, n_vertices: int, *, where: str) -> None:
    """Raise :class:`MeshError` when a sample has the wrong vertex count or non-finite values.

    Parameters
    ----------
    points : numpy.ndarray
        float, shape (n, 3): one time sample.
    n_vertices : int
        Expected vertex count.
    where : str
        ``"FILE: PRIM: time T"``, the start of the message.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise MeshError(f"{where}: points have shape {points.shape}, expected ({n_vertices}, 3)")
    if points.shape[0] != n_vertices:
        raise MeshError(f"{where}: the vertex count changes from {n_vertices} to {points.shape[0]}")
    if np.isfinite(points.sum(dtype=np.float64)):
        return
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise MeshError(f"{where}: {bad.size} points are NaN or infinite (first: vertex {bad[0]})")


def stacked_points(samples: Iterable[tuple[float, np.ndarray]], count: int, n_vertices: int | None, *, where: str):
    """Stack point samples into one array, each checked with :func:`check_points` as it is taken.

    Parameters
    ----------
    samples : iterable of (float, numpy.ndarray)
        The time code and the points (float, shape (n, 3)) of each sample, ``count`` of them.
    count : int
    n_vertices : int, optional
        Expected vertex count; default the count of the first sample.
    where : str
        ``"FILE: PRIM"``, the start of messages.

    Returns
    -------
    numpy.ndarray
        float64, shape (count, n, 3); (0, n_vertices or 0, 3) without samples.
    """
    out = np.empty((0, n_vertices or 0, 3), dtype=np.float64)
    for row, (time, points) in enumerate(samples):
        points = np.asarray(points)
        if row == 0:
            out = np.empty((count, len(points) if n_vertices is None else n_vertices, 3), dtype=np.float64)
        check_points(points, out.shape[1], where=f"{where}: time {time:g}")
        out[row] = points
    return out


def first_change(first: np.ndarray, samples: Iterable[tuple[float, np.ndarray]]) -> float | None:
    """The time of the first of ``samples`` (time, array) that differs from ``first`` in shape or values, or None."""
    for time, value in samples:
        if value.shape != first.shape or not np.array_equal(value, first):
            return float(time)
    return None


def sample_span(meshes: Sequence[MeshInfo]) -> tuple[float, float] | None:
    """The first and last time sample over ``meshes``, or None without meshes."""
    if not meshes:
        return None
    return min(float(mesh.times[0]) for mesh in meshes), max(float(mesh.times[-1]) for mesh in meshes)


def check_write_request(
    meshes: Mapping[str, tuple[np.ndarray, np.ndarray | Iterable[np.ndarray]]],
    vertex_counts: Mapping[str, int],
    *,
    path: str,
) -> dict[str, tuple[np.ndarray, Iterator[np.ndarray]]]:
    """Validate the ``meshes`` argument of ``write_cleaned`` against the source's meshes.

    Parameters
    ----------
    meshes : mapping of str to (times, points)
        times float (T,), strictly ascending and finite; points float (T, n, 3), or an iterable of
        consecutive windows of them, float (T_k, n, 3) with T_k summing to T, finite.
    vertex_counts : mapping of str to int
        The source's animated meshes and their vertex counts.
    path : str
        The source file, for messages.

    Returns
    -------
    dict of str to (numpy.ndarray, iterator of numpy.ndarray)
        Per prim, times as float64 and an iterator over the frames, float (n, 3) views of the
        given points, each window checked (shape, count, finite values) as it is taken.

    Raises
    ------
    InputError
        An empty request, or a prim that is not an animated mesh of the source.
    MeshError
        Shapes that do not match, unordered times; NaN or infinite points and windows of the wrong
        shape or count are raised while the frames are taken.
    """
    if not meshes:
        raise InputError(f"{path}: nothing to write (no meshes given)")
    checked = {}
    for prim, (times, points) in meshes.items():
        if prim not in vertex_counts:
            known = ", ".join(vertex_counts) or "none"
            raise InputError(f"{path}: no animated mesh at prim {prim} (animated meshes: {known})")
        times = np.asarray(times, dtype=np.float64)
        n = vertex_counts[prim]
        if times.ndim != 1 or times.size == 0:
            raise MeshError(f"{path}: {prim}: times must be a non-empty 1-d array, got shape {times.shape}")
        if isinstance(points, np.ndarray) and points.shape != (times.size, n, 3):
            raise MeshError(f"{path}: {prim}: points have shape {points.shape}, expected ({times.size}, {n}, 3)")
        if not np.isfinite(times).all() or np.any(np.diff(times) <= 0):
            raise MeshError(f"{path}: {prim}: times must be finite and strictly ascending")
        windows = (points,) if isinstance(points, np.ndarray) else points
        checked[prim] = (times, _checked_frames(windows, times, n, where=f"{path}: {prim}"))
    return checked


def _checked_frames(windows: Iterable[np.ndarray], times: np.ndarray, n: int, *, where: str) -> Iterator[np.ndarray]:
    """The frames of ``windows`` one by one, each window checked when it is taken."""
    taken = 0
    for window in windows:
        window = np.asarray(window)
        if window.ndim != 3 or window.shape[1:] != (n, 3):
            raise MeshError(f"{where}: a window of points has shape {window.shape}, expected (frames, {n}, 3)")
        if taken + len(window) > times.size:
            raise MeshError(f"{where}: more frames of points than the {times.size} times")
        # A float64 sum is finite exactly when every value is (barring overflow, which only
        # errs on the safe side), and needs no (T, n, 3) boolean temporary.
        finite = np.isfinite(window.sum(axis=(1, 2), dtype=np.float64))
        if not finite.all():
            raise MeshError(f"{where}: time {times[taken + np.argmin(finite)]:g}: cleaned points are NaN or infinite")
        yield from window
        taken += len(window)
    if taken != times.size:
        raise MeshError(f"{where}: {taken} frames of points for {times.size} times")
