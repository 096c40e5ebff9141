"""The records that every cache adapter returns (:func:`mocapclean.io.read_info`).

Times are *time codes* in both formats: USD time codes as the stage reports them (layer offsets
applied), and for Alembic the sample time in seconds multiplied by the archive's frames per
second, so that ``frames 10:20`` means the same in a USD and in an Alembic cache.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocapclean.errors import InputError, MeshError


@dataclass(frozen=True)
class MeshInfo:
    """One animated mesh of a cache.

    Attributes
    ----------
    prim : str
        USD prim path (``/World/body``) or Alembic object full name (``/body/bodyShape``).
    n_vertices : int
        Vertex count at the first time sample.
    n_faces : int
        Face count.
    face_vertex_counts : numpy.ndarray
        int32, shape (n_faces,): vertices of each face (3 triangle, 4 quad, any polygon size).
    face_vertex_indices : numpy.ndarray
        int32, shape (sum(face_vertex_counts),): vertex indices of the faces, face after face.
    times : numpy.ndarray
        float64, shape (T,): time codes of the point samples, strictly ascending.
    polygon_sizes : tuple of int
        The distinct face sizes, ascending (``(3,)`` for a triangle mesh, ``(4,)`` for quads).
    constant_topology : bool
        Whether face counts and indices are the same at every time sample.
    problems : tuple of str
        One line per reason this mesh cannot be cleaned (empty when it can).
    """

    prim: str
    n_vertices: int
    n_faces: int
    face_vertex_counts: np.ndarray = field(repr=False)
    face_vertex_indices: np.ndarray = field(repr=False)
    times: np.ndarray = field(repr=False)
    polygon_sizes: tuple[int, ...]
    constant_topology: bool
    problems: tuple[str, ...] = ()

    @property
    def cleanable(self) -> bool:
        """Whether the mesh can be cleaned (it has no problems)."""
        return not self.problems

    @property
    def frame_range(self) -> tuple[float, float]:
        """First and last time code of the point samples."""
        return float(self.times[0]), float(self.times[-1])


@dataclass(frozen=True)
class CacheInfo:
    """What a cache file holds: its time metadata and its animated meshes.

    Attributes
    ----------
    path : str
        The file, as given.
    format : str
        ``'usd'`` or ``'alembic'``.
    fingerprint : str
        sha256 hex digest of the file bytes.
    time_codes_per_second : float
        USD ``timeCodesPerSecond``; for Alembic equal to ``frames_per_second``.
    frames_per_second : float
        Playback rate.
    start_time, end_time : float
        Time code range of the cache (stage start/end time codes, or the Alembic archive's
        sample range).
    up_axis : str or None
        ``'Y'`` or ``'Z'``; None for Alembic, which stores no up axis.
    meters_per_unit : float or None
        Linear unit; None for Alembic, which stores no unit.
    meshes : tuple of MeshInfo
        The animated meshes (points with more than one time sample), in file order.
    skipped : tuple of str
        One line per mesh found but not listed in ``meshes``: static, instanced, skinned with
        UsdSkel, or a schema the adapter does not read.
    """

    path: str
    format: str
    fingerprint: str
    time_codes_per_second: float
    frames_per_second: float
    start_time: float
    end_time: float
    up_axis: str | None
    meters_per_unit: float | None
    meshes: tuple[MeshInfo, ...]
    skipped: tuple[str, ...] = ()

    def mesh(self, prim: str) -> MeshInfo:
        """The animated mesh at ``prim``.

        Raises
        ------
        InputError
            When the cache has no animated mesh at ``prim``; the message lists those it has.
        """
        for info in self.meshes:
            if info.prim == prim:
                return info
        known = ", ".join(info.prim for info in self.meshes) or "none"
        raise InputError(f"{self.path}: no animated mesh at prim {prim} (animated meshes: {known})")

    def cleanable_meshes(self) -> tuple[MeshInfo, ...]:
        """The meshes that can be cleaned.

        Raises
        ------
        MeshError
            When there is none; the message gives the reason of the first mesh, or says that
            the file has no animated mesh (and what was skipped).
        """
        good = tuple(info for info in self.meshes if info.cleanable)
        if good:
            return good
        if self.meshes:
            first = self.meshes[0]
            raise MeshError(f"{self.path}: no cleanable mesh: {first.prim}: {first.problems[0]}")
        why = f" ({self.skipped[0]}{' ...' if len(self.skipped) > 1 else ''})" if self.skipped else ""
        raise MeshError(f"{self.path}: no animated mesh{why}")
