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

from mocapclean.cli import FILE, shapes
from mocapclean.cli.options import choice_option
from mocapclean.errors import InputError, QualityWarning


@dataclass(frozen=True, kw_only=True)
class GeodesicConfig(shapes.CurveConfig):
    """Options of ``mocapclean geodesic``: those of :class:`~mocapclean.cli.shapes.CurveConfig` and

    Attributes
    ----------
    start, end : float or None
        Time codes of the two poses in a cache. With ``layer``, the layer spans them.
    to_file : pathlib.Path or None
        Mesh file (or cache, with ``end``) of the second pose.
    basis_size : int
    insert : int
    full_order : bool
    method : {'newton', 'flow'}
        Solve each level's fixed point directly (default) or run the flow to it.
    """

    start: float | None = None
    end: float | None = None
    to_file: Path | None = None
    basis_size: int = 14
    insert: int = 2
    full_order: bool = False
    method: str = "newton"


@click.command(name="geodesic")
@click.argument("input", type=FILE)
@click.option("--from", "start", type=float, default=None, help="Time code of the first pose in a cache.")
@click.option("--to", "end", type=float, default=None, help="Time code of the second pose (in INPUT, or in --to-file).")
@click.option("--to-file", type=FILE, default=None, help="Mesh file or cache of the second pose.")
@click.option("--shapes", type=click.IntRange(min=2), required=True, help="Shapes of the geodesic, ends included.")
@shapes.output_option
@shapes.prim_option
@shapes.averaging_option
@shapes.basis_size_option(14, "Dimension of the reduced space.")
@click.option(
    "--insert",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Most shapes inserted per pair and level.",
)
@click.option("--full-order", is_flag=True, help="Solve on all vertex coordinates (slow; the reference).")
@choice_option(
    "--method", ("newton", "flow"), "Solve for the flow's limit directly (Gauss-Newton) or run the flow to it."
)
@shapes.energy_option
@shapes.ghost_option
@click.option(
    "--layer", is_flag=True, help="Write a layer over the source's frames --from..--to instead of a new animation."
)
@click.option(
    "--fps", type=float, default=None, help="Frame rate of a new animation (default: the cache's; 24 for mesh files)."
)
def command(**options) -> None:
    """Compute the discrete geodesic with SHAPES shapes from one pose of INPUT to another and write it.

    Exits 3 (after writing) when the flow did not meet its stopping rule.
    """
    run(GeodesicConfig(**options))


def run(config: GeodesicConfig):
    """Compute and write the geodesic of ``config``; return the :class:`GeodesicResult`."""
    import numpy as np

    inputs = [config.input] + ([config.to_file] if config.to_file else [])
    shapes.check_paths(config.output, inputs, config.input if config.layer else None)
    first, polygons, prim = shapes.load_pose(config.input, config.start, config.prim)
    if config.to_file is not None:
        last, other, _ = shapes.load_pose(config.to_file, config.end, config.prim)
        shapes.same_mesh(polygons, other, len(first), len(last), str(config.to_file))
    elif config.end is not None and prim is not None:
        if config.end == config.start:
            raise InputError(
                f"{config.input}: --from and --to are both {config.start:g}: a geodesic joins two different poses"
            )
        last, _, _ = shapes.load_pose(config.input, config.end, prim)
    else:
        raise InputError("the second pose: give --to FRAME (a cache) or --to-file FILE")
    if config.layer and (prim is None or config.to_file is not None):
        raise InputError("--layer writes over the frames --from..--to of one cache: give a cache and --to")
    from mocapclean.geodesic.geodesic import geodesic
    from mocapclean.geodesic.subspace import geodesic_subspace

    topology = shapes.topology_of(polygons, len(first))
    basis = (
        None
        if config.full_order
        else geodesic_subspace(np.stack([first, last]), topology, size=config.basis_size, averaging=config.averaging)
    )
    result = geodesic(
        first,
        last,
        basis=basis,
        full_order=config.full_order,
        method=config.method,
        insert=config.insert,
        **shapes.solver_options(config, topology),
    )
    record = {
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
    span = (config.start, config.end)
    shapes.write(config, "geodesic", result.points[0], polygons, prim=prim, span=span, record=record)
    click.echo(
        f"{config.output}: geodesic of {config.shapes} shapes, path energy {result.energy[0]:.6g}, "
        f"length {result.length[0]:.6g}, {sum(result.steps)} "
        f"{'flow steps' if config.method == 'flow' else 'iterations'}, reduced dimension {result.dim}"
    )
    if not result.converged.all():
        raise QualityWarning(f"{config.output}: written, but the geodesic did not meet its stopping rule")
    return result
