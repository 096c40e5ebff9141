"""Per-vertex error maps of a few frames: mocapclean against the best setting of each per-vertex filter.

    .venv/bin/python bench/figure_error_maps.py [--output docs/figures/error_maps.png]
        [--mesh bunny|cow] [--kind white] [--level 0.005] [--frames 0 2 12]

One cell of the benchmark matrix (``bench/bench_matrix.py``): the synthetic mesh coarsened to 1,000
vertices and animated over 24 frames, corrupted by ``demo_data.corrupt(..., seed=7)``, cleaned by
the shipped ``sample_configs/mocap_denoise.toml`` untuned, and filtered by every setting of
``bench_matrix.FILTER_SETTINGS``; each family is shown at its most accurate setting (RMS error to
the clean motion, tuned with the ground truth as the matrix tunes it). One row per method, one
column per frame (by default the first, where the filters' ends show, the third and the middle
one): the mesh from a fixed view, each triangle coloured by the mean error of its vertices to the
clean frame in % of the bounding-box diagonal, on one colour scale for all panels, with the frame's
RMS error in its corner. A row's title gives the whole clip's RMS error (in % of the diagonal and
over the input's) and its distortion ``sum_i E(clean_i, output_i)`` (Discrete Shells energy, the
matrix's ``dist``); the numbers are printed too, with the matrix's area and volume change.
Deterministic (the noise is seeded); seconds.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import mocapclean  # noqa: F401  (first: it sets the BLAS threads before numpy loads)

# isort: split
import matplotlib
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.collections import PolyCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from mocapclean import demo_data
from mocapclean.energy import MeshTopology
from mocapclean.filters import FILTERS

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_matrix import FAMILIES, FILTER_SETTINGS, REPO, TITLES, _Cell, _clean, _scaled, _setting, _synthetic

#: The matrix's default cell size.
FRAMES, VERTICES = 24, 1000
#: Camera per mesh: degrees about the vertical (the meshes' y axis) from a view along -z, then of elevation.
VIEWS = {"bunny": (0.0, 15.0), "cow": (-60.0, 20.0)}
#: Inches: a panel's width, a row title's height, the margins above and right (the colour bar).
PANEL, TITLE, TOP, SIDE = 1.5, 0.3, 0.7, 1.0


def best_filters(cell):
    """Each family's most accurate setting on ``cell``: ``{family: (parameters, output (T, n, 3))}``."""
    best = {}
    for family in FAMILIES:
        settings = [p for f, p in FILTER_SETTINGS if f == family and p.get("window", 0) <= len(cell.clean)]
        outputs = [FILTERS[family](cell.noisy, **_scaled(p, cell.diagonal)) for p in settings]
        i = int(np.argmin([cell.error(out) for out in outputs]))
        best[family] = settings[i], outputs[i]
    return best


def camera(azimuth, elevation):
    """A fixed view (3, 3): rows screen x, screen y and depth (towards the viewer), angles in degrees."""
    a, e = np.radians(azimuth), np.radians(elevation)
    turn = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(e), -np.sin(e)], [0.0, np.sin(e), np.cos(e)]])
    return tilt @ turn


def draw(ax, points, faces, values, view, centre, box, norm, cmap):
    """The mesh's triangles, back to front (painter's order), coloured by ``values`` (m,)."""
    projected = (points - centre) @ view.T
    triangles = projected[faces]
    order = np.argsort(triangles[:, :, 2].mean(axis=1))
    ax.add_collection(
        PolyCollection(
            triangles[order, :, :2], facecolors=cmap(norm(values[order])), edgecolors="none", antialiased=False
        )
    )
    ax.set_xlim(box[0, 0], box[1, 0])
    ax.set_ylim(box[0, 1], box[1, 1])
    ax.set_aspect("equal")
    ax.axis("off")


def methods(mesh, kind, level):
    """The cell and its rows ``[(name, points (T, n, 3))]``: input, mocapclean, each family's best."""
    clean, faces = _synthetic(mesh, VERTICES, FRAMES)
    cell = _Cell(clean, faces, demo_data.corrupt(clean, faces, kind, level, seed=7))
    ours, _ = _clean(cell.noisy, MeshTopology.from_triangles(faces, clean.shape[1]))
    rows = [("input", cell.noisy), ("mocapclean", ours)]
    rows += [(f"{TITLES[f]} {_setting(p)}", out) for f, (p, out) in best_filters(cell).items()]
    return cell, rows


def render(cell, rows, frames, view, heading):
    """The figure: a row per method, a column per frame, a shared colour bar; prints each row's numbers."""
    clean, faces = cell.clean, cell.faces
    # Per-vertex error (T, n) in % of the diagonal; a triangle shows the mean of its vertices'.
    errors = [100 * np.linalg.norm(out - clean, axis=2) / cell.diagonal for _, out in rows]
    face_errors = [e[frames][:, faces].mean(axis=2) for e in errors]
    norm = Normalize(0.0, float(np.quantile(np.concatenate(face_errors), 0.95)))
    # Few colour levels: the steps read off the bar, and the PNG stays small.
    cmap = matplotlib.colormaps["inferno"].resampled(16)
    centres = clean.mean(axis=1)
    # One window about each frame's centroid (the body walks), around every shown frame.
    projected = ((clean[frames] - centres[frames, None]) @ view.T)[..., :2]
    box = np.stack([projected.min(axis=(0, 1)), projected.max(axis=(0, 1))])
    box += 0.03 * np.ptp(box, axis=0) * np.array([[-1.0], [1.0]])

    height = PANEL * np.ptp(box[:, 1]) / np.ptp(box[:, 0])
    size = np.array([len(frames) * PANEL + SIDE, len(rows) * (height + TITLE) + TOP])
    figure = Figure(figsize=size, dpi=100)
    grid = figure.add_gridspec(
        len(rows),
        len(frames),
        left=0.1 / size[0],
        right=(len(frames) * PANEL + 0.1) / size[0],
        bottom=0.05 / size[1],
        top=1 - TOP / size[1],
        hspace=TITLE / height,
        wspace=0.0,
    )
    for r, ((name, out), e, shown) in enumerate(zip(rows, errors, face_errors)):
        rms = 100 * cell.error(out) * cell.rms_in / cell.diagonal
        distortion = cell.distortion(out)
        frame_rms = np.sqrt(np.mean(e[frames] ** 2, axis=1))
        shrink = cell.measure(out)
        print(
            f"  {name:22s} RMS error {rms:.3f} % ({cell.error(out):.3f} of the input's), distortion {distortion:.3g},"
            f" frames shown {', '.join(f'{x:.3f}' for x in frame_rms)} %, area {100 * shrink['area']:.2f} %,"
            f" volume {100 * shrink['vol']:.2f} %"
        )
        for c, t in enumerate(frames):
            ax = figure.add_subplot(grid[r, c])
            draw(ax, out[t], faces, shown[c], view, centres[t], box, norm, cmap)
            ax.text(0.98, 0.0, f"{frame_rms[c]:.2f} %", transform=ax.transAxes, ha="right", fontsize=7)
            if r == 0:
                ax.text(0.5, 1.0 + TITLE / height, f"frame {t}", transform=ax.transAxes, ha="center", fontsize=9)
            if c == 0:
                ax.set_title(
                    f"{name}: error {rms:.2f} % ({cell.error(out):.2f}x input), distortion {distortion:,.0f}",
                    loc="left",
                    fontsize=7.5,
                    pad=2,
                )
    bar = figure.colorbar(
        ScalarMappable(norm, cmap),
        cax=figure.add_axes((1 - (SIDE - 0.25) / size[0], 0.25, 0.12 / size[0], 0.5)),
        extend="max",
    )
    bar.set_label("vertex error, % of the bounding-box diagonal", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    figure.suptitle(heading, x=0.1 / size[0], y=1 - 0.08 / size[1], ha="left", va="top", fontsize=9)
    return figure


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", default=str(REPO / "docs" / "figures" / "error_maps.png"), help="PNG to write")
    parser.add_argument("--mesh", choices=tuple(VIEWS), default="bunny")
    parser.add_argument("--kind", choices=demo_data.BENCH_NOISE_KINDS, default="white")
    parser.add_argument("--level", type=float, default=0.005, help="noise, a fraction of the diagonal")
    parser.add_argument("--frames", type=int, nargs="+", default=[0, 2, 12], help=f"frames shown (of {FRAMES})")
    args = parser.parse_args(argv)
    if not all(0 <= t < FRAMES for t in args.frames):
        parser.error(f"--frames must lie in 0..{FRAMES - 1}")
    cell, rows = methods(args.mesh, args.kind, args.level)
    heading = f"{args.mesh}, {args.kind} noise {100 * args.level:g} % of the diagonal: error to the clean frame"
    print(f"{heading}, frames {', '.join(map(str, args.frames))}:")
    figure = render(cell, rows, args.frames, camera(*VIEWS[args.mesh]), heading)
    output = pathlib.Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output, dpi=100, pil_kwargs={"optimize": True})
    print(f"written {output} ({output.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
