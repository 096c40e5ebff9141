"""``mocapclean bezier``: a Bezier curve in shape space through control poses (de Casteljau with geodesics).

Its shapes are written rigidly placed by least kinetic energy, weighted by how little each vertex
moves over the controls (:func:`~mocapclean.geodesic.placement.placed_curve`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import click

from mocapclean.cli import FILE, shapes
from mocapclean.errors import InputError, QualityWarning


@dataclass(frozen=True, kw_only=True)
class BezierConfig(shapes.CurveConfig):
    """Options of ``mocapclean bezier``: those of :class:`~mocapclean.cli.shapes.CurveConfig` and

    Attributes
    ----------
    controls : tuple of float
        Time codes of the control poses (at least two; four for a cubic). With ``layer``, the
        layer spans the first to the last.
    auxiliary_shapes : int or None
        Shapes of the auxiliary geodesics (default ``shapes``).
    basis_size : int
    """

    controls: tuple
    auxiliary_shapes: int | None = None
    basis_size: int = 20


def _frames(ctx, param, value: str) -> tuple:
    try:
        frames = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected comma-separated time codes, got {value!r}") from None
    if len(frames) < 2:
        raise click.BadParameter("at least two control frames")
    return frames


@click.command(name="bezier")
@click.argument("input", type=FILE)
@click.option(
    "--control",
    "controls",
    required=True,
    callback=_frames,
    metavar="FRAME,FRAME,...",
    help="Time codes of the control poses (four for a cubic).",
)
@click.option("--shapes", type=click.IntRange(min=2), required=True, help="Shapes of the curve.")
@click.option(
    "--auxiliary-shapes",
    type=click.IntRange(min=2),
    default=None,
    help="Shapes of every auxiliary geodesic (default --shapes; fewer is faster).",
)
@shapes.output_option
@shapes.prim_option
@shapes.averaging_option
@shapes.basis_size_option(20, "Dimension of the shared reduced space.")
@shapes.energy_option
@shapes.ghost_option
@click.option(
    "--layer",
    is_flag=True,
    help="Write a layer over the source's frames first..last control instead of a new animation.",
)
@click.option("--fps", type=float, default=None, help="Frame rate of a new animation (default: the cache's).")
def command(**options) -> None:
    """Compute the Bezier curve in shape space of the control poses of INPUT and write it.

    Exits 3 (after writing) when a geodesic did not meet its stopping rule.
    """
    run(BezierConfig(**options))


def run(config: BezierConfig):
    """Compute and write the curve of ``config``; return the :class:`BezierResult`."""
    import numpy as np

    shapes.check_paths(config.output, [config.input], config.input if config.layer else None)
    if Path(config.input).suffix.lower() in shapes.MESH_FILES:
        raise InputError(f"{config.input}: control poses are frames of a cache")
    poses = [shapes.load_pose(config.input, frame, config.prim) for frame in config.controls]
    polygons, prim = poses[0][1], poses[0][2]
    controls = np.stack([pose[0] for pose in poses])
    from mocapclean.geodesic.bezier import bezier_curve
    from mocapclean.geodesic.geodesic import resolved_energy

    topology = shapes.topology_of(polygons, controls.shape[1])
    result = bezier_curve(
        controls,
        auxiliary_shapes=config.auxiliary_shapes,
        size=config.basis_size,
        **shapes.solver_options(config, topology),
    )
    record = {
        "controls": list(config.controls),
        "shapes": config.shapes,
        "auxiliary_shapes": config.auxiliary_shapes or config.shapes,
        "averaging": config.averaging,
        "energy_elements": resolved_energy(config.energy, controls.shape[1]),
        "basis_size": result.dim,
        "geodesics": result.geodesics,
        "converged": result.converged,
    }
    span = (config.controls[0], config.controls[-1])
    shapes.write(config, "bezier", result.points, polygons, prim=prim, span=span, record=record)
    click.echo(
        f"{config.output}: Bezier curve of {config.shapes} shapes from {len(config.controls)} control poses, "
        f"{result.geodesics} geodesics, reduced dimension {result.dim}"
    )
    if not result.converged:
        raise QualityWarning(f"{config.output}: written, but a geodesic did not meet its stopping rule")
    return result
