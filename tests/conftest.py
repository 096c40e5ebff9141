"""Shared test data: mesh caches built in code (USD with pxr, Alembic with alembic3d).

Builders (plain functions, importable with ``from conftest import ...``):

- :func:`grid_mesh` -- a flat grid of quads or triangles.
- :func:`wave_motion` -- frames of a travelling wave over a rest mesh.
- :func:`make_usd_cache` -- a USD stage with one animated ``UsdGeom.Mesh``.
- :func:`make_abc_cache` -- an Alembic archive with one animated ``PolyMesh`` under an Xform.

Fixtures: ``triangle_usd``, ``quad_usd``, ``quad_abc`` (each a :class:`Cache` record).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest


@dataclass(frozen=True)
class Cache:
    """A cache file built for a test and what was put into it.

    Attributes
    ----------
    path : pathlib.Path
    prim : str
        Prim path (USD) or object full name (Alembic) of the animated mesh.
    points : numpy.ndarray
        float64 (T, n, 3), the points written (stored as float32 in the file).
    faces : numpy.ndarray
        int (m, k), the faces (k vertices each).
    times : numpy.ndarray
        float64 (T,), time codes of the samples.
    """

    path: Path
    prim: str
    points: np.ndarray
    faces: np.ndarray
    times: np.ndarray


def grid_mesh(nx: int = 4, ny: int = 3, *, quads: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A flat grid in the xz plane (y up), ``nx`` by ``ny`` cells of size 1.

    Returns
    -------
    points : numpy.ndarray
        float64, shape ((nx + 1) * (ny + 1), 3).
    faces : numpy.ndarray
        int64, shape (nx * ny, 4) counter-clockwise quads, or (2 * nx * ny, 3) triangles.
    """
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    points = np.stack([i.ravel(), np.zeros(i.size), j.ravel()], axis=1).astype(np.float64)
    corner = (np.arange(nx)[:, None] * (ny + 1) + np.arange(ny)[None, :]).ravel()
    quad = np.stack([corner, corner + 1, corner + ny + 2, corner + ny + 1], axis=1)
    if quads:
        return points, quad
    return points, np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])


def wave_motion(rest: np.ndarray, n_frames: int = 6, *, seed: int = 0) -> np.ndarray:
    """Frames of a travelling wave in y over ``rest``, with a little noise (distinct per frame).

    Returns
    -------
    numpy.ndarray
        float64, shape (n_frames, n, 3).
    """
    rng = np.random.default_rng(seed)
    phase = np.arange(n_frames)[:, None] * 0.4 + rest[None, :, 0] * 0.7
    frames = np.repeat(rest[None], n_frames, axis=0)
    frames[:, :, 1] += 0.3 * np.sin(phase)
    return frames + 0.01 * rng.standard_normal(frames.shape)


def make_usd_cache(
    directory: Path,
    points: np.ndarray,
    faces: np.ndarray,
    *,
    name: str = "cache.usda",
    prim: str = "/World/mesh",
    fps: float = 24.0,
    times: np.ndarray | None = None,
    up_axis: str = "Y",
    meters_per_unit: float = 0.01,
    normals: bool = False,
    velocities: bool = False,
    uvs: bool = False,
) -> Path:
    """Write a USD stage holding one animated mesh; the format follows ``name``'s extension.

    Parameters
    ----------
    directory : pathlib.Path
        Where to write (``tmp_path``).
    points : numpy.ndarray
        float (T, n, 3), one frame per time sample (stored as point3f).
    faces : numpy.ndarray
        int (m, k): faces of k vertices (faceVertexCounts all k).
    name : str
        File name (``.usda``, ``.usdc`` or ``.usd``).
    prim : str
        Path of the Mesh prim; its ancestors are Xforms, the first one is the default prim.
    fps : float
        timeCodesPerSecond and framesPerSecond.
    times : numpy.ndarray, optional
        float (T,): time codes of the samples, default 1, 2, ..., T.
    up_axis, meters_per_unit : str, float
        Stage metadata.
    normals, velocities, uvs : bool
        Also author time-sampled vertex normals, time-sampled velocities, and a constant
        faceVarying ``primvars:st``, so that tests can check what a cleaned layer does to them.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    points = np.asarray(points, dtype=np.float64)
    times = np.arange(1, points.shape[0] + 1, dtype=np.float64) if times is None else np.asarray(times, float)
    path = Path(directory) / name
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(float(times[0]))
    stage.SetEndTimeCode(float(times[-1]))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    mesh_path = Sdf.Path(prim)
    for ancestor in reversed(mesh_path.GetParentPath().GetPrefixes()):
        UsdGeom.Xform.Define(stage, ancestor)
    stage.SetDefaultPrim(stage.GetPrimAtPath(mesh_path.GetPrefixes()[0]))
    mesh = UsdGeom.Mesh.Define(stage, mesh_path)
    faces = np.asarray(faces)
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(faces), faces.shape[1], dtype=np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
    if uvs:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
        )
        st.Set(Vt.Vec2fArray.FromNumpy(np.linspace(0, 1, faces.size * 2).reshape(-1, 2)))
    for frame, t in zip(points, times):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(frame), t)
        if normals:
            mesh.GetNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(np.tile([0.0, 1.0, 0.0], (len(frame), 1))), t)
        if velocities:
            mesh.GetVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(np.ones_like(frame)), t)
    stage.GetRootLayer().Save()
    return path


def make_abc_cache(
    directory: Path,
    points: np.ndarray,
    faces: np.ndarray,
    *,
    name: str = "cache.abc",
    xform: str = "body",
    mesh: str = "bodyShape",
    fps: float = 24.0,
    seconds: np.ndarray | None = None,
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0),
    uvs: bool = False,
) -> Path:
    """Write an Alembic archive ``/xform/mesh`` holding one animated PolyMesh.

    Parameters
    ----------
    directory : pathlib.Path
        Where to write.
    points : numpy.ndarray
        float (T, n, 3), one frame per sample.
    faces : numpy.ndarray
        int (m, k).
    fps : float
        Uniform sampling at 1/fps seconds starting at 1/fps (frame 1), unless ``seconds``.
    seconds : numpy.ndarray, optional
        float (T,): sample times in seconds, written as an acyclic time sampling (sub-frame
        or irregular samples, as motion-blur caches have).
    translation : tuple of float
        A constant translation of the Xform, to check that the hierarchy is copied.
    uvs : bool
        Also write faceVarying UVs on the first sample.

    Returns
    -------
    pathlib.Path
        The written file.
    """
    import imath
    from alembic3d.Abc import OArchive
    from alembic3d.AbcCoreAbstract import AcyclicFlag, TimeSampling, TimeSamplingType, TimeVector
    from alembic3d.AbcGeom import (
        GeometryScope,
        OPolyMesh,
        OPolyMeshSchemaSample,
        OV2fGeomParamSample,
        OXform,
        XformSample,
    )

    path = Path(directory) / name
    archive = OArchive(str(path))
    if seconds is None:
        sampling = TimeSampling(1.0 / fps, 1.0 / fps)
    else:
        vector = TimeVector()
        for t in seconds:
            vector.append(float(t))
        sampling = TimeSampling(TimeSamplingType(AcyclicFlag.kAcyclic), vector)
    index = archive.addTimeSampling(sampling)
    parent = OXform(archive.getTop(), xform, index)
    sample = XformSample()
    sample.setTranslation(imath.V3d(*translation))
    parent.getSchema().set(sample)
    schema = OPolyMesh(parent, mesh, index).getSchema()
    faces = np.asarray(faces)
    counts = imath.IntArray(len(faces))
    np.asarray(counts)[:] = faces.shape[1]
    indices = imath.IntArray(faces.size)
    np.asarray(indices)[:] = faces.reshape(-1)
    for k, frame in enumerate(np.asarray(points, dtype=np.float64)):
        positions = imath.V3fArray(len(frame))
        np.asarray(positions)[:] = frame
        if k == 0 and uvs:
            values = imath.V2fArray(faces.size)
            np.asarray(values)[:] = np.linspace(0, 1, faces.size * 2).reshape(-1, 2)
            schema.set(
                OPolyMeshSchemaSample(
                    positions, indices, counts, OV2fGeomParamSample(values, GeometryScope.kFacevaryingScope)
                )
            )
        else:
            schema.set(OPolyMeshSchemaSample(positions, indices, counts))
    return path


@pytest.fixture
def triangle_usd(tmp_path: Path) -> Cache:
    """A 6-frame animated triangle grid (24 triangles, 20 vertices) in ``cache.usda``."""
    rest, faces = grid_mesh(quads=False)
    points = wave_motion(rest, 6)
    path = make_usd_cache(tmp_path, points, faces, normals=True, velocities=True, uvs=True)
    return Cache(path, "/World/mesh", points, faces, np.arange(1.0, 7.0))


@pytest.fixture
def quad_usd(tmp_path: Path) -> Cache:
    """An 8-frame animated quad grid (12 quads, 20 vertices) in ``quads.usdc`` (crate)."""
    rest, faces = grid_mesh(quads=True)
    points = wave_motion(rest, 8, seed=1)
    path = make_usd_cache(tmp_path, points, faces, name="quads.usdc", prim="/Asset/geo/body")
    return Cache(path, "/Asset/geo/body", points, faces, np.arange(1.0, 9.0))


@pytest.fixture
def quad_abc(tmp_path: Path) -> Cache:
    """A 6-frame animated quad grid at ``/body/bodyShape`` in ``cache.abc`` (24 fps, frames 1..6)."""
    pytest.importorskip("alembic3d")
    rest, faces = grid_mesh(quads=True)
    points = wave_motion(rest, 6, seed=2)
    path = make_abc_cache(tmp_path, points, faces, translation=(1.0, 2.0, 3.0), uvs=True)
    return Cache(path, "/body/bodyShape", points, faces, np.arange(1.0, 7.0))
