"""Reduced-order flow benchmark beside the paper's Table 1 (Brandt et al. 2016, section 7).

    .venv/bin/python bench/bench_reduced_flow.py [centaur] [scaling] [solvers]

``centaur``: a Centaur-sized case, pymeshlab's scanned bunny coarsened to 15,768 vertices and
animated by a smooth bend over 138 frames, ghost ~1,250 vertices; precomputation (subspace, ghost,
cubature, and the window's solver with its per-frame augmentation) and the time of a flow step for
the cubature energy (the default) and the whole ghost (the paper's scheme). ``scaling``: step time
at the same ghost size for 7,022 and 28,088 vertices (4x). ``solvers``: reduced Newton
(Gauss-Newton Hessian) against the paper's warm-started BFGS, iterations and time per step.
Without names, all cases run. The solver runs with the product's defaults (``CleanConfig``:
``solver_tol`` 1e-5 of the diagonal, ``solver_max_iter`` 100). Timings are of this machine (2
cores, shared: the load is printed), after a warm-up flow; a step's time is the median (and the
least) of the times between the flow's callbacks over STEPS steps.
"""

from __future__ import annotations

import os
import pathlib
import sys
import time

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)

# isort: split
import numpy as np

from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology
from mocapclean.flow.flow import smoothing_flow
from mocapclean.reduce.ghost import ghost_mesh
from mocapclean.reduce.model import ReducedModel

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from shapes import bent_mesh_sequence, sample_mesh

PAPER = {"centaur": (15768, 1252, 138, 15, 2.13, 12.08), "elephant": (39969, 1246, 256, 14, 1.09, 82.18)}
STEPS = 10
SOLVER = dict(tolerance=CleanConfig().solver_tol, max_iterations=CleanConfig().solver_max_iter)


def _mesh(n_vertices):
    V, F = sample_mesh("bunny.obj")
    if n_vertices < len(V):
        coarse = ghost_mesh(V, MeshTopology.from_triangles(F, len(V)), target_vertices=n_vertices)
        V, F = V[coarse.vertices], coarse.topology.faces
    points, topology = bent_mesh_sequence(V, F, 138)
    return np.ascontiguousarray(points), topology  # as a cache reader returns them


def _load():
    return os.getloadavg()[0]


def _step_time(points, topology, solver, steps=STEPS):
    """Seconds per flow step, median and least over ``steps`` steps (the times between the flow's
    per-step callbacks: the window's encode/decode, once per window, left out), iterations per
    frame and whether every frame converged."""
    smoothing_flow(points, topology=topology, solver=solver, steps=1)  # warm-up (caches, allocation)
    stamps = []
    result = smoothing_flow(
        points,
        topology=topology,
        solver=solver,
        steps=steps + 1,
        callback=lambda step, states: stamps.append(time.perf_counter()),
    )
    times = np.diff(stamps)
    return (
        float(np.median(times)),
        float(times.min()),
        result.history["iterations"][:, 1:-1].mean(),
        result.converged.all(),
    )


def centaur():
    points, topology = _mesh(15768)
    n, ghost_n, frames, dim, paper_step, paper_pre = PAPER["centaur"]
    print(
        f"centaur-sized: {topology.n_vertices} vertices, {len(points)} frames (paper: {n}, ghost {ghost_n}, {frames} "
        f"shapes, |V|={dim})"
    )
    for energy in ("cubature", "ghost"):
        pre = []
        for _ in range(3 if energy == "cubature" else 1):
            start = time.perf_counter()
            model = ReducedModel.from_curve(points, topology, energy=energy)
            solver = model.solver_for(points, **SOLVER)
            pre.append(time.perf_counter() - start)
        elements, vertices = model.evaluation
        step, least, iterations, ok = _step_time(points, topology, solver, STEPS if energy == "cubature" else 2)
        count = len(elements.edges) + len(elements.faces) + len(elements.hinges)
        print(
            f"  {energy:8s} basis {model.subspace.dim}+1, ghost {model.ghost.n_vertices} v, {count} elements on "
            f"{len(vertices)} v: "
            f"precompute {np.median(pre):5.2f} s (least {min(pre):.2f}; paper {paper_pre} s, target 2 s), step "
            f"{1000 * step:7.1f} ms "
            f"(least {1000 * least:.1f}; paper {1000 * paper_step:.0f} ms, target 50 ms), {iterations:.2f} "
            f"iterations/frame, converged {ok}, load {_load():.1f}"
        )


def scaling():
    times = {}
    for n in (7022, 28088):
        points, topology = _mesh(n)
        model = ReducedModel.from_curve(points, topology)
        times[n] = _step_time(points, topology, model.solver_for(points, **SOLVER))[0]
        print(f"  {topology.n_vertices:6d} vertices, ghost {model.ghost.n_vertices}: step {1000 * times[n]:7.1f} ms")
    print(f"  ratio 4x vertices: {times[28088] / times[7022]:.2f} (target <= 1.3; load {_load():.1f})")


def solvers():
    points, topology = _mesh(15768)
    model = ReducedModel.from_curve(points, topology)
    for method in ("newton", "bfgs"):
        step, least, iterations, ok = _step_time(points, topology, model.solver_for(points, method=method, **SOLVER))
        print(
            f"  {method:6s}: {iterations:.2f} iterations/frame, step {1000 * step:7.1f} ms (least {1000 * least:.1f}), "
            f"converged {ok}, load {_load():.1f}"
        )


CASES = {"centaur": centaur, "scaling": scaling, "solvers": solvers}

if __name__ == "__main__":
    names = sys.argv[1:] or list(CASES)
    for name in names:
        print(f"[{name}]", flush=True)
        CASES[name]()
