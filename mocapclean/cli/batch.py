"""``mocapclean batch``: clean the shots of a manifest in chunks on Dask distributed.

A local cluster of ``--workers`` processes by default, or the scheduler at ``--scheduler``.
Progress is one line per event on stderr (a shot's chunks, a shot done or failed); the summary
JSON goes where the manifest says. Exit codes: 0 all shots done (or skipped), 1 a shot failed,
3 all done but some with QA warnings.
"""

from __future__ import annotations

import os
from pathlib import Path

import click

from mocapclean.cli.options import manifest_argument, quiet_option

__all__ = ["command", "run"]


@click.command(name="batch")
@manifest_argument
@click.option(
    "--scheduler", metavar="ADDRESS", help="A running Dask scheduler (e.g. tcp://host:8786); default a local cluster."
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    metavar="N",
    help="Worker processes of the local cluster (default: the CPU count).",
)
@click.option("--resume", is_flag=True, help="Skip shots whose outputs exist with matching fingerprints.")
@quiet_option
def command(manifest_path, scheduler, workers, resume, quiet) -> None:
    """Clean every shot of the batch MANIFEST (TOML) in chunks on Dask; write a layer and report per shot."""
    if scheduler is not None and workers is not None:
        raise click.UsageError(
            "--workers sizes the local cluster; with --scheduler the cluster's own workers run the batch"
        )
    run(
        manifest_path,
        scheduler=scheduler,
        workers=workers,
        resume=resume,
        log=(lambda line: None) if quiet else (lambda line: click.echo(f"batch: {line}", err=True)),
    )


def run(
    manifest_path: Path, *, scheduler: str | None = None, workers: int | None = None, resume: bool = False, log=print
) -> dict:
    """Load the manifest, connect to (or start) a cluster, run the batch; return the summary.

    Raises
    ------
    ConfigError
        An invalid manifest.
    MissingExtraError
        distributed is not installed.
    MocapCleanError
        After the summary is written, when a shot failed (exit 1).
    QualityWarning
        After the summary is written, when shots were written with QA warnings (exit 3).
    """
    from mocapclean.batch.manifest import load_manifest
    from mocapclean.errors import MissingExtraError, MocapCleanError, QualityWarning

    manifest = load_manifest(manifest_path)
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise MissingExtraError("mocapclean batch", "dask", "distributed") from None
    from mocapclean.batch.dask import run_batch

    if scheduler is not None:
        with Client(scheduler) as client:
            summary = run_batch(manifest, client, resume=resume, log=log)
    else:
        # One thread per process: the flow's numpy already uses the cores it is given.
        # A free port for the dashboard: the default one may be another user's.
        with (
            LocalCluster(
                n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True, dashboard_address=":0"
            ) as cluster,
            Client(cluster) as client,
        ):
            log(f"local cluster of {len(cluster.workers)} workers, dashboard {client.dashboard_link}")
            summary = run_batch(manifest, client, resume=resume, log=log)
    failed = [f"{name}: {entry['error']}" for name, entry in summary["shots"].items() if entry["status"] == "failed"]
    if failed:
        raise MocapCleanError(
            f"{len(failed)} of {len(summary['shots'])} shots failed (summary {manifest.summary}): " + "; ".join(failed)
        )
    warned = [name for name, entry in summary["shots"].items() if entry["status"] == "warning"]
    if warned:
        raise QualityWarning(f"shots written with QA warnings (see their reports): {', '.join(warned)}")
    return summary
