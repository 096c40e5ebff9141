"""``mocapclean prepare``: derive an asset's reduced model (subspace, ghost mesh) once, into a file.

The model is built from one or several captures of the same mesh (their frames are stacked) and
written as one ``.npz`` asset file (atomically) that ``mocapclean clean`` reuses for every capture
of the asset; see :mod:`mocapclean.reduce.model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from mocapclean.cli.options import FILE, choice_option
from mocapclean.config import DEFAULT_GHOST_VERTICES, DEFAULT_SUBSPACE_RANGE
from mocapclean.errors import InputError


@dataclass(frozen=True)
class PrepareConfig:
    """Options of ``mocapclean prepare``.

    Attributes
    ----------
    inputs : tuple of pathlib.Path
        Captures (USD or Alembic caches) of the asset.
    prim : str
        The animated mesh (the same prim path in every input).
    output : pathlib.Path
        The asset file (``.npz``).
    ghost_vertices : int
        Target size of the ghost mesh.
    basis_size : int or None
        Size of the shared basis; None for the automatic size (explained variance, 10..30).
    energy : str
        ``'ghost'`` or ``'cubature'``.
    """

    inputs: tuple[Path, ...]
    prim: str
    output: Path
    ghost_vertices: int = DEFAULT_GHOST_VERTICES
    basis_size: int | None = None
    energy: str = "cubature"


@click.command(name="prepare")
@click.argument("inputs", nargs=-1, required=True, type=FILE)
@click.option("--prim", required=True, metavar="PATH", help="The animated mesh (same prim path in every input).")
@click.option("-o", "--output", required=True, type=FILE, help="Asset file to write (.npz).")
@click.option(
    "--ghost-vertices",
    type=click.IntRange(min=4),
    default=DEFAULT_GHOST_VERTICES,
    show_default=True,
    help="Target size of the ghost mesh.",
)
@click.option(
    "--basis-size",
    type=click.IntRange(min=1),
    default=None,
    help="Shared basis size (default: from explained variance, "
    f"{DEFAULT_SUBSPACE_RANGE[0]}..{DEFAULT_SUBSPACE_RANGE[1]}).",
)
@choice_option(
    "--energy",
    ("cubature", "ghost"),
    "Evaluate the reduced energy on fitted cubature elements of the ghost mesh, or on the whole ghost mesh.",
)
def command(inputs, prim, output, ghost_vertices, basis_size, energy) -> None:
    """Derive the PCA subspace and ghost mesh of an asset from INPUT captures of it, into an asset file."""
    model = run(PrepareConfig(tuple(inputs), prim, output, ghost_vertices, basis_size, energy))
    elements, vertices = model.evaluation
    click.echo(
        f"{output}: {model.parameters['frames']} frames of {model.topology.n_vertices} vertices; basis "
        f"{model.subspace.dim} "
        f"({100 * model.subspace.explained:.3f}% of the displacements); ghost {model.ghost.n_vertices} vertices; "
        f"energy on {len(elements.edges) + len(elements.faces) + len(elements.hinges)} elements over {len(vertices)} "
        f"vertices ({energy}); topology {model.topology.fingerprint()}"
    )


def run(config: PrepareConfig):
    """Read the captures, build the reduced model and write it; returns the model.

    Raises
    ------
    InputError
        Unreadable inputs, a missing or uncleanable prim, inputs of different meshes.
    OutputError
        An output that is one of the files read, or that cannot be written.
    """
    from mocapclean.energy import MeshTopology
    from mocapclean.io import checks, files_read, read_info, read_points
    from mocapclean.reduce.model import ReducedModel

    if config.output.suffix.lower() != ".npz":
        raise InputError(f"{config.output}: the asset file must be a .npz file")
    checks.check_outputs([config.output], [file for path in config.inputs for file in files_read(path)])
    topology, frames = None, []
    for path in config.inputs:
        mesh = read_info(path).mesh(config.prim)
        if not mesh.cleanable:
            raise InputError(f"{path}: {config.prim}: {mesh.problems[0]}")
        this = MeshTopology.from_polygons(mesh.face_vertex_counts, mesh.face_vertex_indices, mesh.n_vertices)
        if topology is None:
            topology = this
        elif this.fingerprint() != topology.fingerprint():
            raise InputError(
                f"{path}: {config.prim} is another mesh than in {config.inputs[0]} (topology {this.fingerprint()} "
                f"vs {topology.fingerprint()}): an asset file is prepared from captures of one mesh"
            )
        frames.append(read_points(path, config.prim))
    if topology is None:
        raise InputError("prepare: no capture given")
    model = ReducedModel.from_curve(
        np.concatenate(frames),
        topology,
        ghost_vertices=config.ghost_vertices,
        basis_size=config.basis_size,
        energy=config.energy,
    )
    model.save_asset(config.output)
    return model
