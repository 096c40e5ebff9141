"""What a batch does, engine-neutral: prepare each asset, clean each shot's chunks, assemble each shot.

The plan holds paths, frame ranges and parameters only (it pickles small and reads as command
lines), and the fingerprints that ``--resume`` compares: an asset's is of its captures' bytes,
prim, preparation parameters and clean config; a shot's of its input's bytes, meshes, parameters, chunking,
its asset's fingerprint and the tool version.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from mocapclean import __version__, chunks
from mocapclean.batch.manifest import Asset, Manifest, Shot

__all__ = ["AssetPlan", "ChunkPlan", "ShotPlan", "plan_asset", "plan_shot"]


@dataclasses.dataclass(frozen=True)
class AssetPlan:
    """An asset to prepare, and its fingerprint."""

    asset: Asset
    fingerprint: str


@dataclasses.dataclass(frozen=True)
class ChunkPlan:
    """One Clean task: ``clean INPUT --frames FIRST:LAST --handles BEFORE:AFTER -o OUTPUT``.

    Attributes
    ----------
    index : int
    frames : tuple of float
        First and last time code kept.
    handles : tuple of int
        Context samples before and after (clipped to the shot's range).
    output : pathlib.Path
        The chunk layer; its report is ``output`` with ``.report.json``.
    """

    index: int
    frames: tuple[float, float]
    handles: tuple[int, int]
    output: Path

    @property
    def frames_option(self) -> str:
        """``--frames`` as given on the command line (exact time codes)."""
        return f"{self.frames[0]!r}:{self.frames[1]!r}"

    @property
    def handles_option(self) -> str:
        """``--handles`` as given on the command line."""
        return f"{self.handles[0]}:{self.handles[1]}"


@dataclasses.dataclass(frozen=True)
class ShotPlan:
    """A shot's chunks, the number of samples it keeps (``n_frames``), and its fingerprint."""

    shot: Shot
    chunks: tuple[ChunkPlan, ...]
    n_frames: int
    fingerprint: str


def plan_asset(asset: Asset) -> AssetPlan:
    """Fingerprint an asset from its captures (read once each) and preparation parameters.

    Raises
    ------
    InputError
        A missing or unreadable capture.
    """
    from mocapclean.io import checks

    prepare = asset.prepare
    record = {
        "version": __version__,
        "captures": [checks.fingerprint(checks.require_input_file(c)) for c in prepare.inputs],
        "prim": prepare.prim,
        "ghost_vertices": prepare.ghost_vertices,
        "basis_size": prepare.basis_size,
        "energy": prepare.energy,
        # The clean config its noise model is derived for, as resolved (a changed file changes it).
        "config": prepare.clean_config().to_dict(),
    }
    return AssetPlan(asset, _digest(record))


def plan_shot(manifest: Manifest, shot: Shot, asset: AssetPlan | None) -> ShotPlan:
    """Cut a shot into chunks of ``manifest.chunk_frames`` samples with their handles.

    The chunks partition the samples of the shot's frame range (those of its first mesh); each
    reads ``manifest.handles`` (default :func:`mocapclean.chunks.reach`) samples of context on
    both sides, clipped to the range, so that assembled they equal the shot cleaned whole.

    Raises
    ------
    InputError
        An unreadable input, a missing or uncleanable mesh, a range with fewer than 3 samples.
    """
    from mocapclean import io
    from mocapclean.errors import InputError
    from mocapclean.io import checks

    info = io.read_info(shot.input)
    meshes = [info.mesh(prim) for prim in shot.prims] if shot.prims else list(info.cleanable_meshes())
    for mesh in meshes:
        if not mesh.cleanable:
            raise InputError(f"{shot.input}: {mesh.prim}: cannot be cleaned: {mesh.problems[0]}")
    times = meshes[0].times
    start, end = shot.config.frames or (None, None)
    inside = [i for i, t in enumerate(times) if (start is None or t >= start) and (end is None or t <= end)]
    if len(inside) < 3:
        raise InputError(
            f"{shot.input}: {meshes[0].prim}: frames {start}:{end} select {len(inside)} samples; cleaning "
            "needs at least 3"
        )
    limit = (inside[0], inside[-1] + 1)
    handles = manifest.handles if manifest.handles is not None else chunks.reach(shot.config)
    plans = []
    for index, (a, b) in enumerate(chunks.plan_chunks(times.size, manifest.chunk_frames, limit=limit)):
        first, last = float(times[a]), float(times[b - 1])
        output = manifest.chunk_dir(shot) / f"{index:04d}_{first:g}-{last:g}.usdc"
        plans.append(ChunkPlan(index, (first, last), (min(handles, a - limit[0]), min(handles, limit[1] - b)), output))
    record = {
        "version": __version__,
        "input": checks.fingerprint(shot.input),
        "prims": list(shot.prims),
        "solver": shot.solver,
        "parameters": shot.config.to_dict(),
        "chunk_frames": manifest.chunk_frames,
        "handles": handles,
        "asset": None if asset is None else asset.fingerprint,
    }
    return ShotPlan(shot, tuple(plans), limit[1] - limit[0], _digest(record))


def _digest(record: dict) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()
