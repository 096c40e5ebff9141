"""Mesh-cache I/O: one adapter per format, chosen by extension, with the same functions.

``.usd .usda .usdc .usdz`` -> :mod:`mocapclean.io.usd`; ``.abc`` -> :mod:`mocapclean.io.alembic`
(imported on first use, so alembic3d is needed only for Alembic files). Only this package
touches cache files.

Functions
---------
read_info(path) -> CacheInfo
read_points(path, prim, times=None, *, n_vertices=None) -> ndarray float64 (T, n, 3)
read_window(path, prim, start, end, *, n_vertices=None) -> (times (T,), points (T, n, 3))
files_read(path) -> [Path]: the file and every file composed into it (USD layers)
check_cleaned_output(source_path, output_path)
read_cleaned_points(source_path, output_path, prim, times) -> ndarray float64 (T, n, 3)
write_cleaned(source_path, output_path, meshes, *, provenance, sublayer_source=False, ...) -> {prim: [dropped]}
    (meshes: prim -> (times, points (T, n, 3) or an iterable of windows (T_k, n, 3)), taken one window at a time)
write_qa_layer(source_path, output_path, meshes, *, provenance, frame_status=None)   (USD)
write_heatmap(path, channels, metadata)   (OpenEXR, :mod:`mocapclean.io.exr`)
assemble_chunks(chunk_paths, output_path, *, metadata=None) -> dict  (USD chunk layers of ``clean --handles``)
layer_metadata(path) -> dict or None  (what mocapclean stored in a USD layer)

What the adapters share is in one place each: :mod:`mocapclean.io.checks` (the checks of files,
topology, points and write requests), :mod:`mocapclean.io.provenance` (what every written file
records), :mod:`mocapclean.io.atomic` (atomic outputs). :mod:`mocapclean.io.records` holds a
batch's JSON records and per-process asset cache.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from types import ModuleType

from mocapclean.errors import InputError, MissingExtraError, OutputError
from mocapclean.io.atomic import atomic_output
from mocapclean.io.exr import write_heatmap
from mocapclean.io.types import CacheInfo, MeshInfo

__all__ = [
    "CacheInfo",
    "MeshInfo",
    "adapter_for",
    "assemble_chunks",
    "atomic_output",
    "check_cleaned_output",
    "files_read",
    "layer_metadata",
    "read_info",
    "read_points",
    "read_window",
    "read_cleaned_points",
    "write_cleaned",
    "write_heatmap",
    "write_qa_layer",
]

_USD = (".usd", ".usda", ".usdc", ".usdz")
_ALEMBIC = (".abc",)
#: The extensions a cleaned output of each family is written as (a .usdz package is read-only here).
_WRITTEN = {_USD: (".usda", ".usdc", ".usd"), _ALEMBIC: _ALEMBIC}


def adapter_for(path: str | os.PathLike) -> ModuleType:
    """The adapter module for ``path``, chosen by its extension.

    Raises
    ------
    InputError
        An extension that is neither USD nor Alembic.
    MissingExtraError
        An ``.abc`` file when alembic3d is not installed.
    """
    if _family(path) is _USD:
        return importlib.import_module("mocapclean.io.usd")
    try:
        importlib.import_module("alembic3d")
    except ImportError:
        raise MissingExtraError("reading and writing Alembic caches", "alembic", "alembic3d") from None
    return importlib.import_module("mocapclean.io.alembic")


def _family(path: str | os.PathLike) -> tuple[str, ...]:
    """The extensions of ``path``'s format (``_USD`` or ``_ALEMBIC``); InputError for another file."""
    suffix = Path(path).suffix.lower()
    for family in (_USD, _ALEMBIC):
        if suffix in family:
            return family
    raise InputError(f"{path}: not a USD or Alembic file (expected {', '.join(_USD + _ALEMBIC)})")


def read_info(path: str | os.PathLike) -> CacheInfo:
    """Describe a cache: time metadata and animated meshes (see the adapters' ``read_info``)."""
    return adapter_for(path).read_info(path)


def read_points(path: str | os.PathLike, prim: str, times=None, *, n_vertices: int | None = None):
    """Points of ``prim`` at ``times`` (default all samples), float64 (T, n, 3); see the adapters."""
    return adapter_for(path).read_points(path, prim, times, n_vertices=n_vertices)


def read_window(path: str | os.PathLike, prim: str, start: float, end: float, *, n_vertices: int | None = None):
    """Time samples of ``prim`` in ``start..end`` and their points; see the adapters."""
    return adapter_for(path).read_window(path, prim, start, end, n_vertices=n_vertices)


def files_read(path: str | os.PathLike) -> list[Path]:
    """Every file that reading ``path`` opens: the file and, for USD, each layer of its stage.

    Sublayers, references and payloads are all layers of the stage; a file of another kind
    (a mesh file) is read alone. An output must be none of them.
    """
    suffix = Path(path).suffix.lower()
    if suffix in _USD or suffix in _ALEMBIC:
        return adapter_for(path).files_read(path)
    return [Path(path)]


def check_cleaned_output(source_path: str | os.PathLike, output_path: str | os.PathLike) -> None:
    """Raise :class:`OutputError` when ``output_path`` has no extension of the source's format.

    A USD layer composes only over USD, and is written as ``.usda``, ``.usdc`` or ``.usd``;
    an Alembic source gives an ``.abc``. Checked before anything is computed.
    """
    family = _family(source_path)
    if Path(output_path).suffix.lower() not in _WRITTEN[family]:
        raise OutputError(
            f"{output_path}: the cleaned output of {source_path} must be one of {', '.join(_WRITTEN[family])}"
        )


def write_cleaned(
    source_path, output_path, meshes, *, provenance: dict, sublayer_source: bool = False, **options
) -> dict[str, list[str]]:
    """Write cleaned points in the source's format, atomically; return per prim what the output drops.

    The output's format must match the source's (:func:`check_cleaned_output`);
    ``options`` go to the adapter (USD: ``fill_from_source``, ``keep``, ``flush_bytes``). Each
    mesh's points are an array or an iterable of consecutive windows of frames, taken one
    window at a time, so the caller need not hold the capture. What is dropped follows the old
    points: a USD layer blocks their normals and accelerations, an Alembic copy leaves out
    normals and velocities.

    Raises
    ------
    OutputError
        An output extension of another format than the source's.
    """
    adapter = adapter_for(source_path)
    check_cleaned_output(source_path, output_path)
    return adapter.write_cleaned(
        source_path, output_path, meshes, provenance=provenance, sublayer_source=sublayer_source, **options
    )


def read_cleaned_points(source_path, output_path, prim: str, times):
    """The cleaned points of ``prim`` at ``times`` from the output written for ``source_path``.

    A USD output is an ``over`` layer, read on its own (:func:`mocapclean.io.usd.read_cleaned_points`);
    an Alembic output is a whole archive, read like any cache. Returns float64 ``(T, n, 3)``.
    """
    if Path(source_path).suffix.lower() in _USD:
        return adapter_for(output_path).read_cleaned_points(output_path, prim, times)
    return adapter_for(output_path).read_points(output_path, prim, times)


def write_qa_layer(source_path, output_path, meshes, *, provenance: dict, frame_status=None) -> None:
    """Write the QA heat-map layer of a USD source; see :func:`mocapclean.io.usd.write_qa_layer`.

    Raises
    ------
    OutputError
        A source that is not USD (an over layer composes only over USD).
    """
    if Path(source_path).suffix.lower() not in _USD:
        raise OutputError(f"{output_path}: a QA layer composes over a USD source only, not {source_path}")
    adapter_for(source_path).write_qa_layer(
        source_path, output_path, meshes, provenance=provenance, frame_status=frame_status
    )


def assemble_chunks(chunk_paths, output_path, *, metadata=None) -> dict:
    """Merge the chunk layers of a shot into one cleaned layer; see :func:`mocapclean.io.usd.assemble_chunks`."""
    return importlib.import_module("mocapclean.io.usd").assemble_chunks(chunk_paths, output_path, metadata=metadata)


def layer_metadata(path) -> dict | None:
    """What mocapclean stored in a USD layer; see :func:`mocapclean.io.usd.layer_metadata`."""
    return importlib.import_module("mocapclean.io.usd").layer_metadata(path)
