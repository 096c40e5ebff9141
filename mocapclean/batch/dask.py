"""A batch on Dask distributed: the plan's tasks as futures, progress per shot, a summary.

Each asset is prepared by one task; each chunk of a shot is a task depending on its asset's;
each shot's assembly depends on its chunks. Dask retries a task whose worker died (a killed
process, a lost machine); an error raised by a task fails its shot (and, for an asset, the shots
that use it), and the other shots go on. Nothing here is a scheduler of its own.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from datetime import UTC, datetime

from mocapclean import __version__
from mocapclean.batch import tasks
from mocapclean.batch.manifest import Manifest
from mocapclean.batch.plan import plan_asset, plan_shot
from mocapclean.errors import MocapCleanError

__all__ = ["run_batch"]


def run_batch(manifest: Manifest, client, *, resume: bool = False, log: Callable[[str], None] = print) -> dict:
    """Run a manifest's batch on a ``distributed.Client`` and write its summary (JSON, atomically).

    Parameters
    ----------
    manifest : Manifest
    client : distributed.Client
    resume : bool
        Skip shots whose layer and report exist with a matching fingerprint, and assets
        likewise.
    log : callable
        Takes one progress line.

    Returns
    -------
    dict
        The summary: per shot its status (``ok``, ``warning``, ``failed``, ``skipped``), output,
        report, error or warning, chunks, seconds and which worker processes read the asset
        file (``asset_loads``: pid and whether it was cached); per asset whether it was prepared; the
        frames cleaned, wall seconds and frames per second.
    """
    from distributed import as_completed

    from mocapclean.io import records

    # Keys of this run only: a cluster that still holds a finished result under a key would hand
    # it back instead of running the task (a batch of the same inputs into another directory).
    run = uuid.uuid4().hex[:12]
    clock = time.perf_counter()
    shots, assets, futures = {}, {}, {}
    asset_plans, asset_futures = {}, {}

    def prepare(name):
        if name not in asset_futures:
            plan = asset_plans[name]
            asset_futures[name] = client.submit(tasks.prepare_asset, plan, resume, key=f"prepare-{name}-{run}")
            futures[asset_futures[name]] = ("asset", name)
        return asset_futures[name]

    for name, asset in manifest.assets.items():
        try:
            asset_plans[name] = plan_asset(asset)
        except MocapCleanError as error:
            assets[name] = {"status": "failed", "error": str(error)}
    for shot in manifest.shots:
        entry = shots[shot.name] = {
            "status": "pending",
            "output": str(shot.output),
            "report": str(shot.report),
            "input": str(shot.input),
            "asset": shot.asset,
        }
        if shot.asset is not None and shot.asset not in asset_plans:
            entry.update(status="failed", error=f"asset {shot.asset}: {assets[shot.asset]['error']}")
            continue
        asset_plan = asset_plans.get(shot.asset)
        try:
            plan = plan_shot(manifest, shot, asset_plan)
        except MocapCleanError as error:
            entry.update(status="failed", error=str(error))
            continue
        entry.update(fingerprint=plan.fingerprint, frames=plan.n_frames, chunks=len(plan.chunks))
        if resume and tasks.shot_done(plan):
            entry["status"] = "skipped"
            continue
        asset_future = None if asset_plan is None else prepare(shot.asset)
        chunk_futures = []
        for chunk in plan.chunks:
            future = client.submit(
                tasks.clean_chunk, plan, chunk, asset_future, key=f"clean-{shot.name}-{chunk.index}-{run}"
            )
            futures[future] = ("chunk", shot.name)
            chunk_futures.append(future)
        assembled = client.submit(tasks.assemble_shot, plan, chunk_futures, key=f"assemble-{shot.name}-{run}")
        futures[assembled] = ("shot", shot.name)
        entry.update(status="running", started=time.perf_counter(), done_chunks=0, asset_loads=[])
        log(f"{shot.name}: {len(plan.chunks)} chunks, {plan.n_frames} frames")
    # Every asset of the manifest is prepared, whether a shot of this batch uses it or not.
    for name in asset_plans:
        prepare(name)

    for future in as_completed(list(futures)):
        kind, name = futures[future]
        error = future.exception() if future.status == "error" else None
        if kind == "asset":
            assets[name] = (
                {"status": "failed", "error": str(error)}
                if error
                else {"status": "prepared" if future.result()["prepared"] else "kept"}
            )
            log(f"asset {name}: {assets[name]['status']}" + (f": {error}" if error else ""))
            continue
        entry = shots[name]
        if kind == "chunk":
            if error is None:
                result = future.result()
                entry["done_chunks"] += 1
                if entry["asset"] is not None:
                    entry["asset_loads"].append({"pid": result["pid"], "cached": result["asset_cached"]})
                log(f"{name}: chunk {entry['done_chunks']}/{entry['chunks']} done")
            continue
        seconds = time.perf_counter() - entry.pop("started")
        if error is not None:
            entry.update(status="failed", error=_one_line(error), seconds=seconds)
            log(f"{name}: failed: {entry['error']}")
        else:
            result = future.result()
            entry.update(status="warning" if result["warning"] else "ok", seconds=seconds)
            if result["warning"]:
                entry["warning"] = result["warning"]
            log(f"{name}: {entry['status']} in {seconds:.1f}s -> {entry['output']}")
    for entry in shots.values():
        entry.pop("started", None)
    wall = time.perf_counter() - clock
    cleaned = sum(e.get("frames", 0) for e in shots.values() if e["status"] in ("ok", "warning"))
    summary = {
        "tool_version": __version__,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "manifest": str(manifest.path),
        "workers": len(client.scheduler_info()["workers"]),
        "assets": assets,
        "shots": shots,
        "frames_cleaned": cleaned,
        "seconds": wall,
        "frames_per_second": cleaned / wall if wall > 0 else None,
    }
    records.make_parent(manifest.summary)
    records.write_json(manifest.summary, summary)
    return summary


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return text if isinstance(error, MocapCleanError) else f"{type(error).__name__}: {text}"
