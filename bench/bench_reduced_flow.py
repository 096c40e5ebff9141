"""Reduced-order flow benchmark beside the paper's Table 1 (Brandt et al. 2016, section 7).

    .venv/bin/python bench/bench_reduced_flow.py [centaur] [scaling] [solvers]

``centaur``: a Centaur-sized case, pymeshlab's scanned bunny coarsened to 15,768 vertices and
animated by a smooth bend over 138 frames, ghost ~1,250 vertices; precomputation (subspace, ghost,
cubature) and seconds per flow step for the ghost and the cubature energy. ``scaling``: step time
at the same ghost size for 7,022 and 28,088 vertices (4x). ``solvers``: reduced Newton
(Gauss-Newton Hessian) against the paper's warm-started BFGS, iterations and time per step.
Without names, all cases run. Timings are of this machine (2 cores), one run each, after one
warm-up step; a step's time is the difference of flows of 1 and 1 + STEPS steps.
"""

from __future__ import annotations

import pathlib
import sys
import time

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)
import numpy as np

from mocapclean.energy import MeshTopology
from mocapclean.flow.flow import smoothing_flow
from mocapclean.reduce.ghost import ghost_mesh
from mocapclean.reduce.model import ReducedModel

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from shapes import bent_mesh_sequence, sample_mesh  # noqa: E402

PAPER = {"centaur": (15768, 1252, 138, 15, 2.13, 12.08), "elephant": (39969, 1246, 256, 14, 1.09, 82.18)}
STEPS = 2


def _mesh(n_vertices):
    V, F = sample_mesh("bunny.obj")
    if n_vertices < len(V):
        coarse = ghost_mesh(V, MeshTopology.from_triangles(F, len(V)), target_vertices=n_vertices)
        V, F = V[coarse.vertices], coarse.topology.faces
    return bent_mesh_sequence(V, F, 138)


def _step_time(points, topology, model, method="newton"):
    """Seconds per flow step (the window's encode/decode, once per window, left out) and iterations."""
    solver = model.solver_for(points)
    smoothing_flow(points, topology=topology, solver=solver, steps=1)  # warm-up (caches, allocation)
    start = time.perf_counter()
    smoothing_flow(points, topology=topology, solver=solver, steps=1)
    one = time.perf_counter() - start
    start = time.perf_counter()
    result = smoothing_flow(points, topology=topology, solver=solver, steps=1 + STEPS)
    more = time.perf_counter() - start
    return (more - one) / STEPS, result.history["iterations"][:, 1:-1].mean(), result.converged.all()


def centaur():
    points, topology = _mesh(15768)
    n, ghost_n, frames, dim, paper_step, paper_pre = PAPER["centaur"]
    print(f"centaur-sized: {topology.n_vertices} vertices, {len(points)} frames (paper: {n}, ghost {ghost_n}, {frames} shapes, |V|={dim})")
    for energy in ("ghost", "cubature"):
        start = time.perf_counter()
        model = ReducedModel.from_curve(points, topology, energy=energy)
        pre = time.perf_counter() - start
        elements, vertices = model.evaluation
        step, iterations, ok = _step_time(points, topology, model)
        count = len(elements.edges) + len(elements.faces) + len(elements.hinges)
        print(f"  {energy:8s} basis {model.subspace.dim}+1, ghost {model.ghost.n_vertices} v, {count} elements on {len(vertices)} v: "
              f"precompute {pre:6.2f} s (paper {paper_pre} s, target 2 s), step {1000 * step:7.1f} ms "
              f"(paper {1000 * paper_step:.0f} ms, target 50 ms), {iterations:.2f} iterations/frame, converged {ok}")


def scaling():
    times = {}
    for n in (7022, 28088):
        points, topology = _mesh(n)
        model = ReducedModel.from_curve(points, topology, energy="cubature")
        times[n] = _step_time(points, topology, model)[0]
        print(f"  {topology.n_vertices:6d} vertices, ghost {model.ghost.n_vertices}: step {1000 * times[n]:7.1f} ms")
    print(f"  ratio 4x vertices: {times[28088] / times[7022]:.2f} (target <= 1.3)")


def solvers():
    points, topology = _mesh(15768)
    model = ReducedModel.from_curve(points, topology, energy="cubature")
    for method in ("newton", "bfgs"):
        step, iterations, ok = _step_time(points, topology, model, method)
        print(f"  {method:6s}: {iterations:.2f} iterations/frame, step {1000 * step:7.1f} ms, converged {ok}")


CASES = {"centaur": centaur, "scaling": scaling, "solvers": solvers}

if __name__ == "__main__":
    names = sys.argv[1:] or list(CASES)
    for name in names:
        print(f"[{name}]", flush=True)
        CASES[name]()
