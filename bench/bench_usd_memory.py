"""Peak memory and frames per second of writing a cleaned USD layer: whole layer against saved in parts.

Synthetic captures (a flat grid of ``--vertices`` vertices with a small travelling wave, 24 fps,
crate) are generated first; then each measurement runs in a fresh process, which prints its own
peak RSS (``ru_maxrss``) and wall time:

- ``whole``: ``io.write_cleaned(..., flush_bytes=None)`` of ``--frames`` frames of float32 points
  generated in the process as one array: the layer keeps every sample until its one save (the
  writer before issue 18, item 11);
- ``array``: the same array saved in parts of the first ``--flush-mib`` (the saved samples leave
  memory): what ``clean`` does with its output array;
- ``stream``: the same frames as a generator of ``--window``-frame windows, made as they are taken,
  so no copy of the capture exists (once per ``--flush-mib``); its time leaves out making the frames;
- ``clean``: ``mocapclean clean --solver full-order --steps 0`` end to end on ``--clean-frames`` frames
  (read, rigid channel, QA metrics, write; the flow's compute stays out, the QA metrics' do not,
  which is why it runs on fewer frames).

The write measurements' sources hold only the mesh (two samples; no velocities, so the writer
authors points and extents). Every write's points are read back at three frames and compared.
Defaults are the issue's 10,000 frames x 40,000 vertices (4.47 GiB of float32 points per copy);
results are in docs/benchmarks.md.

    .venv/bin/python bench/bench_usd_memory.py [--frames 10000] [--vertices 40000] [--clean-frames 100]
        [--window 240] [--flush-mib 256 ...]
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

PRIM = "/World/mesh"


def grid(n_vertices: int):
    """A square grid of about ``n_vertices`` vertices in the xz plane: rest points and triangles."""
    side = max(2, int(round(np.sqrt(n_vertices))))
    i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    rest = np.stack([i.ravel(), np.zeros(i.size), j.ravel()], axis=1).astype(np.float32) / (side - 1)
    corner = ((np.arange(side - 1)[:, None] * side) + np.arange(side - 1)[None, :]).ravel()
    quad = np.stack([corner, corner + 1, corner + side + 1, corner + side], axis=1)
    return rest, np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])


def frame(rest: np.ndarray, t: int) -> np.ndarray:
    """Frame ``t`` of the motion: a wave of 1 % of the grid's size in y."""
    out = rest.copy()
    out[:, 1] = 0.01 * np.sin(0.2 * t + 6.0 * rest[:, 0])
    return out


def generate(path: Path, n_frames: int, n_vertices: int) -> None:
    """Write the synthetic capture as a crate file (in its own process: the layer holds every sample)."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    rest, faces = grid(n_vertices)
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(n_frames)
    UsdGeom.Xform.Define(stage, "/World")
    mesh = UsdGeom.Mesh.Define(stage, PRIM)
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
    layer = stage.GetRootLayer()
    spec = layer.GetAttributeAtPath(mesh.GetPointsAttr().GetPath())
    if spec is None:
        spec = Sdf.AttributeSpec(layer.GetPrimAtPath(PRIM), "points", Sdf.ValueTypeNames.Point3fArray)
    with Sdf.ChangeBlock():
        for t in range(n_frames):
            layer.SetTimeSample(spec.path, float(t + 1), Vt.Vec3fArray.FromNumpy(frame(rest, t)))
    layer.Save()


def checksum(output: Path, n_frames: int) -> float:
    """Sum of the written points at the first, middle and last frame."""
    from mocapclean.io.usd import read_cleaned_points

    times = np.array([1.0, float(n_frames // 2 + 1), float(n_frames)])
    return float(read_cleaned_points(output, PRIM, times).sum())


def measure(
    kind: str, source: Path, output: Path, n_frames: int, n_vertices: int, window: int, flush_bytes: int | None
) -> dict:
    """Run one measurement in this process: its wall time, the process's peak RSS (bytes) and a checksum."""
    from mocapclean.io import write_cleaned

    start = time.perf_counter()
    base, _ = grid(n_vertices)
    times = np.arange(1.0, n_frames + 1)
    if kind in ("whole", "array"):
        points = np.empty((n_frames, len(base), 3), dtype=np.float32)
        for t in range(n_frames):
            points[t] = frame(base, t)
        generated = time.perf_counter()
        write_cleaned(
            source,
            output,
            {PRIM: (times, points)},
            provenance={"bench": True},
            flush_bytes=None if kind == "whole" else flush_bytes,
        )
        seconds = time.perf_counter() - generated
    elif kind == "stream":
        making = [0.0]

        def windows():
            for a in range(0, n_frames, window):
                clock = time.perf_counter()
                part = np.empty((min(window, n_frames - a), len(base), 3), dtype=np.float32)
                for k in range(len(part)):
                    part[k] = frame(base, a + k)
                making[0] += time.perf_counter() - clock
                yield part

        write_cleaned(source, output, {PRIM: (times, windows())}, provenance={"bench": True}, flush_bytes=flush_bytes)
        seconds = time.perf_counter() - start - making[0]
    else:
        from mocapclean.cli import cli

        cli.main(
            ["clean", str(source), "-o", str(output), "--solver", "full-order", "--steps", "0", "--quiet"],
            standalone_mode=False,
        )
        seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"seconds": seconds, "peak_rss": peak, "checksum": checksum(output, n_frames) if kind != "clean" else None}


def _in_child(*args: str) -> dict:
    run = subprocess.run([sys.executable, __file__, *args], check=True, capture_output=True, text=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    from mocapclean.config import DEFAULT_WINDOW
    from mocapclean.io.usd import FLUSH_BYTES

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--vertices", type=int, default=40_000)
    parser.add_argument("--clean-frames", type=int, default=100)
    parser.add_argument(
        "--window", type=int, default=DEFAULT_WINDOW, help="frames per window of the stream (clean's default window)"
    )
    parser.add_argument(
        "--flush-mib",
        type=float,
        nargs="+",
        default=[FLUSH_BYTES / 2**20],
        help="flush_bytes of the array and stream writes, in MiB (the stream is run for each)",
    )
    parser.add_argument(
        "--kinds",
        nargs="+",
        choices=("whole", "array", "stream", "clean"),
        default=["whole", "array", "stream", "clean"],
    )
    parser.add_argument("--child", choices=("generate", "whole", "array", "stream", "clean"), help=argparse.SUPPRESS)
    parser.add_argument("--source", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--output", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--flush-bytes", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child == "generate":
        generate(args.source, args.frames, args.vertices)
        print("{}")
        return
    if args.child:
        print(
            json.dumps(
                measure(args.child, args.source, args.output, args.frames, args.vertices, args.window, args.flush_bytes)
            )
        )
        return
    n = len(grid(args.vertices)[0])
    runs = [
        (kind, budget)
        for kind in args.kinds
        for budget in (args.flush_mib if kind == "stream" else args.flush_mib[:1] if kind == "array" else [None])
    ]
    sums = {}
    with tempfile.TemporaryDirectory(prefix="bench_usd_memory.") as directory:
        for kind, budget in runs:
            frames = args.clean_frames if kind == "clean" else args.frames
            source, output = Path(directory) / "source.usdc", Path(directory) / f"{kind}.usdc"
            _in_child(
                "--child",
                "generate",
                "--source",
                str(source),
                "--frames",
                str(2 if kind != "clean" else frames),
                "--vertices",
                str(args.vertices),
            )
            flush = [] if budget is None else ["--flush-bytes", str(int(budget * 2**20))]
            result = _in_child(
                "--child",
                kind,
                "--source",
                str(source),
                "--output",
                str(output),
                "--frames",
                str(frames),
                "--vertices",
                str(args.vertices),
                "--window",
                str(args.window),
                *flush,
            )
            if result["checksum"] is not None:
                sums[kind, budget] = result["checksum"]
            label = kind + ("" if budget is None else f" (flush {budget:g} MiB)")
            print(
                f"{label:24s} {frames} frames x {n} vertices (float32 points {frames * n * 12 / 2**30:.3f} GiB): "
                f"peak RSS {result['peak_rss'] / 2**30:.3f} GiB, {frames / result['seconds']:.1f} frames/s "
                f"({result['seconds']:.1f} s), file {output.stat().st_size / 2**30:.3f} GiB",
                flush=True,
            )
            source.unlink()
            output.unlink()
    if len(set(sums.values())) > 1:
        raise SystemExit(f"the writes' points differ: {sums}")


if __name__ == "__main__":
    main()
