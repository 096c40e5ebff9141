"""The benchmark matrix of noisy captures: meshes x motions x noise kinds x levels, with ground truth.

    .venv/bin/python bench/bench_matrix.py [--frames 24] [--vertices 1000] [--real] [--only KIND] [--markdown PATH]

Every cell is cleaned by the shipped ``sample_configs/mocap_denoise.toml``, untuned (QA metrics
off: the bench measures its own), and compared with the five families of per-vertex filters of
:mod:`mocapclean.filters` (Gaussian, Savitzky-Golay, zero-phase Butterworth, One Euro, temporal
bilateral), each swept over the settings of :data:`FILTER_SETTINGS` and tuned with the ground
truth. Per cell, one line for mocapclean and one for the most accurate setting of each family:

* ``err``: RMS vertex error to the clean motion over the input's;
* ``dist``: distortion ``sum_i E(clean_i, output_i)`` (Discrete Shells energy); for mocapclean also
  ``x`` its ratio to the least-distorted filter setting at least as accurate (``-`` when none is),
  for a family that ratio within the family;
* ``jit``: jitter (RMS second difference, :func:`mocapclean.clean.jitter`) out over in;
* ``area``, ``vol``: shrinkage, the mean over frames of the absolute relative change of the
  surface area and of the enclosed volume against the clean frame (the volume by the divergence
  theorem, ``sum_f a . (b x c) / 6`` about the clean frame's centroid: on a mesh that is not
  closed, like the horse, a well-defined signed quantity, not an enclosed volume);
* ``worst``: the largest per-frame error ratio to the input (1 or more: a frame made worse), and
  how far the frames without noise (between pops, before a splice) moved;
* for mocapclean ``unconv`` (frames not converged), ``jumps`` (frames whose acceleration exceeds
  1.05x the input's largest within 3 frames), ``rho`` (the restoring force chosen);
* a family's setting is marked ``[edge]`` when its strength parameter (Gaussian sigma, SG window,
  Butterworth cutoff, One Euro min_cutoff, bilateral sigma_t) is the smallest or largest swept.

Meshes: pymeshlab's cow, bunny and bone, coarsened to ``--vertices``, animated by a bend, twist and
sway (``demo_data``); Sumner's galloping horse (fast artist motion) from ``../shared/data/raw``
when present, and the horse without noise (the largest vertex move is printed). ``--real`` adds
the Vlasic samba and crane captures as they are (no ground truth: jitter, new jumps, and the shape
change ``sum_i E(input_i, output_i)`` over that of a Gaussian tuned to the same jitter).
Noise kinds: :data:`mocapclean.demo_data.BENCH_NOISE_KINDS` (the four of the tests and the splice
of two takes, ``corners``), at 0.2 % and 0.5 % of the diagonal. ``--markdown PATH`` writes one
table per noise kind and a table of medians, for ``docs/benchmarks.md``.

Time: about 4 minutes on the 2-core development VM with the defaults (24 frames, 1,000
vertices; the 40 cells' cleaning is most of it). Distortions are computed only where a
comparison needs them (each family's most accurate setting and the settings at least as accurate
as mocapclean): the energy of the 8,431-vertex horse costs half a second a setting.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)

# isort: split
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

#: ``(family, parameters)`` swept in every cell. One Euro's ``beta`` is given per diagonal per
#: second of speed and bilateral's ``sigma_r`` as a fraction of the diagonal: both are scaled to
#: each mesh (:func:`_scaled`); the cutoffs are at 24 fps (One Euro in Hz, Butterworth in cycles
#: per frame). The grids were chosen on wider sweeps to bracket each family's optimum on the
#: synthetic cells: the Gaussian's at sigma 0.4-1 (its 'nearest' ends bias the walking motion,
#: so it stays light), Savitzky-Golay's along a ridge of window against order (13/3 to 21/4),
#: Butterworth's at 0.07-0.14 cycles per frame, the bilateral's at sigma_t 0.6-0.8 with no range
#: limit. One Euro, causal, lags the walk by about ``1 / (2 pi cutoff)``: its best is 40 Hz at
#: 0.5 % noise and, below, the lightest setting (80 Hz, within 1 % of the identity on wider
#: sweeps). Where the input is best left nearly as it is (the galloping horse, corners) the best
#: settings are the lightest ones (SG 7/4 is there for the horse), marked ``[edge]``.
FILTER_SETTINGS = (
    [("gaussian", dict(sigma=s)) for s in (0.3, 0.4, 0.5, 0.6, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0)]
    + [
        ("savitzky_golay", dict(window=w, order=o))
        for o, windows in ((2, (11, 13, 15)), (3, (11, 13, 15, 17, 19)), (4, (7, 17, 19, 21, 23)))
        for w in windows
    ]
    + [("butterworth", dict(order=2, cutoff=c)) for c in (0.05, 0.07, 0.1, 0.14, 0.2, 0.28, 0.4)]
    + [("butterworth", dict(order=4, cutoff=c)) for c in (0.07, 0.1, 0.14)]
    + [("one_euro", dict(min_cutoff=m, beta=b)) for b in (0.0, 200.0) for m in (5.0, 10.0, 20.0, 40.0, 80.0)]
    + [("bilateral", dict(sigma_t=t, sigma_r=r)) for r in (0.01, math.inf) for t in (0.4, 0.6, 0.8, 1.0, 1.5)]
)
FAMILIES = ("gaussian", "savitzky_golay", "butterworth", "one_euro", "bilateral")
TITLES = {
    "gaussian": "Gaussian",
    "savitzky_golay": "Savitzky-Golay",
    "butterworth": "Butterworth",
    "one_euro": "One Euro",
    "bilateral": "bilateral",
}
#: The parameter that sets how much a family smooths, for the ``[edge]`` mark.
STRENGTH = {
    "gaussian": "sigma",
    "savitzky_golay": "window",
    "butterworth": "cutoff",
    "one_euro": "min_cutoff",
    "bilateral": "sigma_t",
}


def _scaled(parameters, diagonal):
    """The parameters of :data:`FILTER_SETTINGS` in the mesh's length unit."""
    out = dict(parameters)
    if "beta" in out:
        out["beta"] = out["beta"] / diagonal
    if "sigma_r" in out:
        out["sigma_r"] = out["sigma_r"] * diagonal
    return out


def _setting(parameters):
    return "/".join(f"{v:g}" for v in parameters.values())


def _at_edge(family, parameters, settings):
    values = [p[STRENGTH[family]] for f, p in settings if f == family]
    return parameters[STRENGTH[family]] in (min(values), max(values))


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


def _surface(points, faces, centres):
    """Per-frame surface area and signed volume ``sum_f a . (b x c) / 6`` about ``centres`` (T, 3)."""
    a, b, c = (points[:, faces[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=2).sum(axis=1)
    volume = np.einsum("tfk,tfk->t", a - centres[:, None, :], cross) / 6.0
    return area, volume


class _Cell:
    """One cell's clean motion, input and the measures every output gets."""

    def __init__(self, clean, faces, noisy):
        self.clean, self.faces, self.noisy = clean, faces, noisy
        self.elements = MeshTopology.from_triangles(faces, clean.shape[1]).elements
        self.diagonal = float(np.linalg.norm(np.ptp(clean[0], axis=0)))
        self.e_in = _frame_error(noisy, clean)
        self.rms_in = float(np.sqrt(np.mean(self.e_in**2)))
        # Frames without noise (between pops, before a splice) are judged by how far they moved.
        self.noisy_frames = self.e_in > 1e-6 * self.diagonal
        self.jitter_in = jitter(noisy, self.diagonal)
        self.centres = clean.mean(axis=1)
        self.area, self.volume = _surface(clean, faces, self.centres)

    def error(self, out):
        return float(np.sqrt(np.mean(_frame_error(out, self.clean) ** 2))) / self.rms_in

    def measure(self, out):
        e = _frame_error(out, self.clean)
        area, volume = _surface(out, self.faces, self.centres)
        return dict(
            err=float(np.sqrt(np.mean(e**2))) / self.rms_in,
            worst=float(np.max(e[self.noisy_frames] / self.e_in[self.noisy_frames])),
            still=float(np.max(e[~self.noisy_frames], initial=0.0)) / self.diagonal,
            jit=jitter(out, self.diagonal) / self.jitter_in,
            area=float(np.mean(np.abs(area - self.area) / self.area)),
            vol=float(np.mean(np.abs(volume - self.volume) / np.abs(self.volume))),
        )

    def distortion(self, out):
        return float(shells_energy(self.clean, out, self.elements).sum())


def _ratio(value):
    return "-" if value is None else "<0.01" if value < 0.005 else f"{value:.2f}"


def _line(name, m, distortion, ratio, extra=""):
    still = f" (clean frames moved {m['still']:.1e})" if m["still"] else ""
    ratio = f"{_ratio(ratio):>6s}"
    return (
        f"  {name:24s} err {m['err']:5.3f}  dist {distortion:8.2e} x {ratio}  jit {m['jit']:5.3f}  "
        f"area {100 * m['area']:5.2f} %  vol {100 * m['vol']:5.2f} %  worst {m['worst']:5.2f}{still}{extra}"
    )


def cell(label, clean, faces, kind, level):
    """Clean one cell, sweep the filters, print the lines and return the cell's record."""
    c = _Cell(clean, faces, demo_data.corrupt(clean, faces, kind, level, seed=7))
    settings = [(f, p) for f, p in FILTER_SETTINGS if f != "savitzky_golay" or p["window"] <= len(clean)]

    def run(i):
        family, parameters = settings[i]
        return FILTERS[family](c.noisy, **_scaled(parameters, c.diagonal))

    errors = [c.error(run(i)) for i in range(len(settings))]
    start = time.perf_counter()
    ours, result = _clean(c.noisy, MeshTopology.from_triangles(faces, clean.shape[1]))
    seconds = time.perf_counter() - start
    mine = c.measure(ours)
    distortion = c.distortion(ours)
    energies = {}

    def energy(i):
        if i not in energies:
            energies[i] = c.distortion(run(i))
        return energies[i]

    def ratio(indices):
        # Our distortion over the least-distorted of these settings that is at least as accurate.
        accurate = [i for i in indices if errors[i] <= mine["err"]]
        return distortion / min(energy(i) for i in accurate) if accurate else None

    record = dict(
        mesh=label,
        kind=kind,
        level=level,
        mocapclean=dict(mine, dist=distortion, ratio=ratio(range(len(settings)))),
        families={},
    )
    print(f"{label} {kind} {level:.3f} ({clean.shape[1]} vertices):", flush=True)
    print(
        _line(
            "mocapclean",
            mine,
            distortion,
            record["mocapclean"]["ratio"],
            f"  unconv {int((~result.converged).sum())}  jumps {new_jumps(ours, c.noisy).size}  "
            f"rho {result.choices['restore']:g}  {seconds:5.1f} s",
        ),
        flush=True,
    )
    for family in FAMILIES:
        members = [i for i, (f, _) in enumerate(settings) if f == family]
        best = min(members, key=lambda i: errors[i])
        parameters = settings[best][1]
        edge = _at_edge(family, parameters, settings)
        m = c.measure(run(best))
        record["families"][family] = dict(
            m, dist=energy(best), ratio=ratio(members), setting=_setting(parameters), edge=edge
        )
        name = f"{family} {_setting(parameters)}{' [edge]' if edge else ''}"
        print(_line(name, m, energy(best), record["families"][family]["ratio"]), flush=True)
    return record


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
    print(
        f"{name}: {len(points)} frames, {points.shape[1]} vertices: jitter out/in {j:.3f}, new jumps "
        f"{new_jumps(ours, points).size}, unconverged {int((~result.converged).sum())}, shape change vs Gaussian at "
        f"the same jitter {versus}, chosen {result.choices}, {seconds:.1f} s",
        flush=True,
    )


def markdown(records, path, seconds):
    """One table per noise kind (rows: cells; columns: mocapclean, then each family) and the medians."""
    lines = [
        f"Written by `bench/bench_matrix.py` ({seconds:.0f} s for the matrix). Per cell: `err` the RMS error",
        "to the clean motion over the input's; `dist` mocapclean's distortion (Discrete Shells energy from",
        "the clean frames) over that of the least-distorted setting at least as accurate, of all families",
        "(mocapclean's column) or of the family (`-`: none is as accurate); `worst` the largest per-frame",
        "error ratio; a family's `err` is its most accurate setting's, the setting in brackets (Gaussian",
        "sigma; Savitzky-Golay window/order; Butterworth order/cutoff in cycles per frame; One Euro",
        "min_cutoff Hz/beta per diagonal per second; bilateral sigma_t frames/sigma_r diagonals), `*`",
        "where it is the lightest or heaviest swept. `<0.01`: mocapclean's output is rigid frame by frame",
        "(it left the shapes as they are), the filters' is not.",
        "",
    ]
    header = (
        "| mesh | level | mocapclean err | dist | worst | " + " | ".join(f"{TITLES[f]} | dist" for f in FAMILIES) + " |"
    )
    rule = "|---|---:|---:|---:|---:|" + "---:|---:|" * len(FAMILIES)
    for kind in dict.fromkeys(r["kind"] for r in records):
        cells = [r for r in records if r["kind"] == kind]
        lines += [f"**{kind}**", "", header, rule]
        for r in cells:
            ours = r["mocapclean"]
            row = [
                r["mesh"],
                f"{100 * r['level']:.1f} %",
                f"{ours['err']:.3f}",
                _ratio(ours["ratio"]),
                f"{ours['worst']:.2f}",
            ]
            for family in FAMILIES:
                f = r["families"][family]
                row += [f"{f['err']:.3f} ({f['setting']}{'*' if f['edge'] else ''})", _ratio(f["ratio"])]
            lines.append("| " + " | ".join(row) + " |")
        wins = sum(r["mocapclean"]["err"] < min(f["err"] for f in r["families"].values()) for r in cells)
        lines += [
            "",
            f"mocapclean more accurate than every setting of every family in {wins} of {len(cells)} cells.",
            "",
        ]
    lines += [
        "**Medians over the synthetic cells of each kind** (cow, bunny, bone at both levels; the horse,",
        "whose fast motion reads as noise, is another regime: see its rows above): err and worst as above,",
        "jitter out over in, area and volume the mean absolute relative change against the clean frames,",
        "in % (the volume by the divergence theorem about the clean frame's centroid).",
        "",
        "| noise | method | err | worst | jitter | area % | volume % |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for kind in dict.fromkeys(r["kind"] for r in records):
        cells = [r for r in records if r["kind"] == kind and r["mesh"] != "horse"]
        if not cells:
            continue
        for name in ("mocapclean",) + FAMILIES:
            ms = [r["mocapclean"] if name == "mocapclean" else r["families"][name] for r in cells]
            med = {k: float(np.median([m[k] for m in ms])) for k in ("err", "worst", "jit", "area", "vol")}
            lines.append(
                f"| {kind} | {TITLES.get(name, name)} | {med['err']:.3f} | {med['worst']:.2f} | {med['jit']:.3f} | "
                f"{100 * med['area']:.3f} | {100 * med['vol']:.3f} |"
            )
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--vertices", type=int, default=1000)
    parser.add_argument("--real", action="store_true", help="also the real captures (slow)")
    parser.add_argument("--only", choices=demo_data.BENCH_NOISE_KINDS, default=None)
    parser.add_argument("--markdown", metavar="PATH", default=None, help="write the tables to PATH")
    args = parser.parse_args(argv)
    if args.frames < 11:
        parser.error("--frames must be at least 11 (the smallest Savitzky-Golay window swept)")
    kinds = (args.only,) if args.only else demo_data.BENCH_NOISE_KINDS
    start = time.perf_counter()
    records = []
    for name in ("cow", "bunny", "bone"):
        clean, faces = _synthetic(name, args.vertices, args.frames)
        for kind in kinds:
            for level in LEVELS:
                records.append(cell(name, clean, faces, kind, level))
    horse, faces = _horse(args.frames)
    if horse is None:
        print(f"horse gallop: not found under {RAW}, skipped")
    else:
        for kind in kinds:
            for level in LEVELS:
                records.append(cell("horse", horse, faces, kind, level))
        moved, _ = _clean(horse, MeshTopology.from_triangles(faces, horse.shape[1]))
        diagonal = float(np.linalg.norm(np.ptp(horse[0], axis=0)))
        print(
            f"horse without noise: largest vertex move {np.max(np.linalg.norm(moved - horse, axis=2)) / diagonal:.2e} "
            "of the diagonal (goal <= 1e-3)"
        )
    seconds = time.perf_counter() - start
    print(f"matrix {seconds:.0f} s")
    if args.markdown:
        markdown(records, args.markdown, seconds)
        print(f"tables written to {args.markdown}")
    if args.real:
        for name in ("vlasic2008_samba", "vlasic2008_crane"):
            real(name, 175)
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
