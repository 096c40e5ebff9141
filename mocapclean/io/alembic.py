"""Alembic mesh caches through alembic3d (PyAlembic): read PolyMesh ``P`` samples, write a new .abc.

Times are exposed as time codes (seconds times the archive's frames per second), as for USD.
Samples are always addressed by *index* (``property.getValue(i)``): ``ISampleSelector(i)`` with
a Python int selects by *time* in these bindings. Arrays returned by Alembic share memory
with its sample cache, so they are copied before use. Sample times are taken from each
object's own time sampling, which may be sub-frame (motion blur) or acyclic.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import imath
import numpy as np
from alembic3d.Abc import CreateArchiveWithInfo, GetArchiveInfo, IArchive, OObject, WrapExistingFlag
from alembic3d.AbcCoreAbstract import AcyclicFlag, TimeSampling, TimeSamplingType, TimeVector
from alembic3d.AbcGeom import (
    IPolyMesh,
    ISubD,
    IXform,
    OPolyMesh,
    OPolyMeshSchemaSample,
    OV2fGeomParamSample,
    OXform,
)

from mocapclean import __version__
from mocapclean.config import DEFAULT_FPS  # when neither the archive (dccFPS) nor its sampling gives one
from mocapclean.errors import InputError, OutputError
from mocapclean.io import checks
from mocapclean.io.atomic import atomic_output, require_space
from mocapclean.io.provenance import frames_record, provenance_record
from mocapclean.io.types import CacheInfo, MeshInfo

#: Extensions read as Alembic.
EXTENSIONS = (".abc",)
#: Two sample times closer than this (seconds) are the same sample.
_TIME_TOLERANCE = 1e-6
#: Bytes of an archive beyond its samples (headers, object and property descriptions, indices).
_SLACK = 1 << 16


def read_info(path: str | os.PathLike) -> CacheInfo:
    """Describe an Alembic cache: frame rate, sample range and animated PolyMeshes.

    The frame rate is the archive's ``dccFPS`` when written, else one over the time per cycle
    of the first animated mesh's uniform or cyclic sampling, else 24. ``up_axis`` is ``'Y'``
    and ``meters_per_unit`` 1.0 (Alembic stores neither).

    Parameters
    ----------
    path : str or os.PathLike
        An ``.abc`` file (Ogawa or HDF5).

    Returns
    -------
    CacheInfo
        With ``time_codes_per_second == frames_per_second``; ``meshes`` are the PolyMeshes
        with more than one sample; ``skipped`` notes static meshes, SubDs and instances.

    Raises
    ------
    InputError
        A missing file, or one that alembic3d cannot read as an Ogawa or HDF5 archive.
    """
    file = checks.require_input_file(path)
    archive = _open(file)
    skipped, found = [], []
    for obj in _walk(archive.getTop()):
        kind = _kind(obj)
        if kind == "subd":
            skipped.append(f"{obj.getFullName()}: a SubD object; only PolyMesh objects are read")
        elif kind == "mesh" and obj.isInstanceDescendant():
            skipped.append(f"{obj.getFullName()}: an instance of {obj.instanceSourcePath()}; clean the source object")
        elif kind == "mesh":
            schema = IPolyMesh(obj, WrapExistingFlag.kWrapExisting).getSchema()
            if schema.getNumSamples() < 2:
                skipped.append(f"{obj.getFullName()}: static ({schema.getNumSamples()} samples of P), nothing to clean")
            else:
                found.append((obj.getFullName(), schema))
    fps = _frames_per_second(archive, [schema for _, schema in found])
    meshes = tuple(_mesh_info(name, schema, fps) for name, schema in found)
    start, end = checks.sample_span(meshes) or (0.0, 0.0)
    return CacheInfo(
        path=str(path),
        format="alembic",
        fingerprint=checks.fingerprint(file),
        time_codes_per_second=fps,
        frames_per_second=fps,
        start_time=float(start),
        end_time=float(end),
        up_axis=None,
        meters_per_unit=None,
        meshes=meshes,
        skipped=tuple(skipped),
    )


def read_points(
    path: str | os.PathLike, prim: str, times: np.ndarray | None = None, *, n_vertices: int | None = None
) -> np.ndarray:
    """Read the ``P`` samples of one PolyMesh at some of its sample times.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.abc`` file.
    prim : str
        Full name of the PolyMesh object (``/body/bodyShape``, :attr:`MeshInfo.prim`).
    times : numpy.ndarray, optional
        float, shape (T,): time codes of samples (a subset of :attr:`MeshInfo.times`);
        default all samples.
    n_vertices : int, optional
        Expected vertex count; default the count of the first sample read.

    Returns
    -------
    numpy.ndarray
        float64, shape (T, n, 3), in the object's local space.

    Raises
    ------
    InputError
        A bad file, an unknown object, or a time that is not a sample time.
    MeshError
        A sample whose vertex count differs or that holds NaN or infinite points.
    """
    file = checks.require_input_file(path)
    archive = _open(file)
    schema = _mesh_schema(archive, file, prim)
    fps = _frames_per_second(archive, [schema])
    indices = _sample_indices(schema, fps, times, where=f"{file}: {prim}")
    return _read_positions(schema, indices, fps, n_vertices, where=f"{file}: {prim}")


def read_window(
    path: str | os.PathLike, prim: str, start: float, end: float, *, n_vertices: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The time codes ``(T,)`` of one PolyMesh's samples with ``start <= time code <= end``, and their points
    ``(T, n, 3)`` (float64 both); raises as :func:`read_points` does, and for a window holding no sample."""
    file = checks.require_input_file(path)
    archive = _open(file)
    schema = _mesh_schema(archive, file, prim)
    fps = _frames_per_second(archive, [schema])
    samples = _time_codes(schema, fps)
    indices = np.flatnonzero((samples >= start - 1e-9) & (samples <= end + 1e-9))
    if indices.size == 0:
        raise InputError(f"{file}: {prim}: no sample in {start:g}..{end:g} (samples {samples[0]:g}..{samples[-1]:g})")
    return samples[indices], _read_positions(schema, indices, fps, n_vertices, where=f"{file}: {prim}")


def files_read(path: str | os.PathLike) -> list[Path]:
    """The Alembic file (an archive composes no other file here)."""
    return [checks.require_input_file(path)]


def write_cleaned(
    source_path: str | os.PathLike,
    output_path: str | os.PathLike,
    meshes: Mapping[str, tuple[np.ndarray, np.ndarray | Iterable[np.ndarray]]],
    *,
    provenance: dict,
    sublayer_source: bool = False,
    frame_status: Mapping[str, dict] | None = None,
) -> dict[str, list[str]]:
    """Write a new ``.abc`` with the source's hierarchy and topology and the cleaned ``P``.

    Xforms are copied with their samples, PolyMeshes with their face counts, face indices
    and UVs (those of the first sample, held); a cleaned mesh gets exactly the given samples (at the given times, so a
    ``--frames`` range gives a shorter mesh), the other meshes keep their own. Normals and
    velocities are not copied: they would be stale. Objects of other schemas are kept as
    plain objects (their children are copied). Provenance (tool version, parameters, source
    path and sha256) is the archive's user description, as JSON. Ogawa writes each sample as
    it is set, so frames given as windows are held one window at a time.

    Parameters
    ----------
    source_path, output_path : str or os.PathLike
        The source ``.abc`` and the new one (written atomically).
    meshes : mapping of str to (times, points)
        object full name -> (time codes float (T,) ascending, points float (T, n, 3) or an
        iterable of consecutive windows of them, float (T_k, n, 3)), taken in the archive's order.
    provenance : dict
        Parameters of the run (JSON-serialisable).
    sublayer_source : bool
        Ignored (Alembic has no layering); accepted so both adapters take the same call.
    frame_status : mapping of str to dict, optional
        Per prim, the QA of its frames (not converged, flagged), added to the mesh's provenance.

    Returns
    -------
    dict of str to list of str
        Per cleaned mesh, what is not carried over: normals and velocities.

    Raises
    ------
    OutputError
        The output is the source, is not ``.abc``, or cannot be written; no file is left.
    InputError, MeshError
        As for USD.
    """
    source = checks.require_input_file(source_path)
    output = Path(output_path)
    checks.refuse_overwrite(output, [source])
    if output.suffix.lower() not in EXTENSIONS:
        raise OutputError(
            f"{output}: a cleaned Alembic cache is written as .abc, not {output.suffix or 'no extension'}"
        )
    info = read_info(source)
    counts = {m.prim: m.n_vertices for m in info.meshes}
    requests = checks.check_write_request(meshes, counts, path=str(source))
    status = frame_status or {}
    meshes_record = {prim: {**frames_record(t), **status.get(prim, {})} for prim, (t, _) in requests.items()}
    description = json.dumps(
        {"mocapclean": provenance_record(provenance, source, info.fingerprint, meshes_record)}, default=str
    )
    # The archive holds at most the source's samples and the new positions (float32).
    estimate = (
        source.stat().st_size
        + sum(12 * t.size * counts[prim] for prim, (t, _) in requests.items())
        + len(description)
        + _SLACK
    )
    with atomic_output(output) as tmp:
        require_space(tmp, estimate)
        _write_archive(tmp, source, requests, info.frames_per_second, description)
    return {prim: ["normals", "velocities"] for prim in requests}


def _open(file: Path) -> IArchive:
    if file.suffix.lower() not in EXTENSIONS:
        raise InputError(f"{file}: not an Alembic file (expected .abc)")
    try:
        return IArchive(str(file))
    except RuntimeError as error:
        raise InputError(f"{file}: not a readable Alembic archive ({' '.join(str(error).split())})") from None


def _walk(obj):
    for child in obj.children:
        yield child
        yield from _walk(child)


def _kind(obj) -> str:
    meta = obj.getMetaData()
    if IPolyMesh.matches(meta):
        return "mesh"
    if ISubD.matches(meta):
        return "subd"
    if IXform.matches(meta):
        return "xform"
    return "other"


def _frames_per_second(archive: IArchive, schemas: list) -> float:
    fps = float(GetArchiveInfo(archive).get("dccFPS", 0.0) or 0.0)
    if fps > 0:
        return fps
    for schema in schemas:
        kind = schema.getTimeSampling().getTimeSamplingType()
        if kind.isUniform() or kind.isCyclic():
            return float(round(1.0 / kind.getTimePerCycle(), 6))
    return DEFAULT_FPS


def _time_codes(schema, fps: float) -> np.ndarray:
    sampling = schema.getTimeSampling()
    seconds = np.array([sampling.getSampleTime(i) for i in range(schema.getNumSamples())], dtype=np.float64)
    codes = seconds * fps
    # k / 24 s * 24 is not exactly k; snap to whole frames where it is one up to rounding.
    nearest = np.round(codes)
    return np.where(np.abs(codes - nearest) < 1e-6, nearest, codes)


def _mesh_info(name: str, schema, fps: float) -> MeshInfo:
    times = _time_codes(schema, fps)
    positions = schema.getPositionsProperty()
    counts_prop, indices_prop = schema.getFaceCountsProperty(), schema.getFaceIndicesProperty()
    counts = np.array(counts_prop.getValue(0), dtype=np.int32)
    indices = np.array(indices_prop.getValue(0), dtype=np.int32)
    first = np.asarray(positions.getValue(0), dtype=np.float64)
    n_last = len(positions.getValue(len(times) - 1))
    return checks.mesh_info(
        name,
        counts,
        indices,
        times,
        first=first,
        n_last=n_last,
        topology_changed_at=_topology_change(counts_prop, indices_prop, counts, indices, times),
        topology_names="face counts/indices",
    )


def _topology_change(counts_prop, indices_prop, counts, indices, times) -> float | None:
    if counts_prop.isConstant() and indices_prop.isConstant():
        return None
    for prop, first in ((counts_prop, counts), (indices_prop, indices)):
        samples = range(1, prop.getNumSamples())
        change = checks.first_change(
            first, ((times[min(i, len(times) - 1)], np.asarray(prop.getValue(i))) for i in samples)
        )
        if change is not None:
            return change
    return None


def _mesh_schema(archive: IArchive, file: Path, prim: str):
    obj = archive.getTop()
    for part in [p for p in prim.split("/") if p]:
        if obj.getChildHeader(part) is None:
            raise InputError(f"{file}: no object {prim} in the archive")
        obj = obj.getChild(part)
    if _kind(obj) != "mesh" or not prim.strip("/"):
        raise InputError(f"{file}: {prim} is not a PolyMesh")
    return IPolyMesh(obj, WrapExistingFlag.kWrapExisting).getSchema()


def _sample_indices(schema, fps: float, times: np.ndarray | None, *, where: str) -> np.ndarray:
    samples = _time_codes(schema, fps)
    if times is None:
        return np.arange(samples.size)
    wanted = np.atleast_1d(np.asarray(times, dtype=np.float64))
    nearest = np.clip(np.searchsorted(samples, wanted), 1, max(samples.size - 1, 1))
    left_closer = np.abs(samples[nearest - 1] - wanted) <= np.abs(
        samples[np.minimum(nearest, samples.size - 1)] - wanted
    )
    index = np.where(left_closer, nearest - 1, nearest)
    missing = np.abs(samples[index] - wanted) > _TIME_TOLERANCE * fps
    if missing.any():
        raise InputError(
            f"{where}: time {wanted[missing][0]:g} is not a sample time (samples {samples[0]:g}..{samples[-1]:g}, "
            f"{samples.size} of them)"
        )
    return index


def _read_positions(schema, indices: np.ndarray, fps: float, n_vertices: int | None, *, where: str) -> np.ndarray:
    positions = schema.getPositionsProperty()
    times = _time_codes(schema, fps)
    # np.array copies: the buffer belongs to Alembic's sample cache.
    samples = ((times[i], np.array(positions.getValue(int(i)), dtype=np.float64)) for i in indices)
    return checks.stacked_points(samples, indices.size, n_vertices, where=where)


def _write_archive(tmp: Path, source: Path, requests: dict, fps: float, description: str) -> None:
    # All Alembic objects are locals of this function: the archive is finalised (written)
    # when the last of them is released, which is on return.
    archive_in = _open(source)
    archive_out = CreateArchiveWithInfo(str(tmp), fps, f"mocapclean {__version__}", description)
    _copy_children(archive_in.getTop(), archive_out.getTop(), archive_out, requests, fps)


def _copy_children(parent_in, parent_out, archive_out, requests: dict, fps: float) -> None:
    for child in parent_in.children:
        kind = _kind(child)
        if kind == "xform":
            schema = IXform(child, WrapExistingFlag.kWrapExisting).getSchema()
            out = OXform(parent_out, child.getName(), archive_out.addTimeSampling(schema.getTimeSampling()))
            out_schema = out.getSchema()
            for i in range(schema.getNumSamples()):
                out_schema.set(schema.getValue(i))
        elif kind == "mesh":
            out = _copy_mesh(child, parent_out, archive_out, requests.get(child.getFullName()), fps)
        else:
            out = OObject(parent_out, child.getName())
        _copy_children(child, out, archive_out, requests, fps)


def _copy_mesh(child, parent_out, archive_out, request, fps: float):
    schema = IPolyMesh(child, WrapExistingFlag.kWrapExisting).getSchema()
    sampling, frames, count = schema.getTimeSampling(), None, schema.getNumSamples()
    if request is not None:
        times, frames = request
        count = times.size
        source_times = _time_codes(schema, fps)
        if source_times.shape != times.shape or np.abs(source_times - times).max() > _TIME_TOLERANCE * fps:
            seconds = TimeVector()
            for t in times / fps:
                seconds.append(float(t))
            sampling = TimeSampling(TimeSamplingType(AcyclicFlag.kAcyclic), seconds)
    out = OPolyMesh(parent_out, child.getName(), archive_out.addTimeSampling(sampling))
    out_schema = out.getSchema()
    uvs = schema.getUVsParam()
    uv_sample = _uv_sample(uvs) if uvs.valid() else None
    positions = schema.getPositionsProperty()
    counts_prop, indices_prop = schema.getFaceCountsProperty(), schema.getFaceIndicesProperty()
    for i in range(count):
        if frames is None:
            p = positions.getValue(i)
            counts = counts_prop.getValue(min(i, counts_prop.getNumSamples() - 1))
            indices = indices_prop.getValue(min(i, indices_prop.getNumSamples() - 1))
        else:
            frame = next(frames)
            p = imath.V3fArray(len(frame))
            np.asarray(p)[:] = frame
            counts, indices = counts_prop.getValue(0), indices_prop.getValue(0)
        if i == 0 and uv_sample is not None:
            # Later samples without UVs repeat the first: the UVs are constant, as in the source
            # of a cleanable (constant topology) mesh.
            out_schema.set(OPolyMeshSchemaSample(p, indices, counts, uv_sample))
        else:
            out_schema.set(OPolyMeshSchemaSample(p, indices, counts))
    if frames is not None:
        # Taking past the last frame checks that no frames are left over.
        next(frames, None)
    return out


def _uv_sample(uvs) -> OV2fGeomParamSample:
    value = uvs.getIndexedValue()
    if uvs.isIndexed():
        return OV2fGeomParamSample(value.getVals(), value.getIndices(), uvs.getScope())
    return OV2fGeomParamSample(value.getVals(), uvs.getScope())
