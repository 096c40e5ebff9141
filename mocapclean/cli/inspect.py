"""``mocapclean inspect``: list the animated meshes of a cache and whether each can be cleaned.

Exit 0 when at least one mesh can be cleaned; 1 when the file is bad or none can (the reason
on one stderr line, after the listing).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from mocapclean import __version__
from mocapclean.cli.options import FILE
from mocapclean.errors import MeshError

#: Samples read at once by ``--verify`` (bounds memory on long captures).
VERIFY_WINDOW = 256


@dataclass(frozen=True)
class InspectConfig:
    """Options of ``mocapclean inspect``.

    Attributes
    ----------
    path : pathlib.Path
        The cache to list (USD or Alembic).
    as_json : bool
        Print a JSON document instead of the human listing.
    verify : bool
        Also read every point sample (the whole cache), checking vertex counts and NaN/inf.
    output : pathlib.Path or None
        Write the JSON document to this file (atomically) instead of printing.
    prims : tuple of str
        Only these meshes (prim paths or Alembic object names); default all.
    """

    path: Path
    prims: tuple[str, ...] = ()
    as_json: bool = False
    verify: bool = False
    output: Path | None = None


@click.command(name="inspect")
@click.argument("path", type=FILE)
@click.option(
    "--prim", "prims", multiple=True, metavar="PRIM", help="Only this mesh (repeatable); an unknown prim is an error."
)
@click.option("--json", "as_json", is_flag=True, help="Print a JSON document instead of the listing.")
@click.option(
    "--verify",
    is_flag=True,
    help="Also read every point sample: catches vertex counts that change and NaN/inf points (reads the whole cache).",
)
@click.option(
    "-o",
    "--output",
    type=FILE,
    default=None,
    help="Write the JSON document to FILE (atomically) instead of printing it.",
)
def command(path: Path, prims: tuple[str, ...], as_json: bool, verify: bool, output: Path | None) -> None:
    """List every animated mesh of PATH (.usd/.usda/.usdc/.usdz/.abc): vertex and face counts,
    polygon sizes, frame range, fps, constant topology, and whether it can be cleaned.

    Exits 1 when no mesh can be cleaned.
    """
    run(InspectConfig(path=path, prims=prims, as_json=as_json, verify=verify, output=output))


def run(config: InspectConfig) -> dict:
    """Inspect ``config.path``, print (or write) the result, and return the JSON document.

    Raises
    ------
    InputError, MissingExtraError, OutputError
        A bad file or output path.
    MeshError
        When no mesh can be cleaned (after the listing was printed or written).
    """
    from mocapclean import io
    from mocapclean.io import checks

    if config.output is not None:
        checks.check_outputs([config.output], io.files_read(config.path))
    info = io.read_info(config.path)
    if config.prims:
        info = dataclasses.replace(info, meshes=tuple(info.mesh(prim) for prim in config.prims))
    if config.verify:
        info = dataclasses.replace(info, meshes=tuple(_verified(config.path, mesh) for mesh in info.meshes))
    document = _document(info, config.verify)
    if config.output is not None:
        with io.atomic_output(config.output) as tmp:
            tmp.write_text(json.dumps(document, indent=2) + "\n")
    elif config.as_json:
        click.echo(json.dumps(document, indent=2))
    else:
        click.echo(_listing(info, config.verify))
    info.cleanable_meshes()
    return document


def _verified(path: Path, mesh):
    """``mesh`` with the first problem found by reading all of its samples added."""
    from mocapclean import io

    if not mesh.cleanable:
        return mesh
    for start in range(0, mesh.times.size, VERIFY_WINDOW):
        window = mesh.times[start : start + VERIFY_WINDOW]
        try:
            io.read_points(path, mesh.prim, window, n_vertices=mesh.n_vertices)
        except MeshError as error:
            problem = str(error).removeprefix(f"{path}: {mesh.prim}: ")
            return dataclasses.replace(mesh, problems=mesh.problems + (problem,))
    return mesh


def _verdict(mesh) -> str:
    if mesh.problems:
        return f"not cleanable: {mesh.problems[0]}" + (
            f" (and {len(mesh.problems) - 1} more)" if len(mesh.problems) > 1 else ""
        )
    return "cleanable"


def _document(info, verified: bool) -> dict:
    return {
        "mocapclean_version": __version__,
        "path": info.path,
        "format": info.format,
        "fingerprint": info.fingerprint,
        "time_codes_per_second": info.time_codes_per_second,
        "frames_per_second": info.frames_per_second,
        "start_time": info.start_time,
        "end_time": info.end_time,
        "up_axis": info.up_axis,
        "meters_per_unit": info.meters_per_unit,
        "cleanable": any(mesh.cleanable for mesh in info.meshes),
        # Whether every point sample was read (vertex counts and NaN/inf checked), or only the first and last.
        "verified": verified,
        "meshes": [
            {
                "prim": mesh.prim,
                "n_vertices": mesh.n_vertices,
                "n_faces": mesh.n_faces,
                "polygon_sizes": list(mesh.polygon_sizes),
                "first_time": mesh.frame_range[0],
                "last_time": mesh.frame_range[1],
                "n_samples": int(mesh.times.size),
                "subframe_samples": bool(np.any(mesh.times != np.round(mesh.times))),
                "constant_topology": mesh.constant_topology,
                "cleanable": mesh.cleanable,
                "problems": list(mesh.problems),
                "verdict": _verdict(mesh),
            }
            for mesh in info.meshes
        ],
        "skipped": list(info.skipped),
    }


def _listing(info, verified: bool) -> str:
    units = (
        f", up {info.up_axis}, {info.meters_per_unit:g} m/unit"
        if info.up_axis is not None
        else ", up axis and units not stored"
    )
    lines = [
        (
            f"{info.path}  ({info.format}, {info.frames_per_second:g} fps, {info.time_codes_per_second:g} time "
            f"codes/s, time codes {info.start_time:g}..{info.end_time:g}{units})"
        ),
        f"  sha256 {info.fingerprint}",
    ]
    for mesh in info.meshes:
        first, last = mesh.frame_range
        subframe = ", sub-frame" if np.any(mesh.times != np.round(mesh.times)) else ""
        lines += [
            "",
            mesh.prim,
            (
                f"  {mesh.n_vertices} vertices, {mesh.n_faces} faces, polygon sizes "
                f"{', '.join(map(str, mesh.polygon_sizes)) or 'none'}"
            ),
            (
                f"  frames {first:g}..{last:g} ({mesh.times.size} samples{subframe}), "
                f"topology {'constant' if mesh.constant_topology else 'changes'}"
            ),
            f"  {_verdict(mesh)}",
        ]
        if verified and mesh.cleanable:
            lines.append(
                f"  verified: all {mesh.times.size} samples read, {mesh.n_vertices} vertices each, no NaN or "
                "infinite point"
            )
    if not info.meshes:
        lines += ["", "no animated mesh"]
    if info.skipped:
        lines += ["", "skipped:"] + [f"  {note}" for note in info.skipped]
    return "\n".join(lines)
