"""``mocapclean prepare``: derive an asset's reduced model and noise model once, into a file.

The model is derived from one or several captures of the same mesh as ``mocapclean clean``
derives it from one capture (:func:`mocapclean.clean.derive_asset`: the registered frames' PCA
subspace, ghost mesh and cubature, the denoiser, the restoring force and the rigid smoothing,
for the clean config given) and written as one ``.npz`` asset file (atomically) that
``mocapclean clean --asset`` reuses for every shot and chunk of the asset; see
:mod:`mocapclean.reduce.model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import click

from mocapclean.cli.options import FILE
from mocapclean.config import DEFAULT_GHOST_VERTICES, DEFAULT_SUBSPACE_RANGE, CleanConfig, load_config, resolve_config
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
    ghost_vertices : int or None
        Target size of the ghost mesh; None for the config's.
    basis_size : int or None
        Size of the shared basis; None for the config's automatic size (explained variance).
    energy : str or None
        ``'ghost'`` or ``'cubature'``; None for the config's.
    config_path : pathlib.Path or None
        The clean config (TOML) the shots will be cleaned with; None for the built-in defaults.
        The options above override it.
    """

    inputs: tuple[Path, ...]
    prim: str
    output: Path
    ghost_vertices: int | None = None
    basis_size: int | None = None
    energy: str | None = None
    config_path: Path | None = None

    def clean_config(self) -> CleanConfig:
        """The clean config the asset is derived for: the config file with the options over it."""
        toml = load_config(self.config_path) if self.config_path is not None else None
        size = {} if self.basis_size is None else dict(subspace_min=self.basis_size, subspace_max=self.basis_size)
        options = dict(ghost_vertices=self.ghost_vertices, reduced_energy=self.energy, **size)  # None: not given
        return resolve_config(CleanConfig(), toml, options, config_path=self.config_path)


@click.command(name="prepare")
@click.argument("inputs", nargs=-1, required=True, type=FILE)
@click.option("--prim", required=True, metavar="PATH", help="The animated mesh (same prim path in every input).")
@click.option("-o", "--output", required=True, type=FILE, help="Asset file to write (.npz).")
@click.option(
    "--ghost-vertices",
    type=click.IntRange(min=4),
    default=None,
    help=f"Target size of the ghost mesh (default: the config's, {DEFAULT_GHOST_VERTICES} built in).",
)
@click.option(
    "--basis-size",
    type=click.IntRange(min=1),
    default=None,
    help="Shared basis size (default: the config's, from explained variance, "
    f"{DEFAULT_SUBSPACE_RANGE[0]}..{DEFAULT_SUBSPACE_RANGE[1]} built in).",
)
@click.option(
    "--energy",
    type=click.Choice(["cubature", "ghost"]),
    default=None,
    help="Evaluate the reduced energy on fitted cubature elements of the ghost mesh, or on the whole ghost mesh "
    "(default: the config's, cubature built in).",
)
@click.option(
    "--config",
    "config_path",
    type=FILE,
    default=None,
    help="The clean config (TOML) the shots will be cleaned with (default: the built-in defaults).",
)
def command(inputs, prim, output, ghost_vertices, basis_size, energy, config_path) -> None:
    """Derive the PCA subspace, ghost mesh and noise model of an asset from INPUT captures of it, into an asset file.

    Shots cleaned with the asset and the same config derive nothing of their own, so the frames
    of a capture come out the same in every shot or chunk of it, and as cleaned without an asset.
    """
    model = run(PrepareConfig(tuple(inputs), prim, output, ghost_vertices, basis_size, energy, config_path))
    elements, vertices = model.evaluation
    energy = model.parameters["energy"]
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
    from mocapclean.clean import derive_asset
    from mocapclean.energy import MeshTopology
    from mocapclean.io import checks, files_read, read_info, read_points

    if config.output.suffix.lower() != ".npz":
        raise InputError(f"{config.output}: the asset file must be a .npz file")
    clean_config = config.clean_config()
    reads = [file for path in config.inputs for file in files_read(path)]
    checks.check_outputs([config.output], reads + ([config.config_path] if config.config_path is not None else []))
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
    model = derive_asset(frames, topology, clean_config, label=config.prim)
    model.save_asset(config.output)
    return model
