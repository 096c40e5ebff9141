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

    clock = time.perf_counter()
    assets, asset_plans = {}, {}
    for name, asset in manifest.assets.items():
        try:
            asset_plans[name] = plan_asset(asset)
        except MocapCleanError as error:
            assets[name] = {"status": "failed", "error": str(error)}
    submitted = _Submitted(client, asset_plans, resume=resume)
    shots = {
        shot.name: _submit_shot(manifest, shot, submitted, assets, resume=resume, log=log) for shot in manifest.shots
    }
    # Every asset of the manifest is prepared, whether a shot of this batch uses it or not.
    for name in asset_plans:
        submitted.asset(name)
    for future in as_completed(list(submitted.futures)):
        kind, name = submitted.futures[future]
        error = future.exception() if future.status == "error" else None
        if kind == "asset":
            assets[name] = (
                {"status": "failed", "error": str(error)}
                if error
                else {"status": "prepared" if future.result()["prepared"] else "kept"}
            )
            log(f"asset {name}: {assets[name]['status']}" + (f": {error}" if error else ""))
        elif kind == "chunk":
            _chunk_done(shots[name], name, future, error, log=log)
        else:
            _shot_done(shots[name], name, future, error, log=log)
    for entry in shots.values():
        entry.pop("started", None)
    summary = _summary(manifest, client, assets, shots, seconds=time.perf_counter() - clock)
    records.make_parent(manifest.summary)
    records.write_json(manifest.summary, summary)
    return summary


class _Submitted:
    """The futures of one batch run, each with what it computes: ``("asset" | "chunk" | "shot", name)``.

    ``asset_plans`` are the assets that could be planned (name -> :class:`~mocapclean.batch.plan.AssetPlan`).
    """

    def __init__(self, client, asset_plans: dict, *, resume: bool):
        self._client, self.asset_plans, self._resume = client, asset_plans, resume
        # Keys of this run only: a cluster that still holds a finished result under a key would hand
        # it back instead of running the task (a batch of the same inputs into another directory).
        self._run = uuid.uuid4().hex[:12]
        self._assets: dict = {}
        self.futures: dict = {}

    def asset(self, name: str):
        """The future preparing asset ``name``, submitted on first use."""
        if name not in self._assets:
            key = f"prepare-{name}-{self._run}"
            self._assets[name] = self._client.submit(tasks.prepare_asset, self.asset_plans[name], self._resume, key=key)
            self.futures[self._assets[name]] = ("asset", name)
        return self._assets[name]

    def shot(self, plan, asset_future) -> None:
        """Submit a shot's chunks and the assembly that depends on them."""
        name = plan.shot.name
        chunk_futures = []
        for chunk in plan.chunks:
            key = f"clean-{name}-{chunk.index}-{self._run}"
            future = self._client.submit(tasks.clean_chunk, plan, chunk, asset_future, key=key)
            self.futures[future] = ("chunk", name)
            chunk_futures.append(future)
        assembled = self._client.submit(tasks.assemble_shot, plan, chunk_futures, key=f"assemble-{name}-{self._run}")
        self.futures[assembled] = ("shot", name)


def _submit_shot(manifest: Manifest, shot, submitted: _Submitted, assets: dict, *, resume: bool, log) -> dict:
    """Plan a shot and submit its tasks; return its summary entry (``failed``, ``skipped`` or ``running``)."""
    entry = {
        "status": "pending",
        "output": str(shot.output),
        "report": str(shot.report),
        "input": str(shot.input),
        "asset": shot.asset,
    }
    if shot.asset is not None and shot.asset not in submitted.asset_plans:
        entry.update(status="failed", error=f"asset {shot.asset}: {assets[shot.asset]['error']}")
        return entry
    asset_plan = submitted.asset_plans.get(shot.asset)
    try:
        plan = plan_shot(manifest, shot, asset_plan)
    except MocapCleanError as error:
        entry.update(status="failed", error=str(error))
        return entry
    entry.update(fingerprint=plan.fingerprint, frames=plan.n_frames, chunks=len(plan.chunks))
    if resume and tasks.shot_done(plan):
        entry["status"] = "skipped"
        return entry
    submitted.shot(plan, None if asset_plan is None else submitted.asset(shot.asset))
    entry.update(status="running", started=time.perf_counter(), done_chunks=0, asset_loads=[])
    log(f"{shot.name}: {len(plan.chunks)} chunks, {plan.n_frames} frames")
    return entry


def _chunk_done(entry: dict, name: str, future, error, *, log) -> None:
    """Count a shot's finished chunk and the asset load it reports (a failed chunk fails its assembly)."""
    if error is not None:
        return
    result = future.result()
    entry["done_chunks"] += 1
    if entry["asset"] is not None:
        entry["asset_loads"].append({"pid": result["pid"], "cached": result["asset_cached"]})
    log(f"{name}: chunk {entry['done_chunks']}/{entry['chunks']} done")


def _shot_done(entry: dict, name: str, future, error, *, log) -> None:
    """Record a shot's assembly: ``ok``, ``warning`` or ``failed``, and its seconds."""
    seconds = time.perf_counter() - entry.pop("started")
    if error is not None:
        entry.update(status="failed", error=_one_line(error), seconds=seconds)
        log(f"{name}: failed: {entry['error']}")
        return
    result = future.result()
    entry.update(status="warning" if result["warning"] else "ok", seconds=seconds)
    if result["warning"]:
        entry["warning"] = result["warning"]
    log(f"{name}: {entry['status']} in {seconds:.1f}s -> {entry['output']}")


def _summary(manifest: Manifest, client, assets: dict, shots: dict, *, seconds: float) -> dict:
    """The batch's summary document (see :func:`run_batch`)."""
    cleaned = sum(e.get("frames", 0) for e in shots.values() if e["status"] in ("ok", "warning"))
    return {
        "tool_version": __version__,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "manifest": str(manifest.path),
        "workers": len(client.scheduler_info()["workers"]),
        "assets": assets,
        "shots": shots,
        "frames_cleaned": cleaned,
        "seconds": seconds,
        "frames_per_second": cleaned / seconds if seconds > 0 else None,
    }


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return text if isinstance(error, MocapCleanError) else f"{type(error).__name__}: {text}"
