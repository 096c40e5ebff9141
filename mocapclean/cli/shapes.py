"""What ``mocapclean geodesic`` and ``mocapclean bezier`` share: their common options, reading
poses, checking and writing a curve of shapes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import click

from mocapclean.cli import FILE
from mocapclean.cli.options import choice_option
from mocapclean.config import DEFAULT_GHOST_VERTICES, ENERGIES, ENERGY_ALIASES
from mocapclean.errors import InputError

#: Suffixes of the mesh files a pose can be read from (one pose each).
MESH_FILES = (".ply", ".obj", ".off")


averaging_option = choice_option(
    "--averaging", ("asymmetric", "symmetric"), "Elastic averaging (10) or (1) of the flow."
)
#: The elements the reduced solves evaluate.
energy_option = choice_option(
    "--energy",
    ENERGIES,
    "Reduced solves on all elements of the fine mesh, a ghost mesh, or cubature elements fitted to the "
    "geodesic (approximate); auto: the ghost mesh above 5,000 vertices.",
    ENERGY_ALIASES,
)
ghost_option = click.option(
    "--ghost-vertices",
    type=click.IntRange(min=4),
    default=DEFAULT_GHOST_VERTICES,
    show_default=True,
    help="Wanted vertices of the ghost mesh.",
)
output_option = click.option("-o", "--output", type=FILE, required=True, help="USD file to write.")
prim_option = click.option("--prim", default=None, help="Mesh of the cache (default: the only cleanable one).")


def basis_size_option(default: int, help: str):
    """``--basis-size``: the dimension of the command's reduced space."""
    return click.option("--basis-size", type=click.IntRange(min=1), default=default, show_default=True, help=help)


@dataclass(frozen=True, kw_only=True)
class CurveConfig:
    """The options ``mocapclean geodesic`` and ``mocapclean bezier`` share.

    Attributes
    ----------
    input : pathlib.Path
        The cache holding the poses (or, for ``geodesic``, a mesh file of the first pose).
    output : pathlib.Path
        ``.usda``/``.usdc``/``.usd`` (with ``layer``, the source's format).
    shapes : int
        Shapes of the curve, ends included.
    prim : str or None
        Mesh of the cache (default: the only cleanable one).
    averaging : {'asymmetric', 'symmetric'}
    energy : {'auto', 'fine', 'ghost', 'cubature'}
        Evaluate the reduced solves on all elements of the fine mesh, on a ghost mesh of
        ``ghost_vertices`` vertices, or on cubature elements fitted to the curve's geodesics (faster,
        but approximate: docs/method.md); ``auto`` (default): the ghost mesh above 5,000 vertices,
        the fine mesh below.
    ghost_vertices : int
        Wanted vertices of the ghost mesh.
    layer : bool
        Write a layer over the source's frames that the curve spans instead of a new animation.
    fps : float or None
        Of a new animation; None for the cache's (24 for mesh files).
    """

    input: Path
    output: Path
    shapes: int
    prim: str | None = None
    averaging: str = "asymmetric"
    energy: str = "auto"
    ghost_vertices: int = DEFAULT_GHOST_VERTICES
    layer: bool = False
    fps: float | None = None


def solver_options(config: CurveConfig, topology) -> dict:
    """The keyword arguments both curve solvers take: ``topology``, and the shapes and solver options of ``config``."""
    return {
        "topology": topology,
        "shapes": config.shapes,
        "averaging": config.averaging,
        "energy": config.energy,
        "ghost_vertices": config.ghost_vertices,
        # The averagings leave each shape's rigid placement free: the curve is written placed so that
        # what the poses share stays put.
        "placed": True,
    }


def check_paths(output: Path, inputs: list, layer_source: Path | None) -> None:
    """Refuse an output that cannot be written (:func:`check_output`) or that would overwrite a file of ``inputs``."""
    from mocapclean import io
    from mocapclean.io import checks

    check_output(output, layer_source)
    checks.check_outputs([output], [file for path in inputs for file in io.files_read(path)])


def load_pose(path: Path, frame: float | None, prim: str | None):
    """One pose ``(n, 3)`` and its polygons ``(counts, indices)`` from a mesh file or a cache frame."""
    import numpy as np

    if path.suffix.lower() in MESH_FILES:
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


def write(config: CurveConfig, command: str, points, polygons, *, prim: str | None, span: tuple, record: dict) -> None:
    """Write the curve ``points`` of ``command`` to ``config.output``: a new animated mesh, or (``config.layer``)
    a layer over the frames ``span = (start, end)`` of the source cache.

    ``prim``: the mesh of the cache the poses come from, or None (mesh files). A new animation from a USD
    cache keeps the prim's path, units and primvars; ``config.fps`` None takes the cache's rate. The
    provenance: the command, its input and ``record``.
    """
    import numpy as np

    from mocapclean import io

    provenance = {"command": command, "input": str(config.input), **record}
    if config.layer:
        start, end = span
        times = np.linspace(start, end, len(points))
        # The source's samples outside the range, or the composed shot would hold the end poses there.
        fill = {"fill_from_source": True} if io.read_info(config.input).format == "usd" else {}
        io.write_cleaned(config.input, config.output, {prim: (times, points)}, provenance=provenance, **fill)
        return
    from mocapclean.io.usd import EXTENSIONS, write_animation

    counts, indices = polygons
    if prim is None:
        write_animation(config.output, points, counts, indices, fps=config.fps, provenance=provenance)
        return
    usd = Path(config.input).suffix.lower() in EXTENSIONS
    fps = io.read_info(config.input).frames_per_second if config.fps is None and not usd else config.fps
    source = (config.input, prim) if usd else None
    write_animation(config.output, points, counts, indices, fps=fps, provenance=provenance, prim=prim, source=source)
