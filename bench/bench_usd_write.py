"""Time writing a cleaned USD layer (Sdf, one ChangeBlock) against a naive Usd per-sample baseline.

The full write is ``--frames`` x ``--vertices`` (default 10,000 x 40,000: 4.8 GB of point3f).
The naive baseline -- ``UsdAttribute.Set`` per time sample on a stage, with the extent computed
by ``UsdGeom.PointBased.ComputeExtent`` per sample -- is measured in the same run on the first
``--baseline-frames`` frames, next to the fast path on the same frames, and extrapolated
linearly to the full length (both scale linearly in the number of samples). A second, more
naive baseline builds each sample from Python ``Gf.Vec3f`` values per vertex (on
``--python-frames`` frames).

    .venv/bin/python bench/bench_usd_write.py [--frames 10000] [--vertices 40000] [--format usdc]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from mocapclean.io import write_cleaned


def make_source(directory: Path, n_vertices: int) -> Path:
    """A two-sample source mesh: ``write_cleaned`` reads only its metadata and vertex count."""
    stage = Usd.Stage.CreateNew(str(directory / "source.usdc"))
    stage.SetTimeCodesPerSecond(24)
    mesh = UsdGeom.Mesh.Define(stage, "/World/body")
    n_tri = n_vertices - 2
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(n_tri, 3, dtype=np.int32)))
    corners = np.arange(n_tri, dtype=np.int32)[:, None] + np.arange(3, dtype=np.int32)
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(corners.reshape(-1)))
    for t in (0.0, 1.0):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.zeros((n_vertices, 3), dtype=np.float32)), t)
    stage.Save()
    return directory / "source.usdc"


def motion(n_frames: int, n_vertices: int) -> np.ndarray:
    """float32 (T, n, 3) points, filled frame by frame to keep the peak memory at one copy."""
    rng = np.random.default_rng(0)
    rest = rng.standard_normal((n_vertices, 3)).astype(np.float32)
    points = np.empty((n_frames, n_vertices, 3), dtype=np.float32)
    for t in range(n_frames):
        np.add(rest, np.float32(0.01 * t), out=points[t])
    return points


def naive(path: Path, points: np.ndarray, times: np.ndarray) -> float:
    start = time.perf_counter()
    stage = Usd.Stage.CreateNew(str(path))
    over = stage.OverridePrim("/World/body")
    attr = over.CreateAttribute("points", Sdf.ValueTypeNames.Point3fArray)
    extent = over.CreateAttribute("extent", Sdf.ValueTypeNames.Float3Array)
    for t, frame in zip(times, points):
        value = Vt.Vec3fArray.FromNumpy(frame)
        attr.Set(value, t)
        extent.Set(UsdGeom.PointBased.ComputeExtent(value), t)
    stage.Save()
    return time.perf_counter() - start


def per_vertex_python(path: Path, points: np.ndarray, times: np.ndarray) -> float:
    start = time.perf_counter()
    stage = Usd.Stage.CreateNew(str(path))
    attr = stage.OverridePrim("/World/body").CreateAttribute("points", Sdf.ValueTypeNames.Point3fArray)
    for t, frame in zip(times, points):
        attr.Set(Vt.Vec3fArray([Gf.Vec3f(*vertex) for vertex in frame.tolist()]), t)
    stage.Save()
    return time.perf_counter() - start


def fast(source: Path, path: Path, points: np.ndarray, times: np.ndarray) -> float:
    start = time.perf_counter()
    write_cleaned(source, path, {"/World/body": (times, points)}, provenance={"bench": True})
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--vertices", type=int, default=40_000)
    parser.add_argument("--baseline-frames", type=int, default=500)
    parser.add_argument("--python-frames", type=int, default=10)
    parser.add_argument("--format", choices=("usdc", "usda"), default="usdc")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_usd_write.") as directory:
        directory = Path(directory)
        source = make_source(directory, args.vertices)
        points = motion(args.frames, args.vertices)
        times = np.arange(args.frames, dtype=np.float64)
        k = min(args.baseline_frames, args.frames)
        naive_k = naive(directory / f"naive.{args.format}", points[:k], times[:k])
        fast_k = fast(source, directory / f"fast_sub.{args.format}", points[:k], times[:k])
        j = min(args.python_frames, args.frames)
        python_j = per_vertex_python(directory / f"python.{args.format}", points[:j], times[:j])
        (directory / f"python.{args.format}").unlink()
        (directory / f"naive.{args.format}").unlink()
        (directory / f"fast_sub.{args.format}").unlink()
        out = directory / f"cleaned.{args.format}"
        fast_full = fast(source, out, points, times)
        size = out.stat().st_size
    naive_full = naive_k * args.frames / k
    print(
        f"write_cleaned, {args.frames} frames x {args.vertices} vertices ({args.format}, {size / 1e9:.2f} GB): "
        f"{fast_full:.2f} s"
    )
    print(
        f"on the first {k} frames: write_cleaned {fast_k:.3f} s, naive Usd Set per sample {naive_k:.3f} s, ratio "
        f"{naive_k / fast_k:.2f}x"
    )
    print(f"naive extrapolated to {args.frames} frames: {naive_full:.1f} s, ratio {naive_full / fast_full:.2f}x")
    python_full = python_j * args.frames / j
    print(
        f"per-vertex Python Gf.Vec3f baseline ({j} frames, extrapolated): {python_full:.1f} s, ratio "
        f"{python_full / fast_full:.1f}x"
    )


if __name__ == "__main__":
    main()
