"""Assembling chunk layers: copying their samples (``mocapclean assemble``) against value clips.

Writes a source of ``--frames`` x ``--vertices`` points and ``--chunks`` chunk layers of it, then,
each in a fresh process (so that its peak RSS is its own):

- ``copy``: ``mocapclean.io.assemble_chunks`` (``UsdUtils.StitchLayers``, one self-contained layer);
- ``clips``: a layer whose mesh takes its points and extent from the chunks as USD value clips
  (nothing copied; the chunks must stay next to it);

and, for both, reading every frame's points back through a stage of the layer over the source.
Prints seconds and peak RSS (MiB) of each, after assembling and after reading back.

    .venv/bin/python bench/bench_assemble.py [--frames 400] [--vertices 20000] [--chunks 8]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PRIM = "/World/body"


def make_inputs(directory: Path, n_frames: int, n_vertices: int, n_chunks: int) -> tuple[Path, list[Path]]:
    from pxr import Usd, UsdGeom, Vt

    from mocapclean.io import write_cleaned

    stage = Usd.Stage.CreateNew(str(directory / "source.usdc"))
    stage.SetTimeCodesPerSecond(24)
    mesh = UsdGeom.Mesh.Define(stage, PRIM)
    n_tri = n_vertices - 2
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(n_tri, 3, dtype=np.int32)))
    corners = np.arange(n_tri, dtype=np.int32)[:, None] + np.arange(3, dtype=np.int32)
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(corners.reshape(-1)))
    rest = np.random.default_rng(0).standard_normal((n_vertices, 3)).astype(np.float32)
    times = np.arange(1.0, n_frames + 1.0)
    for t in times:
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(rest + np.float32(0.01 * t)), t)
    stage.Save()
    source = directory / "source.usdc"
    chunks = []
    for k, part in enumerate(np.array_split(times, n_chunks)):
        points = rest[None] + np.float32(0.02) * part[:, None, None].astype(np.float32)
        chunk = directory / f"chunk_{k}.usdc"
        write_cleaned(
            source,
            chunk,
            {PRIM: (part, points)},
            provenance={"frames": [part[0], part[-1]], "handles": [0, 0], "steps": 8},
        )
        chunks.append(chunk)
    return source, chunks


def assemble_copy(chunks: list[Path], output: Path) -> None:
    from mocapclean.io import assemble_chunks

    assemble_chunks(chunks, output)


def assemble_clips(chunks: list[Path], output: Path) -> None:
    from pxr import Sdf, Usd

    layer = Sdf.Layer.CreateNew(str(output))
    stage = Usd.Stage.Open(layer)
    clips = Usd.ClipsAPI(stage.OverridePrim(PRIM))
    spans = []
    for chunk in chunks:
        times = Sdf.Layer.FindOrOpen(str(chunk)).ListTimeSamplesForPath(f"{PRIM}.points")
        spans.append((times[0], times[-1]))
    clips.SetClipAssetPaths([chunk.name for chunk in chunks])
    clips.SetClipPrimPath(PRIM)
    clips.SetClipActive([(first, k) for k, (first, _) in enumerate(spans)])
    clips.SetClipTimes([pair for first, last in spans for pair in ((first, first), (last, last))])
    layer.Save()


def read_back(layer: Path, source: Path) -> float:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    stage.GetRootLayer().subLayerPaths = [str(layer), str(source)]
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(PRIM)).GetPointsAttr()
    total = 0.0
    source_stage = Usd.Stage.Open(str(source))
    for t in source_stage.GetPrimAtPath(PRIM).GetAttribute("points").GetTimeSamples():
        total += float(np.asarray(attr.Get(t), dtype=np.float64).sum())
    return total


def child(mode: str, directory: Path) -> None:
    chunks = sorted(directory.glob("chunk_*.usdc"), key=lambda p: int(p.stem.split("_")[1]))
    output = directory / f"{mode}.usdc"
    clock = time.perf_counter()
    (assemble_copy if mode == "copy" else assemble_clips)(chunks, output)
    write_s = time.perf_counter() - clock
    assemble_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    clock = time.perf_counter()
    checksum = read_back(output, directory / "source.usdc")
    read_s = time.perf_counter() - clock
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {
                "mode": mode,
                "assemble_s": write_s,
                "read_s": read_s,
                "assemble_rss_mib": assemble_rss,
                "peak_rss_mib": rss,
                "layer_mib": output.stat().st_size / 2**20,
                "checksum": checksum,
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--vertices", type=int, default=20000)
    parser.add_argument("--chunks", type=int, default=8)
    parser.add_argument("--child", choices=["copy", "clips"], help=argparse.SUPPRESS)
    parser.add_argument("--dir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.dir)
        return
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        make_inputs(directory, args.frames, args.vertices, args.chunks)
        size = sum(p.stat().st_size for p in directory.glob("chunk_*.usdc")) / 2**20
        print(
            f"{args.frames} frames x {args.vertices} vertices in {args.chunks} chunks ({size:.0f} MiB of chunk layers)"
        )
        checksums = []
        for mode in ("copy", "clips"):
            run = subprocess.run(
                [sys.executable, __file__, "--child", mode, "--dir", str(directory)], capture_output=True, text=True
            )
            if run.returncode:
                sys.exit(run.stderr)
            result = json.loads(run.stdout)
            checksums.append(result["checksum"])
            print(
                f"{mode:5s}: assemble {result['assemble_s']:.2f} s, read every frame composed {result['read_s']:.2f} "
                f"s, peak RSS {result['assemble_rss_mib']:.0f} MiB assembling, {result['peak_rss_mib']:.0f} MiB after "
                f"reading, layer {result['layer_mib']:.1f} MiB"
            )
        # Both must play the same points, or the comparison means nothing.
        assert checksums[0] == checksums[1], checksums


if __name__ == "__main__":
    main()
