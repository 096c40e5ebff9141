"""Frames per second of a ``mocapclean batch`` with 1 and 2 Dask workers, and the scaling ratio.

A manifest of ``--shots`` shots of ``--frames`` frames each of one asset (the paper's 452-vertex
bending block, bent back and forth with capture-like noise), ``--chunk`` samples per Clean task,
the reduced solver on a ``--ghost``-vertex ghost mesh. Each run starts its own LocalCluster
(startup not counted) and writes into its own work directory; frames per second are the shots'
frames over the batch's wall time (asset preparation included, once per run).

    .venv/bin/python bench/bench_batch.py [--shots 3] [--frames 64] [--chunk 32] [--ghost 200]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)

# isort: split
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from conftest import make_usd_cache
from shapes import bent_mesh_sequence, box_mesh


def write_inputs(directory: pathlib.Path, shots: int, frames: int, chunk: int, ghost: int) -> None:
    V, F = box_mesh()
    rng = np.random.default_rng(0)
    for k in range(shots):
        points, _ = bent_mesh_sequence(V, F, frames, max_angle=np.pi / 4 * (1 + 0.1 * k))
        make_usd_cache(directory, points + 0.002 * rng.standard_normal(points.shape), F, name=f"shot{k}.usdc")
    text = f"""
[batch]
chunk_frames = {chunk}
[defaults]
parameters = {{ solver_tol = 1e-5 }}
[assets.block]
captures = ["shot0.usdc"]
prim = "/World/mesh"
ghost_vertices = {ghost}
""" + "".join(
        f'\n[[shots]]\ninput = "shot{k}.usdc"\nasset = "block"\noutput = "out/shot{k}.usdc"\n' for k in range(shots)
    )
    for workers in (1, 2):
        (directory / f"batch_{workers}.toml").write_text(
            text.replace("[batch]", f'[batch]\nwork = "work{workers}"').replace(
                'output = "out/', f'output = "out{workers}/'
            )
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shots", type=int, default=3)
    parser.add_argument("--frames", type=int, default=64)
    parser.add_argument("--chunk", type=int, default=32)
    parser.add_argument("--ghost", type=int, default=200)
    args = parser.parse_args()
    from distributed import Client, LocalCluster

    from mocapclean.batch.dask import run_batch
    from mocapclean.batch.manifest import load_manifest

    with tempfile.TemporaryDirectory() as tmp:
        directory = pathlib.Path(tmp)
        write_inputs(directory, args.shots, args.frames, args.chunk, args.ghost)
        print(
            f"{args.shots} shots x {args.frames} frames of 452 vertices, chunks of {args.chunk}, ghost {args.ghost}, "
            f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}"
        )
        rates = {}
        for workers in (1, 2):
            manifest = load_manifest(directory / f"batch_{workers}.toml")
            with (
                LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0"
                ) as cluster,
                Client(cluster) as client,
            ):
                summary = run_batch(manifest, client, log=lambda line: None)
            failed = [name for name, shot in summary["shots"].items() if shot["status"] not in ("ok", "warning")]
            if failed:
                sys.exit(f"shots failed: {failed}: {summary['shots']}")
            rates[workers] = summary["frames_per_second"]
            print(
                f"{workers} worker{'s' if workers > 1 else ''}: {summary['frames_cleaned']} frames in "
                f"{summary['seconds']:.1f} s, "
                f"{rates[workers]:.2f} frames/s"
            )
        print(f"scaling 2 / 1 workers: {rates[2] / rates[1]:.2f}x (load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
