"""Speed on noisy input against smooth input, measured in the same run (issue: noisy captures).

    .venv/bin/python bench/bench_noisy.py [--noise 0.003] [--raw]

The Centaur-sized case of ``bench_reduced_flow.py`` (the bunny coarsened to 15,768 vertices, a
smooth bend over 138 frames) as it is (the baseline) and with per-vertex white jitter of
``--noise`` of the bounding-box diagonal. The noisy capture goes through what ``clean`` does
before its flow: the noise level, the low-rank denoising of the frames the flow averages
(:mod:`mocapclean.flow.denoise`), then the reduced model (subspace, ghost, cubature) of the
denoised frames. Printed: preparation and flow-step times of both, and their ratios.

``--raw`` adds the noisy capture flowed as it is (``denoise = "off"``): every frame keeps its
noise, the subspace its 30 directions, and most hinges bend beyond 0.01 rad, so the step is
bound by the solver's iterations and the hinges' exact second-order term (2 steps timed, each
several seconds).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)

# isort: split
import numpy as np

from mocapclean.flow import denoise
from mocapclean.reduce.model import ReducedModel

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_reduced_flow import SOLVER, STEPS, _load, _mesh, _step_time


def _prepare(points, topology, *, noisy):
    start = time.perf_counter()
    examples = points
    rank = None
    if noisy:
        sigma = denoise.noise_level([points])
        lowrank = denoise.LowRankFrames.fit(points, sigma, max_rank=30)
        examples, _ = lowrank.denoise(points)
        rank = lowrank.rank
    model = ReducedModel.from_curve(examples, topology, energy="cubature")
    solver = model.solver_for(examples, **SOLVER)
    return examples, solver, time.perf_counter() - start, rank


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", type=float, default=0.003, help="white jitter per vertex, of the diagonal")
    parser.add_argument("--raw", action="store_true", help="also flow the noisy capture without denoising")
    args = parser.parse_args(argv)
    points, topology = _mesh(15768)
    diagonal = float(np.linalg.norm(np.ptp(points.reshape(-1, 3), axis=0)))
    rng = np.random.default_rng(0)
    noisy = points + rng.normal(scale=args.noise * diagonal / np.sqrt(3.0), size=points.shape)
    rows = {}
    cases = [("smooth", points, False), ("noisy", noisy, True)] + ([("raw", noisy, False)] if args.raw else [])
    for name, data, denoised in cases:
        examples, solver, prepare, rank = _prepare(data, topology, noisy=denoised)
        step, least, iterations, ok = _step_time(examples, topology, solver, steps=2 if name == "raw" else STEPS)
        rows[name] = (prepare, step)
        extra = f", denoised to rank {rank}" if rank is not None else ""
        print(
            f"{name:6s}: {topology.n_vertices} vertices, {len(points)} frames{extra}, reduced dimension {solver.dim}: "
            f"prepare {prepare:5.2f} s, step {1000 * step:7.1f} ms (least {1000 * least:.1f}), "
            f"{iterations:.2f} iterations/frame, converged {ok}, load {_load():.1f}",
            flush=True,
        )
    for name in rows:
        if name != "smooth":
            print(
                f"{name} / smooth: prepare {rows[name][0] / rows['smooth'][0]:.2f}x, "
                f"step {rows[name][1] / rows['smooth'][1]:.2f}x"
                + (" (targets: step <= 100 ms, prepare <= 3 s)" if name == "noisy" else "")
            )


if __name__ == "__main__":
    main()
