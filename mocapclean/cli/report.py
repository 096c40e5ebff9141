"""``mocapclean report``: render QA reports people can look at, from the JSON reports of ``clean``.

For each report (a shot) and each of its meshes: the QA plots (PNG), an EXR heat map of per-vertex
values (displacement, local deformation energy in and out; rows frames, columns vertices) and its
PNG preview, and one self-contained HTML page per shot. With several reports, an index page too.
The per-vertex values are computed from the input and the cleaned layer that the report names;
the input must still be the file the report was made from (its sha256).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import click
import numpy as np

from mocapclean.cli.options import NOT_A_DIRECTORY, output_directory_option, quiet_option

__all__ = [
    "command",
    "render_reports",
    "render_shot",
    "shot_sources",
    "mesh_values",
    "shot_name",
    "qa_layer_meshes",
    "frame_status",
]


@click.command(name="report")
@click.argument("reports", metavar="REPORT.json...", nargs=-1, required=True, type=NOT_A_DIRECTORY)
@output_directory_option("Directory for the pages, plots and heat maps (created if missing).")
@quiet_option
def command(reports, directory: Path, quiet: bool) -> None:
    """Render QA pages, plots and EXR heat maps of the JSON reports of `mocapclean clean`.

    Prints each page and its meshes' verdict lines. Exit codes: 0 written (whatever the verdicts),
    1 bad input (a missing file, an input changed since the report).
    """
    from mocapclean.cli.progress import Progress

    with Progress(0, quiet=quiet) as progress:
        for page, verdicts in render_reports(list(reports), directory, progress=progress):
            click.echo(f"{page}" + "".join(f"\n  {line}" for line in verdicts))


def shot_name(report_path: Path) -> str:
    """A shot's name: its report's file name without ``.report.json`` (or ``.json``)."""
    name = Path(report_path).name
    for suffix in (".report.json", ".json"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def render_reports(report_paths: list[Path], directory: Path, *, progress) -> list[tuple[Path, list[str]]]:
    """Render every report into ``directory``; with several, also ``index.html``.

    Returns
    -------
    list of (pathlib.Path, list of str)
        The pages written (shot pages, then the index) and the verdict lines of each shot's meshes
        (none for the index).

    Raises
    ------
    InputError
        An unreadable report, two reports of the same shot name, or a missing or changed input.
    """
    from mocapclean.errors import InputError
    from mocapclean.report import html
    from mocapclean.report.json import read_report

    names = [shot_name(path) for path in report_paths]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise InputError(f"{repeated[0]}: several reports of this shot name; render them into different directories")
    directory.mkdir(parents=True, exist_ok=True)
    pages, rows = [], []
    for k, (path, name) in enumerate(zip(report_paths, names)):
        progress.log(f"QA shot {k + 1}/{len(report_paths)}: {path}")
        report = read_report(path)
        sources = shot_sources(report, path)
        values = {
            mesh["prim"]: mesh_values(sources, mesh, energies=mesh["summary"]["qa"] != "none", progress=progress)
            for mesh in report["meshes"]
        }
        page = render_shot(report, path, name, directory, values, progress=progress)
        pages.append((page, [mesh["verdict"]["line"] for mesh in report["meshes"]]))
        rows.append(html.shot_row(report, name, page.name))
    if len(report_paths) > 1:
        index = html.write_page(directory / "index.html", html.index_page(rows))
        pages.append((index, []))
        progress.log(f"QA index: {index}")
    return pages


def _located(recorded: str, report_path: Path, what: str) -> Path:
    """A file the report names: as recorded (absolute, or relative to the working directory), else
    relative to the report's directory."""
    from mocapclean.errors import InputError

    path = Path(recorded)
    for candidate in (path, Path(report_path).parent / path):
        if candidate.is_file():
            return candidate
    raise InputError(f"{report_path}: the {what} {recorded} it names is missing (looked here and next to the report)")


def shot_sources(report: dict, report_path: Path) -> tuple[Path, Path, object]:
    """The input, the cleaned layer and the input's :class:`~mocapclean.io.CacheInfo`, for a report.

    Files are found as recorded, else next to the report. The input's sha256 (read once, by
    :func:`mocapclean.io.read_info`) must be the report's.

    Raises
    ------
    InputError
        A missing file, a report without a cleaned layer, or an input changed since the report.
    """
    from mocapclean import io
    from mocapclean.errors import InputError

    source = _located(report["input"]["path"], report_path, "input")
    if report["output"]["path"] is None:
        raise InputError(f"{report_path}: the report names no cleaned layer")
    cleaned = _located(report["output"]["path"], report_path, "cleaned layer")
    info = io.read_info(source)
    expected = report["input"]["fingerprint"]
    if expected is not None and info.fingerprint != expected:
        raise InputError(
            f"{source}: its sha256 is not the one in {report_path} ({expected[:12]}...): "
            "the input changed since it was cleaned"
        )
    return source, cleaned, info


def mesh_values(sources: tuple, mesh: dict, *, energies: bool, progress, cleaned_points: np.ndarray | None = None):
    """Per-vertex values (:class:`mocapclean.report.vertex.VertexValues`) of one mesh of a report.

    Parameters
    ----------
    sources : tuple
        :func:`shot_sources` of the report.
    mesh : dict
        One of ``report["meshes"]``.
    energies : bool
        Also the local energies (not for ``--qa none``).
    progress : object
        With ``log(message)``: phase lines with an ETA.
    cleaned_points : (T, n, 3) array, optional
        The cleaned frames when they are in memory (``clean --qa``); read from the layer otherwise.
    """
    from mocapclean import io
    from mocapclean.energy import MeshTopology
    from mocapclean.report.vertex import vertex_values

    source, cleaned, cache = sources
    prim = mesh["prim"]
    times = np.array([frame["time"] for frame in mesh["frames"]])
    info = cache.mesh(prim)
    topology = MeshTopology.from_polygons(info.face_vertex_counts, info.face_vertex_indices, info.n_vertices)
    if cleaned_points is None:
        cleaned_points = io.read_cleaned_points(source, cleaned, prim, times).astype(np.float32)
    clock = time.perf_counter()

    def step(done, total):
        elapsed = time.perf_counter() - clock
        progress.log(
            f"{prim} QA per-vertex values: frames {done}/{total} in {elapsed:.1f}s, "
            f"ETA {elapsed / done * (total - done):.0f}s"
        )

    return vertex_values(
        lambda a, b: io.read_points(source, prim, times[a:b], n_vertices=info.n_vertices),
        lambda a, b: cleaned_points[a:b],
        times.size,
        topology,
        energies=energies,
        progress=step,
    )


def render_shot(report: dict, report_path: Path, name: str, directory: Path, values: dict, *, progress) -> Path:
    """Write the plots, heat maps and page of one shot; return the page.

    Files: ``DIR/NAME.html`` and, per mesh, ``DIR/NAME/MESH.plots.png``, ``MESH.heatmap.exr`` and
    ``MESH.heatmap.png`` (``MESH`` is the prim path with ``/`` as ``_``).
    """
    from mocapclean import io
    from mocapclean.io import checks
    from mocapclean.report import html, plots

    folder = directory / name
    folder.mkdir(parents=True, exist_ok=True)
    inputs = [report_path, Path(report["input"]["path"]), Path(report["output"]["path"])]
    assets: dict[str, dict] = {}
    for mesh in report["meshes"]:
        prim, clock = mesh["prim"], time.perf_counter()
        slug = prim.strip("/").replace("/", "_") or "mesh"
        paths = {kind: folder / f"{slug}.{kind}" for kind in ("plots.png", "heatmap.exr", "heatmap.png")}
        for path in paths.values():
            checks.refuse_overwrite(path, inputs)
        value = values[prim]
        times = [frame["time"] for frame in mesh["frames"]]
        io.write_heatmap(
            paths["heatmap.exr"],
            {"displacement": value.displacement, "energy_in": value.energy_in, "energy_out": value.energy_out},
            _exr_metadata(report, mesh),
        )
        assets[prim] = {
            "plots": plots.qa_figure_png(mesh),
            "heatmap": plots.heatmap_png(
                value.displacement,
                np.array(times),
                title=f"{prim}: displacement",
                label="|cleaned - input| (scene units)",
            ),
            "exr": f"{name}/{paths['heatmap.exr'].name}",
        }
        plots.write_png(paths["plots.png"], assets[prim]["plots"])
        plots.write_png(paths["heatmap.png"], assets[prim]["heatmap"])
        progress.log(f"{prim} QA heat map, plots: {folder} in {time.perf_counter() - clock:.1f}s")
    page = directory / f"{name}.html"
    checks.refuse_overwrite(page, inputs)
    html.write_page(page, html.shot_page(report, name, assets))
    progress.log(f"QA page: {page}")
    return page


def _exr_metadata(report: dict, mesh: dict) -> dict:
    times = [frame["time"] for frame in mesh["frames"]]
    return {
        "mocapclean:prim": mesh["prim"],
        "mocapclean:input": report["input"]["path"],
        "mocapclean:inputSha256": str(report["input"]["fingerprint"]),
        "mocapclean:cleanedLayer": report["output"]["path"],
        "mocapclean:frameRange": json.dumps([times[0], times[-1]]),
        "mocapclean:timeCodes": json.dumps(times),
        "mocapclean:vertexOrder": f"column k is point k of {mesh['prim']} (the order of its points attribute), "
        f"{mesh['summary']['n_vertices']} columns; row i is time code i of mocapclean:timeCodes",
        "mocapclean:channels": "displacement: |cleaned - input| (scene units); energy_in, energy_out: the vertex's "
        "share of E(x_i, x_i+1) of the input and of the cleaned layer (NaN on the last frame)",
    }


def qa_layer_meshes(report: dict, values: dict) -> dict:
    """The ``meshes`` argument of :func:`mocapclean.io.write_qa_layer`: per prim, times, displacement, colours."""
    from mocapclean.report.vertex import heat_colors

    meshes = {}
    for mesh in report["meshes"]:
        displacement = values[mesh["prim"]].displacement
        times = np.array([frame["time"] for frame in mesh["frames"]])
        meshes[mesh["prim"]] = (times, displacement, heat_colors(displacement, float(displacement.max())))
    return meshes


def frame_status(report: dict) -> dict:
    """Per prim, its failed and flagged frames and verdict, for the layers' ``customLayerData``."""
    return {
        mesh["prim"]: {
            "not_converged": mesh["summary"]["not_converged_times"],
            **mesh["summary"]["flagged_times"],
            "verdict": "PASS" if mesh["verdict"]["passed"] else "FAIL",
        }
        for mesh in report["meshes"]
    }
