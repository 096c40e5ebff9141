"""Geodesic and Bezier benchmarks beside the paper's figures (Brandt et al. 2016, section 7).

    python bench/bench_geodesic.py [finger] [inprocess] [bezier] [large] [figure6]

``finger``: the whole ``mocapclean geodesic`` command, finger0.ply -> finger1.ply, 8 shapes, as a
subprocess (start-up included), 3 runs, median. ``inprocess``: the same 8-shape geodesic and a
64-shape one in process, Newton vs the flow (capped at ``FLOW_CAP`` steps per level: the flow's
time is a lower bound) and Newton on cubature elements (time with the fit, length vs all
elements). ``bezier``: 32 shapes from four bending-block poses, auxiliary geodesics
of 8 and of 32 shapes (the paper's Figure 10 setting), and their difference. ``large``: 256 shapes on a
bent box of 42,114 vertices (``tests.shapes.box_mesh((56, 56, 160))`` bent by 60 degrees; the elephant
of the paper is not available), solved on its ghost mesh (``energy='auto'``).
``figure6``: geodesic length vs number of shapes, bending block bent-over -> upright, PNG in
bench/output/. The finger data is read from /work/shared/data/raw when present (never copied).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
FINGER = ROOT.parent / "shared" / "data" / "raw" / "goast_finger"
FLOW_CAP = 30


def _load():
    return os.getloadavg()[0]


def finger_command():
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(3):
            out = Path(tmp) / f"f{k}.usda"
            start = time.perf_counter()
            subprocess.run(
                [
                    str(ROOT / ".venv/bin/mocapclean"),
                    "geodesic",
                    str(FINGER / "finger0.ply"),
                    "--to-file",
                    str(FINGER / "finger1.ply"),
                    "--shapes",
                    "8",
                    "-o",
                    str(out),
                ],
                check=True,
                capture_output=True,
            )
            times.append(time.perf_counter() - start)
    print(
        f"finger 8 shapes, whole command: median {statistics.median(times):.2f} s of {[round(t, 2) for t in times]} "
        f"(paper 6.42 s, target 1.5 s; load {_load():.1f})"
    )


def _finger():
    from mocapclean.energy import MeshTopology
    from mocapclean.io.mesh_files import read_mesh_file

    a, F = read_mesh_file(FINGER / "finger0.ply")
    b, _ = read_mesh_file(FINGER / "finger1.ply")
    return a, b, MeshTopology.from_triangles(F, len(a))


def inprocess():
    from mocapclean.geodesic.geodesic import geodesic
    from mocapclean.geodesic.subspace import geodesic_subspace

    a, b, topology = _finger()
    start = time.perf_counter()
    basis = geodesic_subspace(np.stack([a, b]), topology, size=14)
    print(f"subspace (14 vectors): {time.perf_counter() - start:.2f} s")
    for shapes, paper in ((8, 6.42), (64, 19.55)):
        start = time.perf_counter()
        newton = geodesic(a, b, topology=topology, shapes=shapes, basis=basis)
        t_newton = time.perf_counter() - start
        start = time.perf_counter()
        flow = geodesic(a, b, topology=topology, shapes=shapes, basis=basis, method="flow", max_steps=FLOW_CAP)
        t_flow = time.perf_counter() - start
        print(
            f"finger {shapes} shapes in process: newton {t_newton:.2f} s ({sum(newton.steps)} iterations, converged "
            f"{bool(newton.converged.all())}), flow capped at {FLOW_CAP} steps/level {t_flow:.2f} s (converged "
            f"{bool(flow.converged.all())}): ratio >= {t_flow / t_newton:.1f}x (paper {paper} s; load {_load():.1f})"
        )
        start = time.perf_counter()
        cubature = geodesic(a, b, topology=topology, shapes=shapes, basis=basis, energy="cubature")
        c = cubature.cubature
        print(
            f"  --energy cubature: {time.perf_counter() - start:.2f} s with the fit "
            f"({len(c.edges) + len(c.faces) + len(c.hinges)} "
            f"elements, {sum(cubature.steps)} iterations, converged {bool(cubature.converged.all())}), length "
            f"{cubature.length[0] / newton.length[0] - 1:+.2e} relative to all elements (load {_load():.1f})"
        )


def bezier():
    from mocapclean.energy import MeshTopology
    from mocapclean.geodesic.bezier import bezier_curve
    from tests.shapes import bend, box_mesh

    V, F = box_mesh()
    directions = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    controls = bend(V, [np.pi / 3, 0.0, np.pi / 4, np.pi / 3], direction=directions)
    topology = MeshTopology.from_triangles(F, len(V))
    curves = {}
    for auxiliary in (8, 32):
        start = time.perf_counter()
        curve = bezier_curve(controls, topology=topology, shapes=32, size=20, auxiliary_shapes=auxiliary)
        curves[auxiliary] = curve.points
        print(
            f"Bezier 32 shapes, 4 block poses ({len(V)} vertices), {curve.geodesics} geodesics of {auxiliary} shapes: "
            f"{time.perf_counter() - start:.2f} s, converged {curve.converged} (paper 241 s, target 20 s; load "
            f"{_load():.1f})"
        )
    from mocapclean.energy.geometry import vertex_masses
    from mocapclean.geodesic.placement import placed_curve

    masses = vertex_masses(V, F)
    base = V[:, 2] == V[:, 2].min()  # shared by the four poses
    for name, placed in (
        ("as solved", curves),
        ("placed (the command)", {k: placed_curve(c, masses, controls) for k, c in curves.items()}),
    ):
        motion = np.linalg.norm(placed[32] - placed[32].mean(axis=0))
        swing = max(np.linalg.norm(c[:, base] - V[base], axis=-1).max() for c in placed.values())
        print(
            f"  {name}: auxiliary 8 vs 32 shapes relative L2 {np.linalg.norm(placed[8] - placed[32]) / motion:.2e} of "
            f"the motion, the shared base moves up to {swing:.3f}"
        )


def large():
    from mocapclean.energy import MeshTopology
    from mocapclean.geodesic.geodesic import geodesic
    from mocapclean.geodesic.subspace import geodesic_subspace
    from tests.shapes import bend, box_mesh

    V, F = box_mesh(segments=(56, 56, 160), size=(1.0, 1.0, 3.0))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)
    topology = MeshTopology.from_triangles(F, len(V))
    start = time.perf_counter()
    basis = geodesic_subspace(poses, topology, size=14)
    subspace = time.perf_counter() - start
    # The product path: 'auto' solves on a ghost mesh of 1,250 vertices above 5,000 vertices.
    result = geodesic(poses[0], poses[1], topology=topology, shapes=256, basis=basis)
    total = time.perf_counter() - start
    print(
        f"256 shapes, bent box of {len(V)} vertices on a {result.ghost.n_vertices}-vertex ghost mesh: {total:.2f} s "
        f"(subspace {subspace:.2f} s), levels {result.levels}, iterations {result.steps}, converged "
        f"{bool(result.converged.all())}, length {result.length[0]:.5f} (paper 376 s for the 40k elephant, target 30 "
        f"s; load {_load():.1f})"
    )


def figure6():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mocapclean.energy import MeshTopology
    from mocapclean.geodesic.geodesic import geodesic
    from mocapclean.geodesic.subspace import geodesic_subspace
    from tests.shapes import bend, box_mesh

    V, F = box_mesh()
    topology = MeshTopology.from_triangles(F, len(V))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)
    basis = geodesic_subspace(poses, topology, size=20)
    counts = [3, 5, 10, 20, 40, 70, 100]
    lengths = [geodesic(poses[0], poses[1], topology=topology, shapes=N, basis=basis).length[0] for N in counts]
    out = ROOT / "bench" / "output"
    out.mkdir(parents=True, exist_ok=True)
    plt.plot(counts, lengths, "o-")
    plt.xlabel("shapes")
    plt.ylabel("geodesic length")
    plt.title("Bending block, bent over -> upright (Figure 6)")
    plt.savefig(out / "figure6.png", dpi=120)
    print("figure 6:", dict(zip(counts, np.round(lengths, 5))), "->", out / "figure6.png")


CASES = {"finger": finger_command, "inprocess": inprocess, "bezier": bezier, "figure6": figure6, "large": large}

if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cases", nargs="*", metavar="case", help=f"any of {', '.join(CASES)} (default all)")
    cases = parser.parse_args().cases or list(CASES)
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        parser.error(f"unknown case {', '.join(unknown)}; choose from {', '.join(CASES)}")
    for name in cases:
        CASES[name]()
