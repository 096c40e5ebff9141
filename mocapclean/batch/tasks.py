"""The tasks of a batch, as a worker runs them: each takes paths and frame ranges, writes its files atomically.

They are the commands ``prepare``, ``clean --handles`` and ``assemble`` called as functions, so a
task does what its farm command line does. They return small records (paths, warnings, the
worker's process id), never arrays. A :class:`~mocapclean.errors.QualityWarning` (outputs
written, QA thresholds exceeded) is returned as a warning; any other error propagates and fails
the task (and the shot).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from mocapclean.batch.plan import AssetPlan, ChunkPlan, ShotPlan
from mocapclean.errors import MocapCleanError, QualityWarning

__all__ = ["assemble_shot", "asset_done", "clean_chunk", "prepare_asset", "shot_done"]


def prepare_asset(plan: AssetPlan, resume: bool = False) -> dict:
    """``mocapclean prepare`` of one asset, and a record of its fingerprint next to the file.

    With ``resume``, an asset file whose record matches the fingerprint is kept. The command
    runs in a child process: pymeshlab (the ghost mesh) corrupts the heap of a process that
    called it outside the main thread, which is where Dask runs tasks (the process aborts at exit).

    Raises
    ------
    MocapCleanError
        The command failed: its one-line error.

    Returns
    -------
    dict
        ``name``, ``path`` (the asset file), ``prepared`` (False when kept).
    """
    from mocapclean.io import records

    asset = plan.asset
    if resume and asset_done(plan):
        return {"name": asset.name, "path": str(asset.output), "prepared": False}
    records.make_parent(asset.output)
    child = subprocess.run(
        [sys.executable, "-c", "from mocapclean.cli import main; main()", *asset.prepare_args()],
        capture_output=True,
        text=True,
    )
    if child.returncode != 0:
        lines = child.stderr.strip().splitlines() or [f"exit code {child.returncode}"]
        raise MocapCleanError(f"asset {asset.name}: {lines[-1].removeprefix('mocapclean: error: ')}")
    records.write_json(_asset_record(asset.output), {"fingerprint": plan.fingerprint, "sha256": _sha256(asset.output)})
    return {"name": asset.name, "path": str(asset.output), "prepared": True}


def asset_done(plan: AssetPlan) -> bool:
    """Whether the asset file exists, unchanged since it was prepared with this fingerprint."""
    from mocapclean.io import records

    record = records.read_json(_asset_record(plan.asset.output))
    return (
        isinstance(record, dict)
        and record.get("fingerprint") == plan.fingerprint
        and plan.asset.output.is_file()
        and record.get("sha256") == _sha256(plan.asset.output)
    )


def clean_chunk(plan: ShotPlan, chunk: ChunkPlan, prepared: dict | None) -> dict:
    """``mocapclean clean INPUT --frames A:B --handles H -o CHUNK`` of one chunk of a shot.

    ``prepared`` is the record of the shot's asset (:func:`prepare_asset`), None without one. The
    asset file is read once per worker process (:func:`mocapclean.io.records.cached_bytes`).

    Returns
    -------
    dict
        ``output``, ``warning`` (or None), ``pid`` and ``asset_cached`` (whether this process had
        read the asset before).
    """
    from mocapclean.cli.clean import CleanCommand, run
    from mocapclean.config import CleanConfig
    from mocapclean.io import records

    shot = plan.shot
    asset_path = None if prepared is None else prepared["path"]
    config = CleanConfig(**{**shot.config.to_dict(), "frames": chunk.frames, "jobs": 1})
    job = CleanCommand(
        input=shot.input,
        output=chunk.output,
        config=config,
        prims=shot.prims,
        solver=shot.solver,
        asset=None if asset_path is None else Path(asset_path),
        quiet=True,
        handles=chunk.handles,
        command_line=_command_line(plan, chunk, asset_path),
    )
    buffer, cached = records.cached_bytes(asset_path) if asset_path is not None else (None, False)
    records.make_parent(chunk.output)
    warning = None
    try:
        run(job, asset_file=buffer)
    except QualityWarning as error:
        warning = str(error)
    return {"output": str(chunk.output), "warning": warning, "pid": os.getpid(), "asset_cached": cached}


def assemble_shot(plan: ShotPlan, chunk_results: list[dict]) -> dict:
    """``mocapclean assemble CHUNK... -o OUTPUT`` of a shot, with its fingerprint in the layer.

    Returns
    -------
    dict
        ``output``, ``report``, ``warning`` (or None; a chunk's QA warning counts too).
    """
    from mocapclean.cli.assemble import run
    from mocapclean.io import records

    shot = plan.shot
    records.make_parent(shot.output)
    warnings = [r["warning"] for r in chunk_results if r["warning"]]
    try:
        run(
            tuple(c.output for c in plan.chunks),
            shot.output,
            shot.report,
            command_line=["mocapclean", "assemble", *(str(c.output) for c in plan.chunks), "-o", str(shot.output)],
            metadata={"shot": shot.name, "fingerprint": plan.fingerprint},
        )
    except QualityWarning as error:
        warnings.append(str(error))
    return {"output": str(shot.output), "report": str(shot.report), "warning": warnings[-1] if warnings else None}


def shot_done(plan: ShotPlan) -> bool:
    """Whether the shot's layer and report exist and the layer was assembled with this fingerprint."""
    from mocapclean import io

    data = io.layer_metadata(plan.shot.output) if plan.shot.output.is_file() else None
    return bool(data) and data.get("batch", {}).get("fingerprint") == plan.fingerprint and plan.shot.report.is_file()


def _command_line(plan: ShotPlan, chunk: ChunkPlan, asset_path: str | None) -> list[str]:
    """The command this task runs, for its report."""
    shot = plan.shot
    prims = [arg for prim in shot.prims for arg in ("--prim", prim)]
    asset = [] if asset_path is None else ["--asset", asset_path]
    return [
        "mocapclean",
        "clean",
        str(shot.input),
        *prims,
        "--frames",
        chunk.frames_option,
        "--handles",
        chunk.handles_option,
        "--solver",
        shot.solver,
        *asset,
        "-o",
        str(chunk.output),
    ]


def _asset_record(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _sha256(path: Path) -> str:
    from mocapclean.io import checks

    return checks.fingerprint(path)
