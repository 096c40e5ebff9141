"""Time of the full-resolution QA metrics of a whole capture (:func:`mocapclean.clean.curve_metrics`).

    .venv/bin/python bench/bench_qa_metrics.py [--frames 175] [--repeat 3] [--reference] [--clean] [--synthetic]

The capture is the real Vlasic samba (175 frames, 9,971 vertices) from ``../shared/data/raw`` when
present (and not ``--synthetic``), else a synthetic one of the same size (a 100 x 100 quad grid of
10,201 vertices with a travelling wave and noise, 175 frames). ``clean`` measures every frame twice, the input and the
output; here the output is the input smoothed by a [1, 2, 1] / 4 filter in time (its cost does not
depend on the values). Printed, each the best of ``--repeat`` runs in this process, CPU and wall
seconds:

- the QA of the whole capture: :func:`curve_metrics` of all frames, input and output;
- the baseline, one full-order energy and gradient evaluation of every segment
  (``targets_gradient(x_i+1, rest_targets(x_i))``: about one flow step at full order), and the
  ratio of one QA pass to it;
- ``--reference``: the implementation the one-pass QA replaced (kept as the oracle in
  ``tests/test_qa_metrics.py``), input and output, and its ratio to the new one;
- ``--clean``: ``qa_s`` of ``clean_curve`` with ``sample_configs/mocap_denoise.toml`` (QA as
  ``clean`` runs it, window by window, with displacement and frame diagonals), wall seconds; with
  ``--reference`` also the same clean with the replaced implementation.

The load average is printed before and after: on a shared machine the ratios (measured in the
same run) are what compares across runs.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numpy as np

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)
from mocapclean.clean import curve_metrics
from mocapclean.energy import MeshTopology, rest_targets, targets_gradient

REPO = pathlib.Path(__file__).resolve().parents[1]
SAMBA = REPO.parent / "shared" / "data" / "raw" / "vlasic2008_samba"


def capture(n_frames: int, cells: int = 100):
    """A quad grid of ``(cells + 1)^2`` vertices with a travelling wave and noise."""
    i, j = np.meshgrid(np.arange(cells + 1), np.arange(cells + 1), indexing="ij")
    rest = np.stack([i.ravel(), np.zeros(i.size), j.ravel()], axis=1) / cells
    corner = (np.arange(cells)[:, None] * (cells + 1) + np.arange(cells)[None, :]).ravel()
    quads = np.stack([corner, corner + 1, corner + cells + 2, corner + cells + 1], axis=1)
    phase = np.arange(n_frames)[:, None] * 0.2 + rest[None, :, 0] * 6.0
    frames = np.repeat(rest[None], n_frames, axis=0)
    frames[:, :, 1] += 0.05 * np.sin(phase)
    frames += 1e-3 * np.random.default_rng(0).standard_normal(frames.shape)
    counts = np.full(len(quads), 4)
    return frames, MeshTopology.from_polygons(counts, quads.ravel(), len(rest))


def load(n_frames: int, synthetic: bool = False):
    """The samba capture's first ``n_frames`` frames, or the synthetic capture; and its name."""
    paths = [] if synthetic else sorted(SAMBA.glob("*.obj*"))[:n_frames]
    if paths:
        from mocapclean.io.mesh_files import read_obj_sequence

        points, faces = read_obj_sequence(paths)
        return points, MeshTopology.from_triangles(faces, points.shape[1]), "Vlasic samba"
    points, topology = capture(n_frames)
    return points, topology, "synthetic grid" + ("" if synthetic else f" (no samba under {SAMBA})")


def best_of(repeat, call):
    """Least CPU and wall seconds of ``repeat`` calls."""
    cpu, wall = [], []
    for _ in range(repeat):
        c, w = time.process_time(), time.perf_counter()
        call()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - w)
    return min(cpu), min(wall)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=175)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--reference", action="store_true", help="also the replaced implementation (slow)")
    parser.add_argument("--clean", action="store_true", help="also qa_s of a whole clean_curve (slow)")
    parser.add_argument(
        "--synthetic", action="store_true", help="the synthetic capture even where the samba is present"
    )
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}", flush=True)
    points, topology, name = load(args.frames, args.synthetic)
    T = len(points)
    output = points.copy()
    output[1:-1] = 0.25 * points[:-2] + 0.5 * points[1:-1] + 0.25 * points[2:]
    elements = topology.elements
    print(
        f"{name}: {T} frames, {topology.n_vertices} vertices, {len(elements.edges)} edges, "
        f"{len(elements.faces)} triangles, {len(elements.hinges)} hinges",
        flush=True,
    )

    def qa(metrics, frames):
        return metrics(frames, topology, first=0, stop=len(frames), n_frames=len(frames))

    qa(curve_metrics, points[:3])  # the per-mesh precomputation, once (clean reuses it for every window)
    baseline = best_of(
        args.repeat,
        lambda: targets_gradient(points[1:], elements, rest_targets(points[:-1], elements), with_energy=True),
    )
    one = best_of(args.repeat, lambda: qa(curve_metrics, points))
    both = best_of(args.repeat, lambda: (qa(curve_metrics, points), qa(curve_metrics, output)))
    print(
        f"baseline, one full-order energy + gradient of all {T - 1} segments: {baseline[0]:.2f} s CPU "
        f"({baseline[1]:.2f} s wall)"
    )
    print(
        f"QA, curve_metrics of all frames: input {one[0]:.2f} s CPU ({one[1]:.2f} s wall) = "
        f"{one[0] / baseline[0]:.2f} x baseline; "
        f"input + output {both[0]:.2f} s CPU ({both[1]:.2f} s wall)",
        flush=True,
    )
    if args.reference:
        sys.path.insert(0, str(REPO / "tests"))
        from test_qa_metrics import reference_curve_metrics

        old = best_of(args.repeat, lambda: (qa(reference_curve_metrics, points), qa(reference_curve_metrics, output)))
        print(
            f"replaced implementation, input + output: {old[0]:.2f} s CPU ({old[1]:.2f} s wall) = "
            f"{old[0] / both[0]:.2f} x the one-pass QA, {old[0] / baseline[0] / 2:.2f} x baseline per pass",
            flush=True,
        )
    if args.clean:
        import mocapclean.clean as clean
        from mocapclean.config import CleanConfig, load_config

        config = CleanConfig(**load_config(REPO / "sample_configs" / "mocap_denoise.toml"))
        # With --reference, the same clean with the replaced QA (clean_frames calls it by its module name).
        versions = [("one-pass QA", clean.curve_metrics)] + (
            [("replaced QA", reference_curve_metrics)] if args.reference else []
        )
        for label, metrics in versions:
            new, clean.curve_metrics = clean.curve_metrics, metrics
            try:
                start = time.perf_counter()
                result = clean.clean_curve(points, topology, config, qa="all")
            finally:
                clean.curve_metrics = new
            timings = ", ".join(f"{key} {value:.2f}" for key, value in result.timings.items())
            print(
                f"clean_curve (mocap_denoise.toml, {result.n_windows} window(s)), {label}: "
                f"qa_s {result.timings['qa_s']:.2f} s "
                f"wall of {time.perf_counter() - start:.1f} s ({timings})",
                flush=True,
            )
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
