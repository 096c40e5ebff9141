"""``mocapclean clean``: clean the motion of animated meshes; write a cleaned layer and a JSON report.

Options override the TOML config, which overrides the defaults of
:class:`~mocapclean.config.CleanConfig`. Every mesh is cleaned (reading its frames window by
window, :func:`mocapclean.clean.clean_frames`) before anything is written; the layer and the
report are then written atomically. Frames that did not converge, or QA thresholds exceeded, give
exit code 3 after the outputs are written.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from mocapclean.cli import FILE
from mocapclean.config import CleanConfig, load_config, resolve_config

__all__ = ["CleanCommand", "command", "run"]


@dataclass(frozen=True)
class CleanCommand:
    """One run of ``mocapclean clean``.

    Attributes
    ----------
    input : pathlib.Path
        The USD or Alembic cache.
    output : pathlib.Path
        The cleaned layer (``.usda/.usdc/.usd`` for USD input, ``.abc`` for Alembic).
    config : CleanConfig
        Effective parameters.
    prims : tuple of str
        Meshes to clean; default every cleanable animated mesh.
    report : pathlib.Path or None
        The JSON report; default next to the output (``OUTPUT`` with ``.report.json``).
    solver : {'reduced', 'full'}
    asset : pathlib.Path or None
        Asset file of ``mocapclean prepare`` whose reduced model every mesh uses (its topology
        must match each cleaned mesh's: name the mesh with ``prims`` in a cache of several).
    quiet : bool
        No progress on stderr.
    command_line : tuple of str
        As run, for the report.
    config_path : pathlib.Path or None
        The TOML config the parameters were read from (an output must not overwrite it).
    """

    input: Path
    output: Path
    config: CleanConfig
    prims: tuple[str, ...] = ()
    report: Path | None = None
    solver: str = "reduced"
    asset: Path | None = None
    quiet: bool = False
    command_line: tuple[str, ...] = ()
    config_path: Path | None = None

    @property
    def report_path(self) -> Path:
        """Where the report goes."""
        return self.report if self.report is not None else self.output.with_suffix(".report.json")


@click.command(name="clean")
@click.argument("input_path", metavar="INPUT", type=FILE)
@click.option("-o", "--output", required=True, type=FILE,
              help="Cleaned layer: .usda/.usdc/.usd over a USD input, .abc for Alembic.")
@click.option("--prim", "prims", multiple=True, metavar="PATH", help="Only this mesh (repeatable); default all animated meshes.")
@click.option("--config", "config_path", type=FILE, default=None,
              help="TOML config (see sample_configs/); options given here override it.")
@click.option("--frames", default=None, metavar="START:END", help="Clean only time codes START..END (inclusive; an end may be open).")
@click.option("--steps", type=int, default=None, help="Flow iterations.")
@click.option("--tau", type=float, default=None, help="Flow step size in (0, 1].")
@click.option("--restore", type=float, default=None, metavar="RHO", help="Restoring force in [0, 1] (1 = no change).")
@click.option("--pin-frames", "pin_frames", default=None, metavar="LIST", help="Keyframes held with pin_restore, e.g. 1001,1040-1045.")
@click.option("--window", type=int, default=None, metavar="W", help="Frames per processing window (bounds memory).")
@click.option("--overlap", type=int, default=None, metavar="O", help="Frames shared by consecutive windows.")
@click.option("--rigid", type=click.Choice(["keep", "smooth"]), default=None, help="Keep or smooth the rigid (whole-body) motion.")
@click.option("--ghost-vertices", "ghost_vertices", type=int, default=None, metavar="N",
              help="Vertices of the coarse mesh the reduced solver evaluates the energy on.")
@click.option("--solver", type=click.Choice(["reduced", "full"]), default="reduced", show_default=True,
              help="Reduced-order solver (subspace + ghost mesh), or full order (small meshes, debugging).")
@click.option("--asset", "asset", type=FILE, default=None,
              help="Reuse the subspace and ghost mesh of this asset file (mocapclean prepare) instead of deriving them.")
@click.option("--report", "report_path", type=FILE, default=None,
              help="JSON QA report; default OUTPUT with .report.json.")
@click.option("--sublayer-source", "sublayer_source", is_flag=True, default=None,
              help="Sublayer the source in the output, so that it opens on its own.")
@click.option("--jobs", type=int, default=None, metavar="N", help="Worker processes for windows.")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
def command(input_path: Path, output: Path, prims, config_path, frames, steps, tau, restore, pin_frames, window, overlap,
            rigid, ghost_vertices, solver, asset, report_path, sublayer_source, jobs, quiet) -> None:
    """Clean the motion of the animated meshes of INPUT and write the cleaned layer to OUTPUT.

    Exit codes: 0 success, 1 bad input or failure (nothing written), 2 usage error,
    3 written but some frames did not converge or exceeded the QA thresholds.
    """
    options = dict(steps=steps, tau=tau, restore=restore, pin_frames=pin_frames, window=window, overlap=overlap,
                   jobs=jobs, rigid=rigid, ghost_vertices=ghost_vertices, frames=frames, sublayer_source=sublayer_source)
    toml = load_config(config_path) if config_path is not None else None
    config = resolve_config(CleanConfig(), toml, options, config_path=config_path)
    run(CleanCommand(input=input_path, output=output, config=config, prims=tuple(prims), report=report_path,
                     solver=solver, asset=asset, quiet=quiet, command_line=("mocapclean", *sys.argv[1:]),
                     config_path=config_path))


def run(job: CleanCommand, *, progress_stream=None) -> dict:
    """Clean, write the layer and the report; return the report.

    Parameters
    ----------
    job : CleanCommand
    progress_stream : text stream, optional
        Where progress goes (default stderr).

    Raises
    ------
    InputError, MeshError, ConfigError, OutputError
        Bad input or outputs (checked before computing); nothing is written. The layer and
        the report are one transaction: both are written, or neither.
    QualityWarning
        After writing, when frames did not converge or QA thresholds were exceeded (exit 3).
    """
    from mocapclean import io
    from mocapclean.cli.progress import Progress
    from mocapclean.clean import clean_frames
    from mocapclean.energy import MeshTopology
    from mocapclean.errors import InputError, MeshError, QualityWarning
    from mocapclean.io import atomic, checks
    from mocapclean.report import json as report_json

    config = job.config
    report_path = job.report_path
    io.check_cleaned_output(job.input, job.output)
    reads = io.files_read(job.input) + [path for path in (job.config_path, job.asset) if path is not None]
    checks.check_outputs([job.output, report_path], reads)
    info = io.read_info(job.input)
    meshes = tuple(info.mesh(prim) for prim in job.prims) if job.prims else info.cleanable_meshes()
    for mesh in meshes:
        if not mesh.cleanable:
            raise InputError(f"{job.input}: {mesh.prim}: cannot be cleaned: {mesh.problems[0]}")
    selected = [(mesh, _selected_times(mesh, config, job.input)) for mesh in meshes]

    results = {}
    with Progress(sum(t.size for _, t in selected), stream=progress_stream, quiet=job.quiet) as progress:
        for mesh, times in selected:
            topology = MeshTopology.from_polygons(mesh.face_vertex_counts, mesh.face_vertex_indices, mesh.n_vertices)

            def read(start, stop, mesh=mesh, times=times):
                return io.read_points(job.input, mesh.prim, times[start:stop], n_vertices=mesh.n_vertices)

            try:
                results[mesh.prim] = (times, clean_frames(read, times, topology, config, solver=job.solver, asset=job.asset,
                                                          out_dtype=np.float32, progress=progress, label=mesh.prim))
            except InputError as error:
                # Messages of the computation name the prim; the file is named here.
                if str(error).startswith(str(job.input)):
                    raise
                raise type(error)(f"{job.input}: {error}") from None
            except (ValueError, np.linalg.LinAlgError) as error:
                # A degenerate mesh or motion that the checks above let through: still one line.
                raise MeshError(f"{job.input}: {mesh.prim}: cannot be cleaned (degenerate mesh or motion): "
                                f"{' '.join(str(error).split())}") from None
        with atomic.transaction():
            clock = time.perf_counter()
            dropped = io.write_cleaned(job.input, job.output, {prim: (times, r.points) for prim, (times, r) in results.items()},
                                       provenance=_parameters(job), sublayer_source=config.sublayer_source,
                                       **({"fill_from_source": True} if config.frames is not None and info.format == "usd" else {}))
            write_s = time.perf_counter() - clock
            parameters = _parameters(job)
            mesh_reports = [_mesh_report(prim, times, result, parameters, write_s / len(results))
                            for prim, (times, result) in results.items()]
            report = report_json.build_report(
                meshes=mesh_reports,
                command_line=list(job.command_line) or ["mocapclean", "clean", str(job.input), "-o", str(job.output)],
                input_path=job.input, input_fingerprint=info.fingerprint, output_path=job.output, parameters=parameters,
            )
            report_json.write_report(report_path, report)
        progress.log(f"wrote {job.output} and {report_path} in {write_s:.1f}s")
        for prim, names in dropped.items():
            if names:
                progress.log(f"{prim}: {', '.join(names)} "
                             f"{'blocked at the cleaned times' if info.format == 'usd' else 'not copied'} (they follow the points)")

    violations = report_json.summarize_quality(report, config.qa_thresholds())
    if violations:
        raise QualityWarning(f"outputs written ({job.output}, {report_path}), but: " + "; ".join(violations))
    return report


def _parameters(job: CleanCommand) -> dict:
    """The effective parameters echoed in the layer and the report: config, solver, asset file."""
    asset = {} if job.asset is None else {"asset": str(job.asset.resolve())}
    return {**job.config.to_dict(), "solver": job.solver, **asset}


def _selected_times(mesh, config: CleanConfig, path: Path) -> np.ndarray:
    """Time codes of ``mesh`` inside ``config.frames`` (all without it)."""
    from mocapclean.errors import InputError

    times = mesh.times
    if config.frames is None:
        return times
    start, end = config.frames
    keep = np.ones(times.size, dtype=bool)
    if start is not None:
        keep &= times >= start
    if end is not None:
        keep &= times <= end
    if np.count_nonzero(keep) < 3:
        raise InputError(
            f"{path}: {mesh.prim}: frames {start if start is not None else ''}:{end if end is not None else ''} "
            f"select {np.count_nonzero(keep)} samples (of {mesh.frame_range[0]:g}..{mesh.frame_range[1]:g}); cleaning needs at least 3"
        )
    return times[keep]


def _mesh_report(prim: str, times: np.ndarray, result, parameters: dict, write_s: float) -> dict:
    from mocapclean.report.json import build_mesh_report

    timings = {
        "read_s": result.timings["read_s"],
        "prepare_s": result.timings["prepare_s"],
        "flow_s": result.timings["flow_s"],
        "write_s": write_s,
        "qa_s": result.timings["qa_s"],
    }
    return build_mesh_report(
        prim,
        times=times,
        energy_in=result.metrics_in.energy,
        energy_out=result.metrics_out.energy,
        gradient_norm_in=result.metrics_in.gradient_norm,
        gradient_norm_out=result.metrics_out.gradient_norm,
        displacement_rms=result.displacement_rms,
        displacement_max=result.displacement_max,
        converged=result.converged,
        bbox_diagonal=result.bbox_diagonal,
        curve_length_in=result.metrics_in.curve_length,
        curve_length_out=result.metrics_out.curve_length,
        n_vertices=result.points.shape[1],
        n_ghost_vertices=result.model.n_ghost_vertices,
        subspace_size=result.model.subspace_size,
        parameters={**parameters, "n_windows": result.n_windows},
        timings=timings,
    )

