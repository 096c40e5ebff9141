"""USD mesh caches: read animated ``UsdGeom.Mesh`` prims, write the cleaned motion as a layer.

Reading goes through a composed :class:`pxr.Usd.Stage`, so references, payloads, layer offsets
and time scaling apply and time codes are those of the stage. Writing goes straight to a new
:class:`pxr.Sdf.Layer` holding only ``over`` specs: authoring through Sdf inside
``Sdf.ChangeBlock`` avoids a change notification per sample, which is what makes a long capture
write in seconds. A crate layer (``.usdc``, ``.usd``) is saved whenever :data:`FLUSH_BYTES` of
samples are authored: crate saves append to the file and leave the saved samples on disk, read
back only on demand, so the writer holds at most that many bytes of samples. A text layer
(``.usda``) cannot be saved in parts and holds all its samples until it is saved.
"""

from __future__ import annotations

import functools
import json
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from mocapclean import __version__
from mocapclean.config import DEFAULT_FPS
from mocapclean.errors import InputError, MeshError, OutputError
from mocapclean.io import checks
from mocapclean.io.atomic import atomic_output, require_space
from mocapclean.io.provenance import frames_record, provenance_record
from mocapclean.io.types import CacheInfo, MeshInfo

#: Extensions read as USD.
EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")
#: Output extension -> Sdf file format of the written layer (``.usd`` is written as crate).
_WRITE_FORMATS = {".usda": "usda", ".usdc": "usdc", ".usd": "usdc"}
#: Attributes whose values follow from the points: recomputed or blocked where points change.
_VELOCITY = "velocities"
_BLOCKED = ("normals", "primvars:normals", "accelerations")
#: Vt array class of the points attribute -> numpy dtype of its elements.
_PRECISION = {Vt.Vec3fArray: np.float32, Vt.Vec3dArray: np.float64, Vt.Vec3hArray: np.float16}
#: Bytes of samples authored in a crate output after which it is saved (and the samples leave memory).
FLUSH_BYTES = 1 << 26


def read_info(path: str | os.PathLike) -> CacheInfo:
    """Describe a USD cache: its time metadata and its animated meshes.

    Reads topology and one or two point samples per mesh, never the whole cache.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.usd``, ``.usda``, ``.usdc`` or ``.usdz`` file.

    Returns
    -------
    CacheInfo
        ``meshes`` lists every mesh whose points have more than one time sample, with its
        problems (changing topology or vertex count, bad face indices); ``skipped`` notes the
        static, instanced and UsdSkel-skinned meshes.

    Raises
    ------
    InputError
        A missing file, or one that USD cannot open as a stage.
    """
    file = checks.require_input_file(path)
    stage = _stage(file)
    meshes, skipped = [], []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if not prim.IsA(UsdGeom.Mesh):
            continue
        note = _not_cleanable_note(prim)
        if note:
            skipped.append(f"{prim.GetPath()}: {note}")
            continue
        samples = prim.GetAttribute(UsdGeom.Tokens.points).GetTimeSamples()
        if len(samples) < 2:
            skipped.append(f"{prim.GetPath()}: static ({len(samples)} time samples of points), nothing to clean")
            continue
        meshes.append(_mesh_info(UsdGeom.Mesh(prim), np.asarray(samples, dtype=np.float64)))
    span = None if stage.HasAuthoredTimeCodeRange() else checks.sample_span(meshes)
    start, end = span or (stage.GetStartTimeCode(), stage.GetEndTimeCode())
    return CacheInfo(
        path=str(path),
        format="usd",
        fingerprint=checks.fingerprint(file),
        time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
        frames_per_second=float(stage.GetFramesPerSecond()),
        start_time=float(start),
        end_time=float(end),
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
        meshes=tuple(meshes),
        skipped=tuple(skipped),
    )


def read_points(
    path: str | os.PathLike, prim: str, times: np.ndarray | None = None, *, n_vertices: int | None = None
) -> np.ndarray:
    """Read the points of one mesh at some of its time samples.

    Only the requested samples are read, so a long capture can be processed in windows.

    Parameters
    ----------
    path : str or os.PathLike
        The USD file.
    prim : str
        Path of an animated mesh prim (:attr:`MeshInfo.prim`).
    times : numpy.ndarray, optional
        float, shape (T,): time codes, each one a time sample of the points
        (a subset of :attr:`MeshInfo.times`); default all of them.
    n_vertices : int, optional
        Expected vertex count (:attr:`MeshInfo.n_vertices`); default the count of the first
        sample read. Pass it when reading in windows, so that a count that changes between
        windows is caught.

    Returns
    -------
    numpy.ndarray
        float64, shape (T, n, 3), in the stage's coordinates (the prim's local space).

    Raises
    ------
    InputError
        A bad file, a prim that is not a mesh, or a time that is not a time sample.
    MeshError
        A sample whose vertex count differs or that holds NaN or infinite points.
    """
    file = checks.require_input_file(path)
    attr = _points_attr(_stage(file), file, prim)
    wanted = _sample_times(attr, file, prim, times)
    return _read_samples(attr, wanted, n_vertices, where=f"{file}: {prim}")


def read_window(
    path: str | os.PathLike, prim: str, start: float, end: float, *, n_vertices: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Read the samples of one mesh with ``start <= time <= end``.

    Returns
    -------
    times : numpy.ndarray
        float64, shape (T,): the time samples in the window.
    points : numpy.ndarray
        float64, shape (T, n, 3).

    Raises
    ------
    InputError
        A bad file or prim, or a window holding no sample.
    MeshError
        As :func:`read_points`.
    """
    file = checks.require_input_file(path)
    attr = _points_attr(_stage(file), file, prim)
    samples = np.asarray(attr.GetTimeSamples(), dtype=np.float64)
    wanted = samples[(samples >= start) & (samples <= end)]
    if wanted.size == 0:
        raise InputError(f"{file}: {prim}: no time sample in {start:g}..{end:g} (samples {_span(samples)})")
    return wanted, _read_samples(attr, wanted, n_vertices, where=f"{file}: {prim}")


def files_read(path: str | os.PathLike) -> list[Path]:
    """The USD file and every layer of its stage (sublayers, references, payloads), as files."""
    file = checks.require_input_file(path)
    return [file] + [Path(layer.realPath) for layer in _stage(file).GetUsedLayers() if layer.realPath]


def write_cleaned(
    source_path: str | os.PathLike,
    output_path: str | os.PathLike,
    meshes: Mapping[str, tuple[np.ndarray, np.ndarray | Iterable[np.ndarray]]],
    *,
    provenance: dict,
    sublayer_source: bool = False,
    fill_from_source: bool = False,
    frame_status: Mapping[str, dict] | None = None,
    keep: Mapping[str, tuple[float, float]] | None = None,
    flush_bytes: int | None = FLUSH_BYTES,
) -> dict[str, list[str]]:
    """Write cleaned points as a USD layer of ``over`` specs that composes over the source.

    For each mesh the layer holds new ``points`` samples at exactly the given times and a
    matching ``extent`` per sample; authored ``velocities`` are recomputed from the new
    points (units per second), authored ``normals``, ``primvars:normals`` and
    ``accelerations`` are blocked at those times. Topology, primvars and everything else are
    left to the source. Time metadata, ``upAxis``, ``metersPerUnit`` and ``defaultPrim`` are
    copied from the source; provenance goes in ``customLayerData["mocapclean"]``.

    USD holds the first and last sample of the strongest layer outside its range, so when the
    times cover only part of a mesh's samples the composed stage shows the held cleaned frames
    there, not the source's; ``fill_from_source=True`` also copies the source's samples before
    the first and after the last given time, so that the composed stage plays the source motion
    outside the cleaned range (inside it, the given samples alone, which need not be the
    source's times: a geodesic's in-betweens).

    Parameters
    ----------
    source_path : str or os.PathLike
        The USD cache the points were read from.
    output_path : str or os.PathLike
        ``.usda``, ``.usdc`` or ``.usd`` (crate). Written atomically.
    meshes : mapping of str to (times, points)
        prim path -> (times float (T,) strictly ascending, points float (T, n, 3) or an iterable
        of consecutive windows of them, float (T_k, n, 3)). Any subset of the animated meshes and
        of their samples. Windows are taken one at a time, in mesh order, so a generator of them
        never needs the whole capture in memory; the writer keeps a window only until its last
        frame's velocity is authored.
    provenance : dict
        Parameters of the run (JSON-like values), stored with the tool version and the
        source's path and sha256.
    sublayer_source : bool
        Add the source to the layer's ``subLayers`` (as a path relative to the output), so
        that the layer opens on its own with the cleaned motion. Without it a pipeline
        composes ``subLayers = [cleaned, source]``.
    fill_from_source : bool
        Also write the source's points (and its velocities and normals) at the mesh's time
        samples outside the given times' range.
    frame_status : mapping of str to dict, optional
        Per prim, the QA of its frames (e.g. ``{"not_converged": [times], "jitter_rose": [times],
        "verdict": "FAIL"}``), added to the mesh's entry of ``customLayerData["mocapclean"]``.
    keep : mapping of str to (float, float), optional
        prim path -> inclusive range of times to author (a chunk of a shot); the given frames
        outside it are context only, for the velocities at its ends. Default all.
    flush_bytes : int or None
        A crate output is saved each time this many bytes of samples have been authored since
        the last save, which bounds the samples held in memory; None saves once, at the end
        (the whole layer in memory, as a ``.usda`` output always is).

    Returns
    -------
    dict of str to list of str
        Per prim, the attributes the layer blocks (also in ``customLayerData``).

    Raises
    ------
    OutputError
        The output is an input file (the source or any layer it uses), has an extension other
        than ``.usda``/``.usdc``/``.usd``, or cannot be written. No file is left behind.
    InputError, MeshError
        A bad source, a prim that is not an animated mesh of the source, shapes that do not
        match, NaN or infinite points (also in a later window: no file is left behind).
    """
    source = checks.require_input_file(source_path)
    output = Path(output_path)
    stage = _stage(source)
    checks.refuse_overwrite(output, files_read(source))
    fmt = _write_format(output, "a cleaned USD layer")
    attrs = {prim: _points_attr(stage, source, prim) for prim in meshes}
    counts = {prim: _vertex_count(attr, source, prim) for prim, attr in attrs.items()}
    requests = checks.check_write_request(meshes, counts, path=str(source))
    source_abs = source.resolve()
    blocked = {prim: [attr.GetName() for attr in _blocked_attributes(attr.GetPrim())] for prim, attr in attrs.items()}
    n_points = sum(
        (len(attrs[prim].GetTimeSamples()) if fill_from_source else t.size) * counts[prim]
        for prim, (t, _) in requests.items()
    )
    with atomic_output(output) as tmp:
        layer = _new_layer(tmp, output, fmt, n_points)
        _copy_layer_metadata(stage, layer)
        if sublayer_source:
            layer.subLayerPaths.append(Path(os.path.relpath(source_abs, output.resolve().parent)).as_posix())
        layer.customLayerData = _provenance(provenance, source, requests, frame_status, keep, blocked)
        with _Flusher(layer, output, flush_bytes if fmt == "usdc" else None) as flusher:
            for prim, (times, frames) in requests.items():
                _author_mesh(
                    layer,
                    stage,
                    attrs[prim],
                    times,
                    frames,
                    flusher=flusher,
                    fill_from_source=fill_from_source,
                    keep=(keep or {}).get(prim),
                )
        _save(layer, output)
        del layer
    return {prim: blocked[prim] for prim in requests}


def read_cleaned_points(path: str | os.PathLike, prim: str, times: np.ndarray) -> np.ndarray:
    """Read the cleaned points of one mesh from a layer written by :func:`write_cleaned`.

    The layer is read on its own (its ``over`` specs do not compose into a mesh without the source).

    Parameters
    ----------
    path : str or os.PathLike
        The cleaned layer.
    prim : str
        The mesh.
    times : (T,) float array
        Time codes; each must be a time sample of the layer's points.

    Returns
    -------
    (T, n, 3) float64

    Raises
    ------
    InputError
        A missing or unreadable layer, a prim without cleaned points, or a time without a sample.
    """
    file = checks.require_input_file(path)
    try:
        layer = Sdf.Layer.FindOrOpen(str(file))
    except Tf.ErrorException as error:
        raise InputError(f"{file}: not a readable USD layer ({_first_line(error)})") from None
    if layer is None:
        raise InputError(f"{file}: not a readable USD layer")
    if not Sdf.Path.IsValidPathString(prim):
        raise InputError(f"{file}: {prim!r} is not a prim path")
    points_path = Sdf.Path(prim).AppendProperty(UsdGeom.Tokens.points)
    if layer.GetAttributeAtPath(points_path) is None:
        raise InputError(f"{file}: {prim}: the layer holds no cleaned points for this mesh")
    times = np.asarray(times, dtype=np.float64)

    def samples():
        for t in times:
            value = layer.QueryTimeSample(points_path, float(t))
            if value is None:
                raise InputError(f"{file}: {prim}: time {t:g}: the layer has no points sample")
            yield t, value

    return checks.stacked_points(samples(), times.size, None, where=f"{file}: {prim}")


def write_qa_layer(
    source_path: str | os.PathLike,
    output_path: str | os.PathLike,
    meshes: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    *,
    provenance: dict,
    frame_status: Mapping[str, dict] | None = None,
    flush_bytes: int | None = FLUSH_BYTES,
) -> None:
    """Write a layer of ``over`` specs adding a per-vertex QA heat map to each cleaned mesh.

    Each mesh gets time-sampled ``primvars:mocapclean:displacement`` (``float[]``) and
    ``primvars:displayColor`` (``color3f[]``), both of ``vertex`` interpolation, so that a USD
    viewer shows on the surface where and when the cleaning moved it. A crate layer is saved in
    parts, as by :func:`write_cleaned`.

    Parameters
    ----------
    source_path : str or os.PathLike
        The USD cache that was cleaned.
    output_path : str or os.PathLike
        ``.usda``, ``.usdc`` or ``.usd``; written atomically.
    meshes : mapping of str to (times, displacement, colors)
        prim -> time codes ``(T,)``, displacement magnitudes ``(T, n)`` and colours ``(T, n, 3)`` in [0, 1].
    provenance : dict
        Parameters of the run, stored in ``customLayerData["mocapclean"]`` with the source.
    frame_status : mapping of str to dict, optional
        As for :func:`write_cleaned`.
    flush_bytes : int or None
        As for :func:`write_cleaned`.

    Raises
    ------
    OutputError
        An input as output, a bad extension, or a failed write.
    InputError, MeshError
        A bad source, a prim that is not an animated mesh of it, shapes that do not match.
    """
    source = checks.require_input_file(source_path)
    output = Path(output_path)
    stage = _stage(source)
    checks.refuse_overwrite(output, files_read(source))
    fmt = _write_format(output, "a QA layer")
    counts = {prim: _vertex_count(_points_attr(stage, source, prim), source, prim) for prim in meshes}
    for prim, (times, displacement, colors) in meshes.items():
        expected = (len(times), counts[prim])
        if np.shape(displacement) != expected or np.shape(colors) != (*expected, 3):
            raise MeshError(
                f"{source}: {prim}: QA values of shapes {np.shape(displacement)} and {np.shape(colors)}, "
                f"expected {expected} and {(*expected, 3)}"
            )
    requests = {prim: (np.asarray(times, dtype=np.float64), None) for prim, (times, _, _) in meshes.items()}
    with atomic_output(output) as tmp:
        layer = _new_layer(tmp, output, fmt, sum(len(t) * counts[prim] for prim, (t, _) in requests.items()))
        _copy_layer_metadata(stage, layer)
        layer.customLayerData = _provenance(provenance, source, requests, frame_status)
        with _Flusher(layer, output, flush_bytes if fmt == "usdc" else None) as flusher:
            for prim, (times, displacement, colors) in meshes.items():
                spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(prim))
                for name, type_name, values, array in (
                    ("primvars:mocapclean:displacement", Sdf.ValueTypeNames.FloatArray, displacement, Vt.FloatArray),
                    ("primvars:displayColor", Sdf.ValueTypeNames.Color3fArray, colors, Vt.Vec3fArray),
                ):
                    attribute = Sdf.AttributeSpec(spec, name, type_name)
                    attribute.SetInfo("interpolation", UsdGeom.Tokens.vertex)
                    for t, frame in zip(times, values):
                        data = np.ascontiguousarray(frame, dtype=np.float32)
                        layer.SetTimeSample(attribute.path, float(t), array.FromNumpy(data))
                        flusher.authored(data.nbytes)
        _save(layer, output)
        del layer


def _provenance(
    provenance: dict,
    source: Path,
    requests: Mapping,
    frame_status: Mapping[str, dict] | None,
    keep: Mapping[str, tuple[float, float]] | None = None,
    blocked: Mapping[str, list] | None = None,
) -> dict:
    """The ``customLayerData`` of a written layer: tool, parameters, source, each mesh's frames, QA and
    blocked attributes."""
    status, keep = frame_status or {}, keep or {}
    dropped = {prim: {"blocked": _dictionary(names)} for prim, names in (blocked or {}).items()}
    meshes = {
        prim: {**frames_record(t, keep.get(prim)), **dropped.get(prim, {}), **_status(status.get(prim, {}))}
        for prim, (t, _) in requests.items()
    }
    return {"mocapclean": provenance_record(_dictionary(provenance), source, checks.fingerprint(source), meshes)}


def _status(status: Mapping) -> dict:
    # Lists of time codes stay double arrays when empty (a VtDictionary cannot hold an empty Python list).
    return {
        key: Vt.DoubleArray([float(t) for t in value]) if isinstance(value, (list, tuple)) else _dictionary(value)
        for key, value in status.items()
    }


def assemble_chunks(
    chunk_paths: Sequence[str | os.PathLike], output_path: str | os.PathLike, *, metadata: Mapping | None = None
) -> dict:
    """Merge chunk layers of one shot (``clean --handles``) into one cleaned layer, atomically.

    The chunks' time samples are copied into one layer (``UsdUtils.StitchLayers``); where they
    cover only part of a mesh's samples, the source's samples fill the rest (as ``clean
    --frames`` does), so the result composes over the source like ``clean``'s layer.

    Parameters
    ----------
    chunk_paths : sequence of path-like
        Chunk layers, in any order.
    output_path : path-like
        ``.usda``, ``.usdc`` or ``.usd``.
    metadata : mapping, optional
        Stored under ``customLayerData["mocapclean"]["batch"]`` (a batch's fingerprint of the
        shot, read back by :func:`layer_metadata`).

    Returns
    -------
    dict
        ``source`` (path), ``parameters`` (of the chunks, without their ranges) and ``meshes``
        (prim -> ``[first, last]`` time covered).

    Raises
    ------
    InputError
        A file that is not a chunk layer; chunks of different sources, meshes or parameters;
        chunks that leave a gap or overlap (naming both chunks and the samples).
    OutputError
        An output that is an input (a chunk or the source), or cannot be written.
    """
    from pxr import UsdUtils

    if not chunk_paths:
        raise InputError("assemble needs at least one chunk layer")
    chunks = [_chunk_record(checks.require_input_file(path)) for path in chunk_paths]
    first = chunks[0]
    for chunk in chunks[1:]:
        for key, what in (("sha256", "source"), ("parameters", "parameters"), ("prims", "meshes")):
            if chunk[key] != first[key]:
                raise InputError(
                    f"{chunk['path']}: cleaned with other {what} than {first['path']}"
                    + (f" ({_difference(chunk[key], first[key])})" if key == "parameters" else "")
                )
    source = checks.require_input_file(first["source"])
    if checks.fingerprint(source) != first["sha256"]:
        raise InputError(
            f"{first['path']}: its source {source} has changed since the chunk was cleaned (sha256 differs)"
        )
    output = Path(output_path)
    stage = _stage(source)
    checks.refuse_overwrite(
        output,
        [source, *(c["path"] for c in chunks)] + [layer.realPath for layer in stage.GetUsedLayers() if layer.realPath],
    )
    fmt = _write_format(output, "an assembled USD layer")
    covered = {
        prim: _check_cover(chunks, prim, _sample_times(_points_attr(stage, source, prim), source, prim, None))
        for prim in first["prims"]
    }
    with atomic_output(output) as tmp:
        layer = Sdf.Layer.CreateNew(str(tmp), {"format": fmt} if output.suffix.lower() == ".usd" else {})
        if layer is None:
            raise OutputError(f"{output}: cannot create a USD layer")
        layer.TransferContent(first["layer"])
        for chunk in chunks[1:]:
            UsdUtils.StitchLayers(layer, chunk["layer"])
        with Sdf.ChangeBlock():
            for prim, (times, all_covered) in covered.items():
                if not all_covered:
                    points_attr = _points_attr(stage, source, prim)
                    _fill_from_source(
                        layer, points_attr, _mesh_specs(layer, points_attr), (float(times.min()), float(times.max()))
                    )
        data = dict(first["layer"].customLayerData["mocapclean"])
        data["parameters"] = _dictionary(first["parameters"])
        data["meshes"] = {prim: frames_record(t) for prim, (t, _) in covered.items()}
        data["chunks"] = Vt.StringArray([str(c["path"].resolve()) for c in sorted(chunks, key=lambda c: c["start"])])
        if metadata is not None:
            data["batch"] = _dictionary(metadata)
        layer.customLayerData = {"mocapclean": data}
        _save(layer, output)
        del layer
    return {
        "source": str(source),
        "parameters": first["parameters"],
        "meshes": {prim: [float(t[0]), float(t[-1])] for prim, (t, _) in covered.items()},
    }


def layer_metadata(path: str | os.PathLike) -> dict | None:
    """``customLayerData["mocapclean"]`` of a layer written by mocapclean, or None (no such layer or data)."""
    try:
        layer = Sdf.Layer.FindOrOpen(str(path)) if Path(path).is_file() else None
    except Tf.ErrorException:
        return None
    data = layer.customLayerData.get("mocapclean") if layer is not None else None
    return json.loads(json.dumps(dict(data), default=list)) if data else None


def _chunk_record(path: Path) -> dict:
    """What assembling needs of a chunk layer: its layer, source, parameters and ranges."""
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
    except Tf.ErrorException as error:
        raise InputError(f"{path}: not a readable USD layer ({_first_line(error)})") from None
    data = layer.customLayerData.get("mocapclean") if layer is not None else None
    if not data or "handles" not in data.get("parameters", {}):
        raise InputError(f"{path}: not a chunk layer (written by mocapclean clean --frames A:B --handles N)")
    parameters = json.loads(json.dumps(dict(data["parameters"]), default=list))
    parameters.pop("handles")
    parameters.pop("frames")
    meshes = {prim: (float(span["first"]), float(span["last"])) for prim, span in data["meshes"].items()}
    return {
        "path": path,
        "layer": layer,
        "source": data["source"]["path"],
        "sha256": data["source"]["sha256"],
        "parameters": parameters,
        "prims": sorted(meshes),
        "meshes": meshes,
        "start": min(a for a, _ in meshes.values()),
    }


def _difference(a: dict, b: dict) -> str:
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return ", ".join(f"{k} {a.get(k)!r} vs {b.get(k)!r}" for k in keys[:3])


def _check_cover(chunks: list[dict], prim: str, samples: np.ndarray) -> tuple[np.ndarray, bool]:
    """The samples the chunks cover, and whether that is all of them; a gap or an overlap is an InputError."""
    spans = sorted(
        (
            (np.searchsorted(samples, c["meshes"][prim][0]), np.searchsorted(samples, c["meshes"][prim][1]), c)
            for c in chunks
        ),
        key=lambda item: item[0],
    )
    for (_, prev_last, prev), (next_first, _, chunk) in zip(spans, spans[1:]):
        where = (
            f"{prim}: chunks {prev['path']} ({prev['meshes'][prim][0]:g}..{prev['meshes'][prim][1]:g}) and "
            f"{chunk['path']} ({chunk['meshes'][prim][0]:g}..{chunk['meshes'][prim][1]:g})"
        )
        if next_first <= prev_last:
            raise InputError(f"{where} overlap")
        if next_first > prev_last + 1:
            raise InputError(
                f"{where} leave a gap: samples {samples[prev_last + 1]:g}..{samples[next_first - 1]:g} are in neither"
            )
    times = samples[spans[0][0] : spans[-1][1] + 1]
    return times, times.size == samples.size


def write_animation(
    path: str | os.PathLike,
    points: np.ndarray,
    face_vertex_counts: np.ndarray,
    face_vertex_indices: np.ndarray,
    *,
    fps: float | None,
    times: np.ndarray | None = None,
    provenance: dict,
    prim: str = "/World/mesh",
    source: tuple[str | os.PathLike, str] | None = None,
) -> None:
    """Write a new stage holding one animated mesh (a computed curve of shapes), atomically.

    With ``source``, a ``(USD file, prim)`` the shapes come from, the mesh keeps that prim's path,
    the stage's ``upAxis`` and ``metersPerUnit``, and the prim's primvars that do not follow the
    points (all but normals and time-varying ones: UVs, colours, ids); ``fps`` None takes the
    source's time codes per second.

    Parameters
    ----------
    path : str or os.PathLike
        ``.usda``, ``.usdc`` or ``.usd`` (crate).
    points : (T, n, 3) float array
        One sample per time; written as ``point3f`` with an ``extent`` per sample.
    face_vertex_counts, face_vertex_indices : int arrays
        The mesh's polygons (constant).
    fps : float or None
        Frames (and time codes) per second; None for the source's (24 without a source).
    times : (T,) float array, optional
        Time codes of the samples (strictly ascending); default ``1, 2, ..., T``.
    provenance : dict
        Parameters of the run, stored with the tool version in ``customLayerData["mocapclean"]``.
    prim : str
        Path of the mesh (without ``source``); its root prim becomes the default prim.
    source : (path-like, str), optional
        The USD file and mesh prim the shapes were computed from (same topology).

    Raises
    ------
    OutputError
        An extension other than ``.usda``/``.usdc``/``.usd``, or a failed write (no file is left).
    InputError, MeshError
        Bad shapes, NaN points, bad polygons or times.
    """
    output = Path(path)
    fmt = _write_format(output, "an animation")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[-1] != 3 or len(points) == 0:
        raise InputError(f"{output}: points must have shape (T >= 1, n, 3), got {points.shape}")
    if not np.isfinite(points).all():
        raise MeshError(f"{output}: NaN or infinite points")
    counts = np.asarray(face_vertex_counts, dtype=np.int64)
    indices = np.asarray(face_vertex_indices, dtype=np.int64)
    problems = checks.topology_problems(counts, indices, points.shape[1])
    if problems:
        raise MeshError(f"{output}: {problems[0]}")
    times = np.arange(1.0, len(points) + 1.0) if times is None else np.asarray(times, dtype=np.float64)
    if times.shape != (len(points),) or np.any(np.diff(times) <= 0) or not np.isfinite(times).all():
        raise InputError(f"{output}: {len(points)} strictly ascending finite times needed, got {times.shape}")
    source_prim = None
    if source is not None:
        file = checks.require_input_file(source[0])
        stage = _stage(file)
        source_prim = UsdGeom.Mesh(_points_attr(stage, file, source[1]).GetPrim())
        prim = source[1]
        fps = float(stage.GetTimeCodesPerSecond()) if fps is None else fps
    fps = DEFAULT_FPS if fps is None else fps
    if not fps > 0:
        raise InputError(f"{output}: fps must be positive, got {fps}")
    mesh_path = Sdf.Path(prim)
    with atomic_output(output) as tmp:
        layer = _new_layer(tmp, output, fmt, points.shape[0] * points.shape[1])
        layer.timeCodesPerSecond = fps
        layer.framesPerSecond = fps
        layer.startTimeCode, layer.endTimeCode = float(times[0]), float(times[-1])
        layer.pseudoRoot.SetInfo(
            UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y if source is None else UsdGeom.GetStageUpAxis(stage)
        )
        if source is not None:
            layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, UsdGeom.GetStageMetersPerUnit(stage))
        layer.defaultPrim = mesh_path.GetPrefixes()[0].name
        layer.customLayerData = {"mocapclean": {"version": __version__, "parameters": _dictionary(provenance)}}
        with Sdf.ChangeBlock():
            spec = _define_mesh(layer, mesh_path, counts, indices)
            if source_prim is not None:
                _copy_primvars(source_prim, spec)
            points_spec = Sdf.AttributeSpec(spec, UsdGeom.Tokens.points, Sdf.ValueTypeNames.Point3fArray)
            extent_spec = Sdf.AttributeSpec(spec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array)
            for t, frame in zip(times, points):
                value = Vt.Vec3fArray.FromNumpy(frame.astype(np.float32))
                layer.SetTimeSample(points_spec.path, float(t), value)
                layer.SetTimeSample(extent_spec.path, float(t), UsdGeom.PointBased.ComputeExtent(value))
        _save(layer, output)
        del layer


def _define_mesh(layer: Sdf.Layer, path: Sdf.Path, counts: np.ndarray, indices: np.ndarray) -> Sdf.PrimSpec:
    """Define a polygonal (unsubdivided) Mesh of these polygons at ``path``, under Xforms."""
    for parent in path.GetPrefixes()[:-1]:
        Sdf.CreatePrimInLayer(layer, parent).specifier = Sdf.SpecifierDef
        layer.GetPrimAtPath(parent).typeName = "Xform"
    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = "Mesh"
    for name, polygons in ((UsdGeom.Tokens.faceVertexCounts, counts), (UsdGeom.Tokens.faceVertexIndices, indices)):
        attribute = Sdf.AttributeSpec(spec, name, Sdf.ValueTypeNames.IntArray)
        attribute.default = Vt.IntArray.FromNumpy(polygons.astype(np.int32))
    Sdf.AttributeSpec(
        spec, UsdGeom.Tokens.subdivisionScheme, Sdf.ValueTypeNames.Token, variability=Sdf.VariabilityUniform
    ).default = UsdGeom.Tokens.none
    return spec


def _copy_primvars(mesh: UsdGeom.Mesh, spec: Sdf.PrimSpec) -> None:
    """Author on ``spec`` the primvars of ``mesh`` that still apply to new points of the same topology."""
    for primvar in UsdGeom.PrimvarsAPI(mesh).GetPrimvars():
        # Normals follow the points; a time-varying primvar has no value for the new times.
        if primvar.GetPrimvarName() == "normals" or primvar.ValueMightBeTimeVarying() or not primvar.HasAuthoredValue():
            continue
        for attr in (primvar.GetAttr(), primvar.GetIndicesAttr() if primvar.IsIndexed() else None):
            if attr is None:
                continue
            copied = Sdf.AttributeSpec(spec, attr.GetName(), attr.GetTypeName())
            copied.default = attr.Get()
            for key in (UsdGeom.Tokens.interpolation, UsdGeom.Tokens.elementSize):
                if attr.HasMetadata(key):
                    copied.SetInfo(key, attr.GetMetadata(key))


def _write_format(output: Path, what: str) -> str:
    """The Sdf file format ``output`` is written in; OutputError naming ``what`` for another extension."""
    fmt = _WRITE_FORMATS.get(output.suffix.lower())
    if fmt is None:
        raise OutputError(f"{output}: {what} is written as .usda, .usdc or .usd, not {output.suffix or 'no extension'}")
    return fmt


def _new_layer(tmp: Path, output: Path, fmt: str, n_points: int) -> Sdf.Layer:
    """A new layer at ``tmp`` in format ``fmt``, for about ``n_points`` point values over all samples.

    Free space is checked first against an upper estimate of the file: point values and
    velocities, as text (about 40 characters each) or crate (12 bytes each), and the rest.
    """
    require_space(tmp, 2 * (40 if fmt == "usda" else 12) * n_points + (1 << 16))
    try:
        layer = Sdf.Layer.CreateNew(str(tmp), {"format": fmt} if output.suffix.lower() == ".usd" else {})
    except Tf.ErrorException as error:
        raise OutputError(f"{output}: cannot create a USD layer ({_first_line(error)})") from None
    if layer is None:
        raise OutputError(f"{output}: cannot create a USD layer")
    return layer


def _save(layer: Sdf.Layer, output: Path) -> None:
    """Save ``layer``, or raise a one-line OutputError."""
    try:
        saved = layer.Save()
    except Tf.ErrorException as error:
        raise OutputError(f"{output}: saving the USD layer failed ({_first_line(error)})") from None
    if not saved:
        raise OutputError(f"{output}: saving the USD layer failed")


def _stage(file: Path) -> Usd.Stage:
    stat = file.stat()
    return _open_stage(str(file.resolve()), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=2)
def _open_stage(path: str, mtime_ns: int, size: int) -> Usd.Stage:
    # Keyed on mtime and size so that a rewritten file is reopened; reading windows of a long
    # .usda capture would otherwise reparse it for every window.
    if not path.lower().endswith(EXTENSIONS):
        raise InputError(f"{path}: not a USD file (expected one of {', '.join(EXTENSIONS)})")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Tf.ErrorException as error:
        raise InputError(f"{path}: not a readable USD file ({_first_line(error)})") from None
    if stage is None:
        raise InputError(f"{path}: not a readable USD file")
    return stage


def _first_line(error: Exception) -> str:
    # Tf reports "Error in 'function' at line N in file F : 'reason'", the root cause first;
    # keep that reason, on one line.
    try:
        first = str(error.args[0]) if error.args else str(error)
    except UnicodeDecodeError:
        # Tf's message quotes the bad bytes of a corrupt text layer, which Python cannot decode.
        return "bytes that are not text in a .usda layer"
    match = re.search(r" : '(.*)'\s*$", first, flags=re.DOTALL)
    return " ".join((match.group(1) if match else first).split())[:300]


def _not_cleanable_note(prim: Usd.Prim) -> str:
    if prim.IsInstanceProxy():
        root = prim.GetParent()
        while root and not root.IsInstance():
            root = root.GetParent()
        return (
            f"instanced (under instanceable prim {root.GetPath()}); an instance cannot be overridden, "
            "clean the prototype's source asset or make the prim non-instanceable"
        )
    binding = UsdSkel.BindingAPI(prim)
    if prim.HasAPI(UsdSkel.BindingAPI) or binding.GetJointIndicesPrimvar().HasAuthoredValue():
        skeleton = binding.GetInheritedSkeleton()
        animation = binding.GetInheritedAnimationSource()
        if not animation and skeleton:
            animation = UsdSkel.BindingAPI(skeleton.GetPrim()).GetInheritedAnimationSource()
        where = (
            f"skeleton {skeleton.GetPath() if skeleton else 'unbound'}, "
            f"animation {animation.GetPath() if animation else 'none'}"
        )
        return (
            f"UsdSkel-skinned ({where}): its points are the rest pose and the motion is in the SkelAnimation; "
            "bake the skinning to points to clean it"
        )
    return ""


def _mesh_info(mesh: UsdGeom.Mesh, times: np.ndarray) -> MeshInfo:
    prim = str(mesh.GetPath())
    points = mesh.GetPointsAttr()
    counts_attr, indices_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
    counts = np.asarray(counts_attr.Get(times[0]) or [], dtype=np.int32)
    indices = np.asarray(indices_attr.Get(times[0]) or [], dtype=np.int32)
    first = np.asarray(points.Get(times[0]), dtype=np.float64).reshape(-1, 3)
    n_last = len(points.Get(times[-1]))
    return checks.mesh_info(
        prim,
        counts,
        indices,
        times,
        first=first,
        n_last=n_last,
        topology_changed_at=_topology_change(counts_attr, indices_attr, counts, indices),
        topology_names="faceVertexCounts/Indices",
    )


def _topology_change(counts_attr, indices_attr, counts: np.ndarray, indices: np.ndarray) -> float | None:
    """The first time code at which faceVertexCounts or faceVertexIndices differ, or None."""
    for attr, first in ((counts_attr, counts), (indices_attr, indices)):
        change = checks.first_change(
            first, ((t, np.asarray(attr.Get(t), dtype=np.int32)) for t in attr.GetTimeSamples())
        )
        if change is not None:
            return change
    return None


def _points_attr(stage: Usd.Stage, file: Path, prim: str) -> Usd.Attribute:
    if not Sdf.Path.IsValidPathString(prim) or not Sdf.Path(prim).IsAbsolutePath():
        raise InputError(f"{file}: {prim!r} is not an absolute prim path")
    usd_prim = stage.GetPrimAtPath(prim)
    if not usd_prim:
        raise InputError(f"{file}: no prim at {prim}")
    if not usd_prim.IsA(UsdGeom.Mesh):
        raise InputError(f"{file}: {prim} is a {usd_prim.GetTypeName() or 'typeless prim'}, not a Mesh")
    note = _not_cleanable_note(usd_prim)
    if note:
        raise MeshError(f"{file}: {prim}: {note}")
    return UsdGeom.Mesh(usd_prim).GetPointsAttr()


def _vertex_count(attr: Usd.Attribute, file: Path, prim: str) -> int:
    samples = attr.GetTimeSamples()
    value = attr.Get(samples[0]) if samples else attr.Get()
    if value is None:
        raise MeshError(f"{file}: {prim}: the mesh has no points")
    return len(value)


def _sample_times(attr: Usd.Attribute, file: Path, prim: str, times: np.ndarray | None) -> np.ndarray:
    samples = np.asarray(attr.GetTimeSamples(), dtype=np.float64)
    if samples.size == 0:
        raise MeshError(f"{file}: {prim}: the points have no time samples")
    if times is None:
        return samples
    wanted = np.atleast_1d(np.asarray(times, dtype=np.float64))
    missing = ~np.isin(wanted, samples)
    if missing.any():
        raise InputError(
            f"{file}: {prim}: time {wanted[missing][0]:g} is not a time sample of the points (samples {_span(samples)})"
        )
    return wanted


def _span(samples: np.ndarray) -> str:
    return f"{samples[0]:g}..{samples[-1]:g}, {samples.size} of them" if samples.size else "none"


def _read_samples(attr: Usd.Attribute, times: np.ndarray, n_vertices: int | None, *, where: str) -> np.ndarray:
    return checks.stacked_points(((t, attr.Get(t)) for t in times), times.size, n_vertices, where=where)


def _copy_layer_metadata(stage: Usd.Stage, layer: Sdf.Layer) -> None:
    root = stage.GetRootLayer()
    layer.timeCodesPerSecond = stage.GetTimeCodesPerSecond()
    layer.framesPerSecond = stage.GetFramesPerSecond()
    if stage.HasAuthoredTimeCodeRange():
        layer.startTimeCode = stage.GetStartTimeCode()
        layer.endTimeCode = stage.GetEndTimeCode()
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.GetStageUpAxis(stage))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, UsdGeom.GetStageMetersPerUnit(stage))
    if root.defaultPrim:
        layer.defaultPrim = root.defaultPrim


def _author_mesh(
    layer: Sdf.Layer,
    stage: Usd.Stage,
    points_attr: Usd.Attribute,
    times: np.ndarray,
    frames: Iterable[np.ndarray],
    *,
    flusher: _Flusher,
    fill_from_source: bool,
    keep: tuple[float, float] | None = None,
) -> None:
    specs = _mesh_specs(layer, points_attr)
    points_spec, extent_spec, (velocity_spec, _) = specs.points, specs.extent, specs.velocity
    vec = points_spec.typeName.type.pythonClass
    dtype = _PRECISION.get(vec, np.float64)
    tcps = stage.GetTimeCodesPerSecond()
    for i, (before, frame, after) in enumerate(_with_neighbours(frames)):
        t = times[i]
        if keep is not None and not keep[0] <= t <= keep[1]:
            continue
        # Converting to the attribute's precision in numpy first is faster than in FromNumpy.
        data = np.asarray(frame, dtype=dtype)
        value = vec.FromNumpy(data)
        layer.SetTimeSample(points_spec.path, t, value)
        # The extent of the array just built, in C++: faster than a numpy min/max over the vertex
        # axis of all frames (numpy reduces an (n, 3) axis slowly).
        layer.SetTimeSample(extent_spec.path, t, UsdGeom.PointBased.ComputeExtent(value))
        authored = data.nbytes
        if velocity_spec is not None:
            velocity = _velocity(before, frame, after, times, i, tcps)
            layer.SetTimeSample(
                velocity_spec.path,
                t,
                Sdf.ValueBlock() if velocity is None else velocity_spec.typeName.type.pythonClass.FromNumpy(velocity),
            )
            authored *= 2
        for blocked_spec, _ in specs.blocked:
            layer.SetTimeSample(blocked_spec.path, t, Sdf.ValueBlock())
        flusher.authored(authored)
    if fill_from_source:
        _fill_from_source(layer, points_attr, specs, (float(times[0]), float(times[-1])), flusher)


def _with_neighbours(frames: Iterable[np.ndarray]) -> Iterator[tuple[np.ndarray | None, np.ndarray, np.ndarray | None]]:
    """Each frame with the frame before and after it (None at the ends), taking one frame ahead."""
    before = current = None
    for after in frames:
        if current is not None:
            yield before, current, after
        before, current = current, after
    if current is not None:
        yield before, current, None


class _Flusher:
    """Saves a crate layer whenever ``limit`` bytes of samples were authored since its last save.

    Authoring happens inside an ``Sdf.ChangeBlock``, closed for each save. ``limit`` None never
    saves (a text layer, or a whole layer in memory).
    """

    def __init__(self, layer: Sdf.Layer, output: Path, limit: int | None):
        self._layer, self._output, self._limit = layer, output, limit
        self._pending = 0
        self._block: Sdf.ChangeBlock | None = None

    def __enter__(self) -> _Flusher:
        self._open()
        return self

    def __exit__(self, *exc_info) -> None:
        self._close()

    def authored(self, nbytes: int) -> None:
        """Count ``nbytes`` of new samples; save the layer when the limit is reached."""
        self._pending += nbytes
        if self._limit is not None and self._pending >= self._limit:
            self._close()
            _save(self._layer, self._output)
            self._pending = 0
            self._open()

    def _open(self) -> None:
        self._block = Sdf.ChangeBlock()
        self._block.__enter__()

    def _close(self) -> None:
        if self._block is not None:
            self._block.__exit__(None, None, None)
            self._block = None


@dataclass(frozen=True)
class _MeshSpecs:
    """The attribute specs a cleaned layer authors on one mesh (with their source attributes)."""

    points: Sdf.AttributeSpec
    extent: Sdf.AttributeSpec
    velocity: tuple[Sdf.AttributeSpec | None, Usd.Attribute]
    blocked: list[tuple[Sdf.AttributeSpec, Usd.Attribute]]


def _mesh_specs(layer: Sdf.Layer, points_attr: Usd.Attribute) -> _MeshSpecs:
    prim = points_attr.GetPrim()
    spec = Sdf.CreatePrimInLayer(layer, prim.GetPath())
    velocity = prim.GetAttribute(_VELOCITY)
    return _MeshSpecs(
        points=_attribute_spec(spec, points_attr),
        extent=spec.attributes.get(UsdGeom.Tokens.extent)
        or Sdf.AttributeSpec(spec, UsdGeom.Tokens.extent, Sdf.ValueTypeNames.Float3Array),
        velocity=(_attribute_spec(spec, velocity) if velocity.HasAuthoredValue() else None, velocity),
        blocked=[(_attribute_spec(spec, attr), attr) for attr in _blocked_attributes(prim)],
    )


def _fill_from_source(
    layer: Sdf.Layer,
    points_attr: Usd.Attribute,
    specs: _MeshSpecs,
    skip: tuple[float, float],
    flusher: _Flusher | None = None,
) -> None:
    """Copy the source's points, extent, velocities and blocked attributes at its samples outside
    ``skip`` (inclusive)."""
    velocity_spec, velocity = specs.velocity
    copied = (
        [(specs.points, points_attr)]
        + ([(velocity_spec, velocity)] if velocity_spec is not None else [])
        + specs.blocked
    )
    for t in points_attr.GetTimeSamples():
        if skip[0] <= t <= skip[1]:
            continue
        source_points = points_attr.Get(t)
        layer.SetTimeSample(specs.extent.path, t, UsdGeom.PointBased.ComputeExtent(source_points))
        for attr_spec, attr in copied:
            value = source_points if attr is points_attr else attr.Get(t)
            layer.SetTimeSample(attr_spec.path, t, Sdf.ValueBlock() if value is None else value)
        if flusher is not None:
            # About: every copied attribute counted at the points' size.
            flusher.authored(len(source_points) * 12 * len(copied))


def _blocked_attributes(prim: Usd.Prim) -> list[Usd.Attribute]:
    """The authored attributes of ``prim`` that follow its points and are blocked where they change."""
    return [attr for attr in (prim.GetAttribute(name) for name in _BLOCKED) if attr.HasAuthoredValue()]


def _attribute_spec(spec: Sdf.PrimSpec, attr: Usd.Attribute) -> Sdf.AttributeSpec:
    # The source's value type, so that point3f stays point3f (and a point3d cache keeps doubles);
    # an assembled layer already has the chunks' specs.
    return spec.attributes.get(attr.GetName()) or Sdf.AttributeSpec(spec, attr.GetName(), attr.GetTypeName())


def _velocity(
    before: np.ndarray | None, frame: np.ndarray, after: np.ndarray | None, times: np.ndarray, i: int, tcps: float
) -> np.ndarray | None:
    """Velocity at sample ``i``, ``frame`` between ``before`` and ``after``, in units per second (as numpy.gradient)."""
    if times.size < 2:
        return None
    if before is None:
        return (after - frame) * (tcps / (times[1] - times[0]))
    if after is None:
        return (frame - before) * (tcps / (times[i] - times[i - 1]))
    back, ahead = times[i] - times[i - 1], times[i + 1] - times[i]
    derivative = (back**2 * after + (ahead**2 - back**2) * frame - ahead**2 * before) / (back * ahead * (back + ahead))
    return derivative * tcps


def _dictionary(value):
    """``value`` as a VtDictionary tree: dicts, strings, numbers, bools and typed Vt arrays.

    Lists become typed arrays (a VtDictionary cannot hold a Python list); anything else
    (None, mixed lists, objects) is stored as its JSON text.
    """
    if isinstance(value, Mapping):
        return {str(key): _dictionary(item) for key, item in value.items()}
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, os.PathLike):
        value = os.fspath(value)
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        items = value.tolist() if isinstance(value, np.ndarray) else list(value)
        kinds = {type(item) for item in items}
        for kind, array in ((bool, Vt.BoolArray), (int, Vt.Int64Array), (str, Vt.StringArray)):
            if items and kinds == {kind}:
                return array(items)
        if items and kinds <= {int, float}:
            return Vt.DoubleArray(items)
    return json.dumps(value, default=str)
