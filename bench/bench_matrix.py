"""The benchmark matrix of noisy captures: meshes x motions x noise kinds x levels, with ground truth.

    .venv/bin/python bench/bench_matrix.py [--frames 24] [--vertices 1000] [--real] [--only KIND]

Every cell is cleaned by the shipped ``sample_configs/mocap_denoise.toml``, untuned (QA metrics
off: the bench measures its own), and compared with the per-vertex filters of
:mod:`mocapclean.filters`, each swept over its settings and tuned with the ground truth. Per cell:

* ``err``: RMS vertex error to the clean motion over the input's; ``best``: the same for the most
  accurate filter setting (its name in brackets);
* ``worst``: the largest per-frame error ratio to the input (1 or more: a frame made worse), and
  how far the frames without noise (between pops) moved;
* ``dist``: distortion ``sum_i E(clean_i, output_i)`` over that of the least-distorted filter
  setting at least as accurate as mocapclean (``-`` when none is);
* ``jit``: jitter (RMS second difference) out over in; ``unconv``: frames not converged; ``jumps``:
  frames whose acceleration exceeds 1.05x the input's largest within 3 frames.

Meshes: pymeshlab's cow, bunny and bone, coarsened to ``--vertices``, animated by a bend, twist and
sway (``demo_data``); Sumner's galloping horse (fast artist motion) from ``../shared/data/raw``
when present, and the horse without noise (the largest vertex move is printed). ``--real`` adds
the Vlasic samba and crane captures as they are (no ground truth: jitter, new jumps, and the shape
change ``sum_i E(input_i, output_i)`` over that of a Gaussian tuned to the same jitter).
Noise kinds: :data:`mocapclean.demo_data.NOISE_KINDS`, at 0.2 % and 0.5 % of the diagonal.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)
import numpy as np

from mocapclean import demo_data
from mocapclean.clean import clean_curve, jitter
from mocapclean.config import CleanConfig, load_config
from mocapclean.energy import MeshTopology, shells_energy
from mocapclean.filters import FILTERS
from mocapclean.io.mesh_files import read_obj_sequence
from mocapclean.reduce.ghost import ghost_mesh

REPO = pathlib.Path(__file__).resolve().parents[1]
RAW = REPO.parent / "shared" / "data" / "raw"
sys.path.insert(0, str(REPO / "tests"))
from shapes import sample_mesh  # noqa: E402
from test_clean_noisy import new_jumps  # noqa: E402

LEVELS = (0.002, 0.005)
FILTER_SETTINGS = (
    [("gaussian", dict(sigma=s)) for s in (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0, 4.0)]
    + [("savitzky_golay", dict(window=w, order=o)) for o in (2, 3, 4) for w in (5, 7, 9, 11, 15, 21) if w > o + 1]
)


CONFIG = CleanConfig(**load_config(REPO / "sample_configs" / "mocap_denoise.toml"))


def _clean(points, topology):
    result = clean_curve(points, topology, CONFIG, qa="none")
    return result.points.astype(np.float64), result


def _frame_error(points, clean):
    return np.sqrt(np.mean(np.sum((points - clean) ** 2, axis=2), axis=1))


def _synthetic(name, n_vertices, n_frames):
    V, F = sample_mesh(f"{name}.obj" if name != "bone" else "bone.ply")
    if n_vertices < len(V):
        coarse = ghost_mesh(V, MeshTopology.from_triangles(F, len(V)), target_vertices=n_vertices)
        V, F = V[coarse.vertices], coarse.topology.faces
    diagonal = float(np.linalg.norm(np.ptp(V, axis=0)))
    return demo_data._animate(V, np.arange(n_frames) / 24.0, diagonal), F


def _horse(n_frames):
    paths = sorted((RAW / "sumner2004_horse_gallop").glob("*.obj*"))[:n_frames]
    return read_obj_sequence(paths) if paths else (None, None)


def cell(label, clean, faces, kind, level):
    topology = MeshTopology.from_triangles(faces, clean.shape[1])
    noisy = demo_data.corrupt(clean, faces, kind, level, seed=7)
    elements = topology.elements
    e_in = _frame_error(noisy, clean)
    rms_in = np.sqrt(np.mean(e_in**2))
    filters = []
    for family, parameters in FILTER_SETTINGS:
        out = FILTERS[family](noisy, **parameters)
        rms = np.sqrt(np.mean(_frame_error(out, clean) ** 2)) / rms_in
        filters.append((rms, float(shells_energy(clean, out, elements).sum()), family, parameters))
    start = time.perf_counter()
    ours, result = _clean(noisy, topology)
    seconds = time.perf_counter() - start
    e_out = _frame_error(ours, clean)
    rms = np.sqrt(np.mean(e_out**2)) / rms_in
    distortion = float(shells_energy(clean, ours, elements).sum())
    best = min(filters)
    as_accurate = [f for f in filters if f[0] <= rms]
    ratio = f"{distortion / min(f[1] for f in as_accurate):6.2f}" if as_accurate else "     -"
    diagonal = float(np.linalg.norm(np.ptp(clean[0], axis=0)))
    setting = " ".join(f"{v:g}" for v in best[3].values())
    # Frames without noise (between pops) are judged by how far they moved, not by a ratio to 0.
    noisy_frames = e_in > 1e-6 * diagonal
    worst = np.max(e_out[noisy_frames] / e_in[noisy_frames])
    still = np.max(e_out[~noisy_frames], initial=0.0) / diagonal
    print(f"{label:10s} {kind:8s} {level:5.3f}  err {rms:5.3f}  best {best[0]:5.3f} [{best[2][:5]} {setting}]  "
          f"worst {worst:5.2f}{f' (clean frames moved {still:.1e})' if still else ''}  dist {ratio}  "
          f"jit {jitter(ours, diagonal) / jitter(noisy, diagonal):5.3f}  unconv {int((~result.converged).sum())}  "
          f"jumps {new_jumps(ours, noisy).size}  rho {result.choices['restore']:g}  {seconds:5.1f} s", flush=True)


def real(name, n_frames):
    paths = sorted((RAW / name).glob("*.obj*"))[:n_frames]
    if not paths:
        print(f"{name}: not found under {RAW}, skipped")
        return
    points, faces = read_obj_sequence(paths)
    topology = MeshTopology.from_triangles(faces, points.shape[1])
    diagonal = float(np.linalg.norm(np.ptp(points.reshape(-1, 3), axis=0)))
    start = time.perf_counter()
    ours, result = _clean(points, topology)
    seconds = time.perf_counter() - start
    j = jitter(ours, diagonal) / jitter(points, diagonal)
    change = float(shells_energy(points, ours, topology.elements).sum())
    gauss = None
    for sigma in np.arange(0.25, 4.01, 0.05):
        out = FILTERS["gaussian"](points, sigma=float(sigma))
        if jitter(out, diagonal) <= jitter(ours, diagonal):
            gauss = (float(sigma), float(shells_energy(points, out, topology.elements).sum()))
            break
    versus = "-" if gauss is None or gauss[1] == 0 else f"{change / gauss[1]:.3f} (Gaussian sigma {gauss[0]:.2f})"
    print(f"{name}: {len(points)} frames, {points.shape[1]} vertices: jitter out/in {j:.3f}, new jumps "
          f"{new_jumps(ours, points).size}, unconverged {int((~result.converged).sum())}, shape change vs Gaussian at the "
          f"same jitter {versus}, chosen {result.choices}, {seconds:.1f} s", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--vertices", type=int, default=1000)
    parser.add_argument("--real", action="store_true", help="also the real captures (slow)")
    parser.add_argument("--only", choices=demo_data.NOISE_KINDS, default=None)
    args = parser.parse_args(argv)
    kinds = (args.only,) if args.only else demo_data.NOISE_KINDS
    start = time.perf_counter()
    for name in ("cow", "bunny", "bone"):
        clean, faces = _synthetic(name, args.vertices, args.frames)
        for kind in kinds:
            for level in LEVELS:
                cell(name, clean, faces, kind, level)
    horse, faces = _horse(args.frames)
    if horse is None:
        print(f"horse gallop: not found under {RAW}, skipped")
    else:
        for kind in kinds:
            for level in LEVELS:
                cell("horse", horse, faces, kind, level)
        moved, _ = _clean(horse, MeshTopology.from_triangles(faces, horse.shape[1]))
        diagonal = float(np.linalg.norm(np.ptp(horse[0], axis=0)))
        print(f"horse without noise: largest vertex move {np.max(np.linalg.norm(moved - horse, axis=2)) / diagonal:.2e} "
              "of the diagonal (goal <= 1e-3)")
    if args.real:
        for name in ("vlasic2008_samba", "vlasic2008_crane"):
            real(name, 175)
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
