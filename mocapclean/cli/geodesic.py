"""``mocapclean geodesic``: a discrete geodesic (an elastic in-between) between two poses.

Poses come from frames of a USD/Alembic cache (``--from``/``--to``) or from mesh files
(``.ply``/``.obj``/``.off``, one pose each, same connectivity): ``INPUT`` is the first pose and
``--to-file`` the second. The result is a new animated USD mesh, or with ``--layer`` a USD layer
of the source mesh's points over the frame range ``--from..--to``, holding the source's samples
outside it (so that, composed over the source, the rest of the shot plays as before). The in-betweens are written
rigidly placed so that what the two poses share stays put
(:func:`~mocapclean.geodesic.placement.placed_inbetweens`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import click

from mocapclean.cli import FILE
from mocapclean.config import DEFAULT_GHOST_VERTICES
from mocapclean.errors import InputError, QualityWarning

_MESH_FILES = (".ply", ".obj", ".off")


@dataclass(frozen=True)
class GeodesicConfig:
    """Options of ``mocapclean geodesic``.

    Attributes
    ----------
    input : pathlib.Path
        A cache (with ``start``/``end`` frames) or a mesh file (the first pose).
    output : pathlib.Path
        ``.usda``/``.usdc``/``.usd``.
    shapes : int
        Shapes of the geodesic, ends included.
    start, end : float or None
        Time codes of the two poses in a cache.
    to_file : pathlib.Path or None
        Mesh file (or cache, with ``end``) of the second pose.
    prim : str or None
        Mesh of the cache (default: the only cleanable one).
    averaging : {'asymmetric', 'symmetric'}
    basis_size : int
    insert : int
    full_order : bool
    method : {'newton', 'flow'}
        Solve each level's fixed point directly (default) or run the flow to it.
    energy : {'auto', 'full', 'ghost', 'cubature'}
        Evaluate the reduced solver on all elements, on a ghost mesh of ``ghost_vertices``
        vertices, or on cubature elements fitted to this geodesic (faster, but approximate:
        docs/method.md); ``auto`` (default): the ghost mesh above 5,000 vertices, all
        elements below.
    ghost_vertices : int
        Wanted vertices of the ghost mesh.
    layer : bool
        Write a layer over the source frame range instead of a new animation.
    fps : float or None
        Of a new animation; None for the cache's (24 for mesh files).
    """

    input: Path
    output: Path
    shapes: int
    start: float | None = None
    end: float | None = None
    to_file: Path | None = None
    prim: str | None = None
    averaging: str = "asymmetric"
    basis_size: int = 14
    insert: int = 2
    full_order: bool = False
    method: str = "newton"
    energy: str = "auto"
    ghost_vertices: int = DEFAULT_GHOST_VERTICES
    layer: bool = False
    fps: float | None = None


def load_pose(path: Path, frame: float | None, prim: str | None):
    """One pose ``(n, 3)`` and its polygons ``(counts, indices)`` from a mesh file or a cache frame."""
    import numpy as np

    if path.suffix.lower() in _MESH_FILES:
        if frame is not None:
            raise InputError(f"{path}: a mesh file holds one pose; --from/--to pick frames of a cache")
        from mocapclean.io.mesh_files import read_mesh_file

        points, faces = read_mesh_file(path)
        return points, (np.full(len(faces), 3, dtype=np.int64), faces.reshape(-1)), None
    from mocapclean import io

    if frame is None:
        raise InputError(f"{path}: a cache needs a frame (--from / --to)")
    info = io.read_info(path)
    mesh = info.mesh(prim) if prim else _only_mesh(info)
    points = io.read_points(path, mesh.prim, np.array([frame], dtype=np.float64), n_vertices=mesh.n_vertices)[0]
    return points, (mesh.face_vertex_counts, mesh.face_vertex_indices), mesh.prim


def _only_mesh(info):
    meshes = info.cleanable_meshes()
    if len(meshes) != 1:
        raise InputError(f"{info.path}: {len(meshes)} cleanable meshes; choose one with --prim")
    return meshes[0]


def topology_of(polygons, n_vertices: int):
    from mocapclean.energy import MeshTopology

    counts, indices = polygons
    return MeshTopology.from_polygons(counts, indices, n_vertices)


def same_mesh(polygons, other, n_a: int, n_b: int, where: str) -> None:
    import numpy as np

    if n_a != n_b or not (np.array_equal(polygons[0], other[0]) and np.array_equal(polygons[1], other[1])):
        raise InputError(f"{where}: the poses do not share one mesh ({n_a} and {n_b} vertices, or other polygons)")


#: The elements the reduced solves evaluate (shared with ``mocapclean bezier``).
energy_option = click.option(
    "--energy",
    type=click.Choice(["auto", "full", "ghost", "cubature"]),
    default="auto",
    show_default=True,
    help="Reduced solves on all mesh elements, a ghost mesh, or cubature elements fitted to the geodesic "
    "(approximate); auto: the ghost mesh above 5,000 vertices.",
)
ghost_option = click.option(
    "--ghost-vertices",
    type=click.IntRange(min=4),
    default=DEFAULT_GHOST_VERTICES,
    show_default=True,
    help="Wanted vertices of the ghost mesh.",
)


@click.command(name="geodesic")
@click.argument("input", type=FILE)
@click.option("--from", "start", type=float, default=None, help="Time code of the first pose in a cache.")
@click.option("--to", "end", type=float, default=None, help="Time code of the second pose (in INPUT, or in --to-file).")
@click.option("--to-file", type=FILE, default=None, help="Mesh file or cache of the second pose.")
@click.option("--shapes", type=click.IntRange(min=2), required=True, help="Shapes of the geodesic, ends included.")
@click.option("-o", "--output", type=FILE, required=True, help="USD file to write.")
@click.option("--prim", default=None, help="Mesh of the cache (default: the only cleanable one).")
@click.option(
    "--averaging",
    type=click.Choice(["asymmetric", "symmetric"]),
    default="asymmetric",
    show_default=True,
    help="Elastic averaging (10) or (1) of the flow.",
)
@click.option(
    "--basis-size", type=click.IntRange(min=1), default=14, show_default=True, help="Dimension of the reduced space."
)
@click.option(
    "--insert",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Most shapes inserted per pair and level.",
)
@click.option("--full-order", is_flag=True, help="Solve on all vertex coordinates (slow; the reference).")
@click.option(
    "--method",
    type=click.Choice(["newton", "flow"]),
    default="newton",
    show_default=True,
    help="Solve for the flow's limit directly (Gauss-Newton) or run the flow to it.",
)
@energy_option
@ghost_option
@click.option(
    "--layer", is_flag=True, help="Write a layer over the source's frames --from..--to instead of a new animation."
)
@click.option(
    "--fps", type=float, default=None, help="Frame rate of a new animation (default: the cache's; 24 for mesh files)."
)
def command(
    input,
    start,
    end,
    to_file,
    shapes,
    output,
    prim,
    averaging,
    basis_size,
    insert,
    full_order,
    method,
    energy,
    ghost_vertices,
    layer,
    fps,
) -> None:
    """Compute the discrete geodesic with SHAPES shapes from one pose of INPUT to another and write it.

    Exits 3 (after writing) when the flow did not meet its stopping rule.
    """
    run(
        GeodesicConfig(
            input=input,
            output=output,
            shapes=shapes,
            start=start,
            end=end,
            to_file=to_file,
            prim=prim,
            averaging=averaging,
            basis_size=basis_size,
            insert=insert,
            full_order=full_order,
            method=method,
            energy=energy,
            ghost_vertices=ghost_vertices,
            layer=layer,
            fps=fps,
        )
    )


def run(config: GeodesicConfig):
    """Compute and write the geodesic of ``config``; return the :class:`GeodesicResult`."""
    import numpy as np

    from mocapclean import io
    from mocapclean.io import checks

    check_output(config.output, config.input if config.layer else None)
    inputs = [config.input] + ([config.to_file] if config.to_file else [])
    checks.check_outputs([config.output], [file for path in inputs for file in io.files_read(path)])
    first, polygons, prim = load_pose(config.input, config.start, config.prim)
    if config.to_file is not None:
        last, other, _ = load_pose(config.to_file, config.end, config.prim)
        same_mesh(polygons, other, len(first), len(last), str(config.to_file))
    elif config.end is not None and prim is not None:
        if config.end == config.start:
            raise InputError(
                f"{config.input}: --from and --to are both {config.start:g}: a geodesic joins two different poses"
            )
        last, _, _ = load_pose(config.input, config.end, prim)
    else:
        raise InputError("the second pose: give --to FRAME (a cache) or --to-file FILE")
    if config.layer and (prim is None or config.to_file is not None):
        raise InputError("--layer writes over the frames --from..--to of one cache: give a cache and --to")
    from mocapclean.geodesic.geodesic import geodesic
    from mocapclean.geodesic.subspace import geodesic_subspace

    topology = topology_of(polygons, len(first))
    basis = (
        None
        if config.full_order
        else geodesic_subspace(np.stack([first, last]), topology, size=config.basis_size, averaging=config.averaging)
    )
    result = geodesic(
        first,
        last,
        topology=topology,
        shapes=config.shapes,
        basis=basis,
        full_order=config.full_order,
        method=config.method,
        averaging=config.averaging,
        insert=config.insert,
        energy=config.energy,
        ghost_vertices=config.ghost_vertices,
        # The averagings leave each in-between's rigid placement free: what the poses share stays put.
        placed=True,
    )
    provenance = {
        "command": "geodesic",
        "input": str(config.input),
        "to_file": str(config.to_file or ""),
        "from": config.start,
        "to": config.end,
        "shapes": config.shapes,
        "averaging": config.averaging,
        "basis_size": result.dim,
        "insert": config.insert,
        "full_order": config.full_order,
        "method": config.method,
        "energy_elements": result.evaluation,
        "energy": float(result.energy[0]),
        "length": float(result.length[0]),
        "converged": bool(result.converged[0]),
    }
    write(
        config.output,
        result.points[0],
        polygons,
        provenance=provenance,
        fps=config.fps,
        source=(config.input, prim) if prim is not None else None,
        layer=(config.input, prim, config.start, config.end) if config.layer else None,
    )
    click.echo(
        f"{config.output}: geodesic of {config.shapes} shapes, energy (4) {result.energy[0]:.6g}, "
        f"length {result.length[0]:.6g}, {sum(result.steps)} "
        f"{'flow steps' if config.method == 'flow' else 'iterations'}, reduced dimension {result.dim}"
    )
    if not result.converged.all():
        raise QualityWarning(f"{config.output}: written, but the geodesic did not meet its stopping rule")
    return result


def check_output(output: Path, layer_source: Path | None) -> None:
    """Refuse an output extension that cannot be written (before computing): USD, or the source's format for a layer."""
    from mocapclean import io
    from mocapclean.errors import OutputError

    if layer_source is not None:
        io.check_cleaned_output(layer_source, output)
    elif output.suffix.lower() not in (".usda", ".usdc", ".usd"):
        raise OutputError(
            f"{output}: a curve of shapes is written as .usda, .usdc or .usd, not {output.suffix or 'no extension'}"
        )


def write(output: Path, points, polygons, *, provenance: dict, fps: float | None, source=None, layer=None) -> None:
    """Write a curve as a new animated mesh, or (``layer = (source, prim, start, end)``) over a cache's frames.

    ``source``: the ``(cache, prim)`` of the poses, or None (mesh files). A new animation from a USD
    cache keeps the prim's path, units and primvars; ``fps`` None takes the cache's rate.
    """
    import numpy as np

    if layer is None:
        from mocapclean import io
        from mocapclean.io.usd import EXTENSIONS, write_animation

        usd_source = source if source is not None and Path(source[0]).suffix.lower() in EXTENSIONS else None
        if source is not None and usd_source is None:
            fps = io.read_info(source[0]).frames_per_second if fps is None else fps
        write_animation(
            output,
            points,
            polygons[0],
            polygons[1],
            fps=fps,
            provenance=provenance,
            source=usd_source,
            **({} if source is None else {"prim": source[1]}),
        )
        return
    from mocapclean import io

    source, prim, start, end = layer
    times = np.linspace(start, end, len(points))
    # The source's samples outside the range, or the composed shot would hold the end poses there.
    fill = {"fill_from_source": True} if io.read_info(source).format == "usd" else {}
    io.write_cleaned(source, output, {prim: (times, points)}, provenance=provenance, **fill)
