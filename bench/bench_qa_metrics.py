"""Time of the full-resolution QA metrics of a whole capture (:func:`mocapclean.clean.curve_metrics`).

Run ``./dev bench bench/bench_qa_metrics.py [frames]``: a 15,876-vertex quad grid (126 x 126) with
a travelling wave and noise, 138 frames by default, measured in one call over all frames, against
one full-order evaluation of the same frames (energy and gradient of E(x_i, x_i+1)) as the yardstick.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from mocapclean.clean import curve_metrics
from mocapclean.energy import MeshTopology, rest_targets, targets_gradient


def capture(n_frames: int, cells: int = 125):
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


def best_of(repeat, call):
    times = []
    for _ in range(repeat):
        clock = time.perf_counter()
        call()
        times.append(time.perf_counter() - clock)
    return min(times)


def main():
    n_frames = int(sys.argv[1]) if len(sys.argv) > 1 else 138
    points, topology = capture(n_frames)
    elements = topology.elements
    yardstick = best_of(
        2, lambda: targets_gradient(points[1:], elements, rest_targets(points[:-1], elements), with_energy=True)
    )
    metrics = best_of(2, lambda: curve_metrics(points, topology, first=0, stop=n_frames, n_frames=n_frames))
    print(
        f"{topology.n_vertices} vertices x {n_frames} frames: curve_metrics {metrics:.2f} s, "
        f"one full-order energy+gradient evaluation {yardstick:.2f} s"
    )


if __name__ == "__main__":
    main()
