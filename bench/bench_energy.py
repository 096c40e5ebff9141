"""Benchmarks of the elastic energy core, each against a baseline measured in the same run.

Run ``.venv/bin/python bench/bench_energy.py [name ...]``; with names, only the cases whose name
contains one of them run. Each case is a function in :data:`CASES` that prints one line.

The baseline of the vectorized Discrete Shells code is the per-element loop of
:mod:`mocapclean.energy.reference` (plain Python, complex-step derivatives). It is far too slow for
the full problem, so it runs on a patch of the same mesh and its time is extrapolated per element:
``patch time / patch elements * mesh elements * frames``; for a flow step it is extrapolated per
evaluation: the reference's time for one frame times the number of frame evaluations the step made.
"""

from __future__ import annotations

import functools
import pathlib
import sys
import time
from unittest import mock

import numpy as np
import pymeshlab

from mocapclean.energy import MeshTopology, rest_targets, shells_hessian, targets_gradient
from mocapclean.energy.reference import reference_energy, reference_gradient, reference_hessian, reference_mesh
from mocapclean.flow import averaging
from mocapclean.flow.flow import smoothing_flow

# The test shapes' smooth bend animates the flow's mesh.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from shapes import bent_mesh_sequence

FRAMES = 64
SPHERE_SUBDIV = 6  # 40,962 vertices, 81,920 triangles


@functools.cache
def large_mesh():
    """Vertices, triangles and topology of the 40k-vertex sphere, and a batch of rest/deformed frames."""
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=SPHERE_SUBDIV)
    mesh = ms.current_mesh()
    V, F = mesh.vertex_matrix().copy(), mesh.face_matrix().astype(np.int64)
    rng = np.random.default_rng(0)
    spacing = np.sqrt(4 * np.pi / len(F))
    rest = V + 0.1 * spacing * rng.normal(size=(FRAMES,) + V.shape)
    deformed = V * [1.05, 0.97, 1.0] + 0.1 * spacing * rng.normal(size=(FRAMES,) + V.shape)
    return V, F, MeshTopology.from_triangles(F, len(V)), rest, deformed


def cap(V, F, faces):
    """``faces`` triangles around the north pole, for the reference loop.

    Returns the patch's vertices (indices into ``V``) and its triangles over them: the reference
    then converts and accumulates only the patch's vertices, so its time is per element.
    """
    order = np.argsort(-V[F].mean(axis=1)[:, 2])
    used, local = np.unique(F[order[:faces]], return_inverse=True)
    return used, local.reshape(-1, 3)


def element_count(triangles) -> int:
    mesh = reference_mesh(triangles)
    return len(mesh.edges) + len(mesh.triangles) + len(mesh.hinges)


def seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def energy_gradient():
    """Energy and deformed gradient of every frame: rest targets plus one batched gradient call."""
    V, F, topology, rest, deformed = large_mesh()
    elements = topology.elements
    vectorized = seconds(lambda: targets_gradient(deformed, elements, rest_targets(rest, elements), with_energy=True))
    # The same work one frame at a time: the batch's temporaries of hundreds of MB run at memory
    # speed, a frame's fit in cache, so this says how callers should chunk their batches.
    by_frame = seconds(
        lambda: [
            targets_gradient(x, elements, rest_targets(r, elements), with_energy=True) for r, x in zip(rest, deformed)
        ]
    )
    used, patch = cap(V, F, 400)
    per_element = seconds(lambda: reference_gradient(rest[0][used], deformed[0][used], patch)) / element_count(patch)
    total = len(topology.edges) + len(topology.faces) + len(topology.hinges)
    loop = per_element * total * FRAMES
    print(
        f"energy+gradient  {len(V)} vertices x {FRAMES} frames: vectorized {vectorized:.2f} s "
        f"({by_frame:.2f} s frame by frame, {vectorized / by_frame:.2f}x), "
        f"per-element loop {loop:.0f} s (extrapolated, {per_element * 1e6:.0f} us/element) -> {loop / vectorized:.0f}x"
    )


def hessian():
    """Sparse deformed Hessian of one frame; the first call also builds the cached sparsity pattern."""
    V, F, topology, rest, deformed = large_mesh()
    elements = topology.elements
    first = seconds(lambda: shells_hessian(rest[0], deformed[0], elements))
    again = seconds(lambda: shells_hessian(rest[0], deformed[0], elements))
    gauss_newton = seconds(lambda: shells_hessian(rest[0], deformed[0], elements, gauss_newton=True))
    used, patch = cap(V, F, 24)
    per_element = seconds(lambda: reference_hessian(rest[0][used], deformed[0][used], patch)) / element_count(patch)
    loop = per_element * (len(topology.edges) + len(topology.faces) + len(topology.hinges))
    print(
        f"sparse Hessian   {len(V)} vertices, 1 frame: {again:.2f} s ({first:.2f} s with pattern, "
        f"Gauss-Newton {gauss_newton:.2f} s), per-element loop {loop:.0f} s (extrapolated) -> {loop / again:.0f}x"
    )


FLOW_FRAMES = 32


def flow_step():
    """One full-order flow step (tau 0.5) of a smoothly bent 2,000-vertex torus over 32 frames.

    The per-element loop is extrapolated per evaluation: the reference's energy+gradient time for one
    frame times the frame evaluations of energy+gradient the solver made, plus its energy time times
    the energy-only evaluations (line searches, the flow's geodesic energy). The loop's sparse
    Hessians are left out, so the ratio is a lower bound.
    """
    ms = pymeshlab.MeshSet()
    ms.create_torus(hsubdiv=50, vsubdiv=40)  # 2,000 vertices, 4,000 triangles
    mesh = ms.current_mesh()
    V, F = mesh.vertex_matrix().copy(), mesh.face_matrix().astype(np.int64)
    points, topology = bent_mesh_sequence(V, F, FLOW_FRAMES)
    counts = {"gradient": 0, "energy": 0}

    def counting(module, name, kind):
        original = getattr(module, name)

        def counted(X, *args, **kwargs):
            counts[kind] += int(np.prod(np.shape(X)[:-2]))
            return original(X, *args, **kwargs)

        return mock.patch.object(module, name, counted)

    from mocapclean.flow import flow as flow_module

    with (
        counting(averaging, "targets_gradient", "gradient"),
        counting(averaging, "targets_energy", "energy"),
        counting(flow_module, "targets_energy", "energy"),
    ):
        step = seconds(lambda: smoothing_flow(points, topology=topology, steps=1, tau=0.5))
    gradient_frame = seconds(lambda: reference_gradient(points[0], points[1], F))
    energy_frame = seconds(lambda: reference_energy(points[0], points[1], F))
    loop = counts["gradient"] * gradient_frame + counts["energy"] * energy_frame
    print(
        f"flow step        {len(V)} vertices x {FLOW_FRAMES} frames: {step:.2f} s, per-element loop {loop:.0f} s "
        f"(extrapolated: {counts['gradient']} energy+gradient x {gradient_frame:.2f} s + {counts['energy']} energy "
        f"x {energy_frame:.2f} s per frame, Hessians not counted) -> {loop / step:.0f}x"
    )


CASES = [energy_gradient, hessian, flow_step]


def main(names: list[str]) -> None:
    for case in CASES:
        if not names or any(name in case.__name__ for name in names):
            case()


if __name__ == "__main__":
    main(sys.argv[1:])
