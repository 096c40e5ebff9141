"""Quality of mocapclean against per-vertex temporal filters on noisy captures with ground truth.

    .venv/bin/python bench/bench_quality.py [cow] [samba] [--frames-cow N] [--frames-samba N]

The product goal: on noisy captures, at equal or better accuracy than any setting of a per-vertex
filter, half its shape distortion. For every setting of every method (Gaussian sigma, Savitzky-Golay
window and order, a handful of mocapclean settings) this measures

* accuracy: RMS vertex error to the clean frames over all frames and vertices, relative to the
  bounding-box diagonal of the clean capture;
* distortion: ``sum_i E(clean_i, output_i)``, the Discrete Shells energy from each clean frame to
  the output frame (the elastic energy of the error; blind to rigid motion).

It prints the table, the Pareto front of each method family, and the verdict: the most accurate
filter setting (least RMS over all Gaussian and SG settings), the mocapclean setting of least
distortion among those at least as accurate, and the ratio of their distortions (goal <= 0.5); and
each mocapclean setting's ratio to the filters' front at its own accuracy (log-log interpolation).

Datasets: ``cow``, :func:`mocapclean.demo_data.sample_capture`; ``samba``, an excerpt of the Vlasic
et al. 2008 capture in ``/work/shared/data/raw/vlasic2008_samba`` (read in place, when present)
taken as clean and corrupted with the sample capture's noise model. The reduced solver runs with
the demo's small ghost mesh and loose tolerance (to keep the run short); frames
whose solve did not converge keep their input and are counted.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import time

import numpy as np

from mocapclean import demo_data
from mocapclean.clean import clean_curve
from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology, shells_energy
from mocapclean.filters import FILTERS
from mocapclean.io.mesh_files import read_obj_sequence

SAMBA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "raw" / "vlasic2008_samba"
#: First frame of the samba excerpt: a passage with turning and stepping.
SAMBA_START = 40

FILTER_SETTINGS = [
    ("gaussian", dict(sigma=s)) for s in (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)
] + [
    ("savitzky_golay", dict(window=w, order=o))
    for o in (2, 3, 4)
    for w in (5, 7, 9, 11, 13, 15, 19, 25, 31, 41)
    if w > o
]
#: Solver settings of every mocapclean run: the demo's small ghost mesh, the product's tolerance.
SOLVER = dict(ghost_vertices=400, solver_tol=1e-5, solver_max_iter=100)
#: mocapclean settings swept (on top of CleanConfig() and SOLVER).
#: A flow of k steps of tau with no restoring force acts on slow motion like a Gaussian of
#: sigma sqrt(k tau) frames; the restoring force caps it. Three settings: one run costs minutes here.
CLEAN_SETTINGS = (
    dict(steps=8, tau=0.5, restore=0.05, rigid_strength=2.0, weights="uniform"),
    dict(steps=8, tau=0.5, restore=0.05, rigid_strength=2.0, weights="length"),
    dict(steps=16, tau=0.5, restore=0.02, rigid_strength=1.0, weights="length"),
)


@dataclasses.dataclass
class Row:
    family: str
    setting: str
    rms: float
    distortion: float
    seconds: float
    frame_sq: np.ndarray  # (T,) mean squared vertex error of each frame
    frame_energy: np.ndarray  # (T,) E(clean_i, output_i)
    converged: np.ndarray | None = None
    note: str = ""


def _score(clean, output, elements, diagonal):
    """RMS/diagonal, distortion, and their per-frame parts (to rescore on a subset of frames)."""
    frame_sq = np.mean(np.sum((output - clean) ** 2, axis=2), axis=1) / diagonal**2
    frame_energy = shells_energy(clean, output, elements)
    return float(np.sqrt(frame_sq.mean())), float(frame_energy.sum()), frame_sq, frame_energy


def _describe(parameters):
    return " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in parameters.items())


def _cow(n_frames):
    capture = demo_data.sample_capture(n_frames)
    return capture.clean, capture.noisy, capture.faces


def _samba(n_frames):
    paths = [SAMBA / f"mesh_{k:04d}.obj.gz" for k in range(SAMBA_START, SAMBA_START + n_frames)]
    clean, faces = read_obj_sequence(paths)
    # The sample capture's noise model at its default levels, relative to the diagonal of the
    # first frame (as demo_data does with its rest mesh).
    rng = np.random.default_rng(0)
    diagonal = float(np.linalg.norm(clean[0].max(axis=0) - clean[0].min(axis=0)))
    spikes = tuple(sorted(rng.choice(np.arange(1, n_frames - 1), size=2, replace=False).tolist()))
    noisy = demo_data._corrupt(clean, faces, rng, 0.004 * diagonal, 0.002, spikes, diagonal)
    return clean, noisy, faces


def run_dataset(name, clean, noisy, faces):
    topology = MeshTopology.from_triangles(faces, clean.shape[1])
    elements = topology.elements
    diagonal = float(np.linalg.norm(clean.max(axis=(0, 1)) - clean.min(axis=(0, 1))))
    print(f"\n=== {name}: {clean.shape[0]} frames, {clean.shape[1]} vertices ===")
    rms, distortion, frame_sq, frame_energy = _score(clean, noisy, elements, diagonal)
    rows = [Row("input", "noisy", rms, distortion, 0.0, frame_sq, frame_energy)]
    clock = time.perf_counter()
    for family, parameters in FILTER_SETTINGS:
        start = time.perf_counter()
        output = FILTERS[family](noisy, **parameters)
        seconds = time.perf_counter() - start
        rms, distortion, frame_sq, frame_energy = _score(clean, output, elements, diagonal)
        rows.append(Row(family, _describe(parameters), rms, distortion, seconds, frame_sq, frame_energy))
    print(f"filters: {len(FILTER_SETTINGS)} settings scored in {time.perf_counter() - clock:.1f} s")
    for parameters in CLEAN_SETTINGS:
        config = CleanConfig(**{**SOLVER, **parameters})
        start = time.perf_counter()
        result = clean_curve(noisy, topology, config)
        seconds = time.perf_counter() - start
        failed = int((~result.converged).sum())
        rms, distortion, frame_sq, frame_energy = _score(clean, result.points, elements, diagonal)
        rows.append(
            Row(
                "mocapclean",
                _describe(parameters),
                rms,
                distortion,
                seconds,
                frame_sq,
                frame_energy,
                result.converged,
                f"{failed} not converged (kept input)" if failed else "",
            )
        )
        print(f"mocapclean {_describe(parameters)}: {seconds:.1f} s", flush=True)
    _report(rows)
    return rows


def _front(rows):
    """Rows not dominated in (rms, distortion), by ascending RMS."""
    front = []
    for row in sorted(rows, key=lambda r: (r.rms, r.distortion)):
        if not front or row.distortion < front[-1].distortion:
            front.append(row)
    return front


def _filter_distortion_at(front, rms):
    """The filters' front distortion at accuracy ``rms`` (log-log interpolation), or None outside it."""
    x = np.log([r.rms for r in front])
    y = np.log([r.distortion for r in front])
    if not x[0] <= np.log(rms) <= x[-1]:
        return None
    return float(np.exp(np.interp(np.log(rms), x, y)))


def _report(rows):
    print(f"\n{'method':<16}{'setting':<48}{'RMS/diag':>10}{'distortion':>12}{'time s':>8}  note")
    for r in rows:
        print(f"{r.family:<16}{r.setting:<48}{r.rms:>10.5f}{r.distortion:>12.4g}{r.seconds:>8.2f}  {r.note}")
    filters = [r for r in rows if r.family in FILTERS]
    ours = [r for r in rows if r.family == "mocapclean"]
    for family in (*FILTERS, "mocapclean"):
        front = _front([r for r in rows if r.family == family])
        print(f"front {family}: " + ", ".join(f"[{r.setting}] {r.rms:.5f}/{r.distortion:.3g}" for r in front))
    filter_front = _front(filters)
    best = min(filters, key=lambda r: r.rms)
    print(f"\nmost accurate filter: {best.family} {best.setting}: RMS {best.rms:.5f}, distortion {best.distortion:.4g}")
    for r in ours:
        at = _filter_distortion_at(filter_front, r.rms)
        equal = (
            "outside the filters' RMS range"
            if at is None
            else f"{r.distortion / at:.3f} of the filters' front ({at:.4g})"
        )
        print(
            f"  mocapclean {r.setting}: RMS {r.rms:.5f} ({r.rms / best.rms:.3f} of it), "
            f"distortion {r.distortion / best.distortion:.3f} of it; at equal accuracy {equal}"
        )
    eligible = [r for r in ours if r.rms <= best.rms]
    if eligible:
        chosen = min(eligible, key=lambda r: r.distortion)
        ratio = chosen.distortion / best.distortion
        print(
            f"verdict: mocapclean {chosen.setting}: RMS {chosen.rms:.5f} <= {best.rms:.5f}, distortion ratio "
            f"{ratio:.3f} (goal <= 0.5): {'MET' if ratio <= 0.5 else 'NOT MET'}"
        )
    else:
        closest = min(ours, key=lambda r: r.rms)
        print(
            f"verdict: NOT MET: no mocapclean setting is as accurate; closest {closest.setting}: RMS {closest.rms:.5f} "
            f"vs {best.rms:.5f}, distortion ratio {closest.distortion / best.distortion:.3f}"
        )
    # Unconverged frames keep their (noisy) input and can dominate both measures: the same
    # comparison on the frames every mocapclean setting converged on separates solver from method.
    mask = np.logical_and.reduce([r.converged for r in ours])
    if not mask.all():

        def sub(r):
            return float(np.sqrt(r.frame_sq[mask].mean())), float(r.frame_energy[mask].sum())

        best_sub = min(filters, key=lambda r: sub(r)[0])
        b_rms, b_dist = sub(best_sub)
        print(
            f"on the {mask.sum()}/{mask.size} frames all mocapclean runs converged on: most accurate filter "
            f"{best_sub.family} {best_sub.setting} RMS {b_rms:.5f}, distortion {b_dist:.4g}"
        )
        for r in ours:
            rms, dist = sub(r)
            print(f"  mocapclean {r.setting}: RMS {rms:.5f} ({rms / b_rms:.3f}), distortion ratio {dist / b_dist:.3f}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("datasets", nargs="*", help="cow, samba (default: both)")
    parser.add_argument("--frames-cow", type=int, default=48)
    parser.add_argument("--frames-samba", type=int, default=60)
    args = parser.parse_args(argv)
    datasets = args.datasets or ["cow", "samba"]
    if set(datasets) - {"cow", "samba"}:
        parser.error(f"unknown datasets {sorted(set(datasets) - {'cow', 'samba'})}: choose cow, samba")
    start = time.perf_counter()
    for name in datasets:
        if name == "samba" and not SAMBA.is_dir():
            print(f"\nsamba: {SAMBA} not found, skipped")
            continue
        clock = time.perf_counter()
        data = _cow(args.frames_cow) if name == "cow" else _samba(args.frames_samba)
        print(f"\n{name}: data in {time.perf_counter() - clock:.1f} s")
        run_dataset(name, *data)
    print(f"\ntotal {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
