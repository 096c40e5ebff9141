"""Run a mocapclean batch on a Dask cluster started elsewhere (HPC queue, Kubernetes, SSH hosts).

``mocapclean batch MANIFEST --scheduler ADDRESS`` covers a scheduler reachable at an address;
this script also takes a scheduler file, the way ``dask scheduler --scheduler-file`` and
dask-jobqueue clusters publish theirs, and shows the whole pipeline in a few lines of library
calls (:mod:`mocapclean.batch`)::

    dask scheduler --scheduler-file /shared/sched.json &
    dask worker --scheduler-file /shared/sched.json --nworkers 4 --nthreads 1 &   # on every host
    python pipelines/dask_batch.py sample_configs/batch_manifest.toml --scheduler-file /shared/sched.json

Workers need mocapclean installed (``pip install 'mocapclean[dask]'``) and the manifest's paths
on shared storage. Exit code 1 when a shot failed, as ``mocapclean batch``.
"""

from __future__ import annotations

import argparse
import sys

from distributed import Client

from mocapclean.batch.dask import run_batch
from mocapclean.batch.manifest import load_manifest
from mocapclean.errors import MocapCleanError


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("manifest")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--scheduler", help="scheduler address, e.g. tcp://host:8786")
    where.add_argument("--scheduler-file", help="scheduler file written by the cluster")
    parser.add_argument("--resume", action="store_true", help="skip shots already done with matching fingerprints")
    args = parser.parse_args()
    try:
        manifest = load_manifest(args.manifest)
        with Client(args.scheduler, scheduler_file=args.scheduler_file) as client:
            summary = run_batch(manifest, client, resume=args.resume, log=lambda line: print(line, file=sys.stderr))
    except MocapCleanError as error:
        print(f"dask_batch: error: {error}", file=sys.stderr)
        return error.exit_code
    failed = [name for name, shot in summary["shots"].items() if shot["status"] == "failed"]
    print(
        f"{len(summary['shots']) - len(failed)} of {len(summary['shots'])} shots done; summary {manifest.summary}",
        file=sys.stderr,
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
