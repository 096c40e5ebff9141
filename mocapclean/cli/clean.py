"""``mocapclean clean``: clean the motion of animated meshes; write a cleaned layer and a JSON report.

Options override the TOML config, which overrides the defaults of
:class:`~mocapclean.config.CleanConfig`. Every mesh is cleaned (reading its frames window by
window, :func:`mocapclean.clean.clean_frames`) before anything is written; the layer and the
report are then written atomically, and with ``--qa-layer`` / ``--qa`` the QA heat-map layer and the
QA pages (:mod:`mocapclean.cli.report`). Frames that did not converge, or QA thresholds exceeded
(the verdict), give exit code 3 after the outputs are written.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from mocapclean.cli.options import DIRECTORY, FILE, NOT_A_DIRECTORY, choice_option, quiet_option
from mocapclean.config import (
    QA_LEVEL_ALIASES,
    QA_LEVELS,
    SOLVER_ALIASES,
    SOLVERS,
    CleanConfig,
    load_config,
    resolve_config,
)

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
    solver : {'reduced', 'full-order'}
    asset : pathlib.Path or None
        Asset file of ``mocapclean prepare`` whose reduced model every mesh uses (its topology
        must match each cleaned mesh's: name the mesh with ``prims`` in a cache of several).
    quiet : bool
        No progress on stderr.
    qa_level : {'all', 'sampled', 'none'}
        QA metrics measured (:data:`mocapclean.config.QA_LEVELS`).
    qa_directory : pathlib.Path or None
        Where to render the QA pages, plots and heat maps (``mocapclean report`` in one go).
    qa_layer : pathlib.Path or None
        The USD layer of per-vertex displacement primvars and heat-map colours.
    command_line : tuple of str
        As run, for the report.
    handles : tuple of int or None
        Samples read before and after ``config.frames`` as context for the flow (a chunk of a
        shot, :mod:`mocapclean.chunks`); the layer then holds only the frames of the range, not
        the source's other samples. None: no context, and the range is blended into the source
        at its ends.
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
    qa_level: str = "all"
    qa_directory: Path | None = None
    qa_layer: Path | None = None
    command_line: tuple[str, ...] = ()
    handles: tuple[int, int] | None = None
    config_path: Path | None = None

    @property
    def report_path(self) -> Path:
        """Where the report goes."""
        return self.report if self.report is not None else self.output.with_suffix(".report.json")


class _RestoreType(click.ParamType):
    """A number, or ``auto``."""

    name = "number or auto"

    def convert(self, value, param, ctx):
        if value == "auto" or isinstance(value, float):
            return value
        try:
            return float(value)
        except ValueError:
            self.fail(f"{value!r} is neither a number nor 'auto'", param, ctx)


#: Samples of a source up to which a frame range cleaned without an asset derives its model from the
#: whole source (reading it costs about as much as preparing an asset of it).
WHOLE_SOURCE_SAMPLES = 1000


@click.command(name="clean")
@click.argument("input_path", metavar="INPUT", type=FILE)
@click.option(
    "-o",
    "--output",
    required=True,
    type=FILE,
    help="Cleaned layer: .usda/.usdc/.usd over a USD input, .abc for Alembic.",
)
@click.option(
    "--prim", "prims", multiple=True, metavar="PATH", help="Only this mesh (repeatable); default all animated meshes."
)
@click.option(
    "--config", "config_path", type=FILE, help="TOML config (see sample_configs/); options given here override it."
)
@click.option(
    "--frames",
    metavar="START:END",
    help="Clean only time codes START..END (inclusive; an end may be open). Without --asset the noise and reduced "
    f"model come from the whole source (up to {WHOLE_SOURCE_SAMPLES} samples), so a range's frames are those of "
    "the whole shot's clean away from its ends.",
)
@click.option(
    "--handles",
    metavar="N|BEFORE:AFTER",
    help="Read N extra samples each side of --frames as context and write only the range (a chunk for assemble); "
    "'default' for the flow's reach.",
)
@click.option("--steps", type=int, default=None, help="Flow iterations.")
@click.option("--tau", type=float, default=None, help="Flow step size in (0, 1].")
@click.option(
    "--restore",
    type=_RestoreType(),
    metavar="RHO|auto",
    help="Restoring force in [0, 1] (1 = no change), or auto: chosen from the capture's noise.",
)
@click.option(
    "--pin-frames", "pin_frames", metavar="LIST", help="Keyframes held with pin_restore, e.g. 1001,1040-1045."
)
@click.option("--window", type=int, default=None, metavar="W", help="Frames per processing window (bounds memory).")
@click.option("--overlap", type=int, default=None, metavar="O", help="Frames shared by consecutive windows.")
@click.option(
    "--rigid", type=click.Choice(["keep", "smooth"]), default=None, help="Keep or smooth the rigid (whole-body) motion."
)
@click.option(
    "--ghost-vertices",
    type=int,
    metavar="N",
    help="Vertices of the coarse mesh the reduced solver evaluates the energy on.",
)
@choice_option(
    "--solver",
    SOLVERS,
    "Reduced-order solver (subspace + ghost mesh), or full order (small meshes, debugging).",
    SOLVER_ALIASES,
)
@click.option(
    "--asset",
    type=FILE,
    help="Reuse the subspace and ghost mesh of this asset file (mocapclean prepare) instead of deriving them.",
)
@click.option("--report", "report_path", type=FILE, help="JSON QA report; default OUTPUT with .report.json.")
@click.option(
    "--sublayer-source",
    is_flag=True,
    default=None,
    help="Sublayer the source in the output, so that it opens on its own.",
)
@click.option("--jobs", type=int, default=None, metavar="N", help="Worker processes for windows.")
@click.option(
    "--qa",
    "qa_directory",
    type=DIRECTORY,
    metavar="DIR",
    help="Also render the QA pages, plots and EXR heat maps into DIR (as mocapclean report).",
)
@choice_option(
    "--qa-level",
    QA_LEVELS,
    "QA metrics: all frames, the energies and gradients of every 8th frame, or only displacement and convergence.",
    QA_LEVEL_ALIASES,
)
@click.option(
    "--qa-layer",
    type=NOT_A_DIRECTORY,
    metavar="PATH",
    help="Also write a USD layer of per-vertex displacement primvars and heat-map displayColor.",
)
@quiet_option
def command(
    input_path: Path,
    output: Path,
    prims,
    config_path,
    frames,
    handles,
    steps,
    tau,
    restore,
    pin_frames,
    window,
    overlap,
    rigid,
    ghost_vertices,
    solver,
    asset,
    report_path,
    sublayer_source,
    jobs,
    qa_directory,
    qa_level,
    qa_layer,
    quiet,
) -> None:
    """Clean the motion of the animated meshes of INPUT and write the cleaned layer to OUTPUT.

    Exit codes: 0 success, 1 bad input or failure (nothing written), 2 usage error,
    3 written but some frames did not converge or exceeded the QA thresholds.
    """
    options = dict(
        steps=steps,
        tau=tau,
        restore=restore,
        pin_frames=pin_frames,
        window=window,
        overlap=overlap,
        jobs=jobs,
        rigid=rigid,
        ghost_vertices=ghost_vertices,
        frames=frames,
        sublayer_source=sublayer_source,
    )
    toml = load_config(config_path) if config_path is not None else None
    config = resolve_config(CleanConfig(), toml, options, config_path=config_path)
    run(
        CleanCommand(
            input=input_path,
            output=output,
            config=config,
            prims=tuple(prims),
            report=report_path,
            solver=solver,
            asset=asset,
            quiet=quiet,
            qa_level=qa_level,
            qa_directory=qa_directory,
            qa_layer=qa_layer,
            command_line=("mocapclean", *sys.argv[1:]),
            config_path=config_path,
            handles=None if handles is None else parse_handles(handles, config),
        )
    )


def parse_handles(text: str, config: CleanConfig) -> tuple[int, int]:
    """``--handles``: ``N``, ``BEFORE:AFTER`` or ``default`` (:func:`mocapclean.chunks.reach` each side).

    Raises
    ------
    ConfigError
        Anything else, or a negative count.
    """
    from mocapclean.chunks import reach
    from mocapclean.errors import ConfigError

    if text.strip() == "default":
        return (reach(config),) * 2
    parts = text.split(":")
    try:
        counts = tuple(int(part) for part in parts)
    except ValueError:
        counts = ()
    if len(counts) not in (1, 2) or min(counts) < 0:
        raise ConfigError(f"--handles '{text}': expected a number of samples N >= 0, BEFORE:AFTER or 'default'")
    before, after = (counts * 2)[:2]
    return before, after


def run(job: CleanCommand, *, progress_stream=None, asset_file=None) -> dict:
    """Clean, write the layer and the report; return the report.

    Parameters
    ----------
    job : CleanCommand
    progress_stream : text stream, optional
        Where progress goes (default stderr).
    asset_file : binary file object, optional
        The bytes of ``job.asset`` already read (a worker's cache of assets); default read it.

    Raises
    ------
    InputError, MeshError, ConfigError, OutputError
        Bad input or outputs (checked before computing); nothing is written. The layer and
        the report are one transaction: both are written, or neither.
    QualityWarning
        After writing, when frames did not converge or QA thresholds were exceeded (exit 3).
    """
    from mocapclean import chunks
    from mocapclean.cli import report as qa
    from mocapclean.cli.progress import Progress
    from mocapclean.errors import QualityWarning
    from mocapclean.report import json as report_json

    info, selected = _checked_job(job)
    thresholds = job.config.qa_thresholds()
    with Progress(sum(r.read[1] - r.read[0] for _, r in selected), stream=progress_stream, quiet=job.quiet) as progress:
        results = {mesh.prim: (span, *_clean_mesh(job, mesh, span, progress, asset_file)) for mesh, span in selected}
        parameters = _parameters(job)
        # What the report covers: a chunk's own frames, not its handles.
        kept = {}
        for prim, (span, times, result) in results.items():
            a, b = span.keep[0] - span.read[0], span.keep[1] - span.read[0]
            kept[prim] = (times[a:b], chunks.crop(result, a, b))
        # The report comes first: the layers record each mesh's failed frames and verdict.
        report = _report(job, info, kept, parameters, thresholds)
        values = {}
        if job.qa_layer is not None or job.qa_directory is not None:
            energies = job.qa_directory is not None and job.qa_level != "none"
            values = {
                mesh["prim"]: qa.mesh_values(
                    (job.input, job.output, info),
                    mesh,
                    energies=energies,
                    progress=progress,
                    cleaned_points=kept[mesh["prim"]][1].points,
                )
                for mesh in report["meshes"]
            }
        points = {prim: (times, result.points) for prim, (_, times, result) in results.items()}
        _write_outputs(job, info, report, points, values, _write_options(job, info, selected), progress=progress)
        if job.qa_directory is not None:
            job.qa_directory.mkdir(parents=True, exist_ok=True)
            shot = qa.shot_name(job.report_path)
            qa.render_shot(report, job.report_path, shot, job.qa_directory, values, progress=progress)
    violations = report_json.summarize_quality(report, thresholds)
    if violations:
        written = (job.output, job.report_path, job.qa_layer, job.qa_directory)
        outputs = ", ".join(str(p) for p in written if p is not None)
        raise QualityWarning(f"outputs written ({outputs}), but: " + "; ".join(violations))
    return report


def _checked_job(job: CleanCommand):
    """The input's :class:`~mocapclean.io.CacheInfo` and each mesh to clean with its read range.

    Everything that can be checked before computing is: the outputs against the inputs, the
    output formats, the meshes and their frame ranges.
    """
    from mocapclean import io
    from mocapclean.errors import InputError, OutputError
    from mocapclean.io import checks

    io.check_cleaned_output(job.input, job.output)
    reads = io.files_read(job.input) + [path for path in (job.config_path, job.asset) if path is not None]
    checks.check_outputs([path for path in (job.output, job.report_path, job.qa_layer) if path is not None], reads)
    info = io.read_info(job.input)
    if job.qa_layer is not None and info.format != "usd":
        raise OutputError(f"{job.qa_layer}: a QA layer composes over a USD source only, not {job.input}")
    if job.handles is not None and info.format != "usd":
        raise InputError(f"{job.input}: --handles writes a chunk layer for assemble, which needs a USD input")
    meshes = tuple(info.mesh(prim) for prim in job.prims) if job.prims else info.cleanable_meshes()
    for mesh in meshes:
        if not mesh.cleanable:
            raise InputError(f"{job.input}: {mesh.prim}: cannot be cleaned: {mesh.problems[0]}")
    return info, [(mesh, _read_range(mesh, job.config, job.handles, job.input)) for mesh in meshes]


def _clean_mesh(job: CleanCommand, mesh, span, progress, asset_file):
    """Clean the read range ``span`` of ``mesh``, blended into the source where it ends inside it.

    Returns the time codes read ``(T,)`` and the :class:`~mocapclean.clean.CleanResult`.
    """
    from mocapclean import chunks, io
    from mocapclean.clean import clean_frames, derive_asset
    from mocapclean.energy import MeshTopology
    from mocapclean.errors import InputError, MeshError

    topology = MeshTopology.from_polygons(mesh.face_vertex_counts, mesh.face_vertex_indices, mesh.n_vertices)
    times = mesh.times[span.read[0] : span.read[1]]

    def read(start, stop):
        return io.read_points(job.input, mesh.prim, times[start:stop], n_vertices=mesh.n_vertices)

    if asset_file is not None:
        # Each mesh reads the asset from its start.
        asset_file.seek(0)
    asset = asset_file if asset_file is not None else job.asset
    try:
        source = None if asset is not None else _whole_source(job, mesh, span, progress)
        if source is not None:
            # The range's frames are in the source read whole: read them there, not again.
            def read(start, stop):
                return source[span.read[0] + start : span.read[0] + stop].copy()

            model = derive_asset([source], topology, job.config, label=mesh.prim)
            asset = dataclasses.replace(model, derived={**model.derived, "origin": "source"})
        result = clean_frames(
            read,
            times,
            topology,
            job.config,
            solver=job.solver,
            asset=asset,
            out_dtype=np.float32,
            progress=progress,
            label=mesh.prim,
            qa=job.qa_level,
        )
    except InputError as error:
        # Messages of the computation name the prim; the file is named here.
        if str(error).startswith(str(job.input)):
            raise
        raise type(error)(f"{job.input}: {error}") from None
    except (ValueError, np.linalg.LinAlgError) as error:
        # A degenerate mesh or motion that the checks above let through: still one line.
        raise MeshError(
            f"{job.input}: {mesh.prim}: cannot be cleaned (degenerate mesh or motion): {' '.join(str(error).split())}"
        ) from None
    # Ends inside the capture meet the source there: cross-fade into it over the flow's reach.
    reach = chunks.reach(job.config)
    weights = chunks.blend_weights(times.size, reach, at_start=span.blend_start, at_end=span.blend_end)
    return times, chunks.blend_into_source(result, read, topology, weights)


def _whole_source(job: CleanCommand, mesh, span, progress):
    """All samples of ``mesh`` ``(S, n, 3)`` where a frame range of it derives its model from them, else None.

    A range cleaned with the model of the whole source, derived as a clean of the whole derives
    it (:func:`~mocapclean.clean.derive_asset`), gives its frames as the whole shot's clean does (and
    as every other range of it) instead of depending on which frames the range holds. None where
    the range is the whole source, the solver is full order, or the source is longer than
    :data:`WHOLE_SOURCE_SAMPLES` (a ``mocapclean prepare`` asset does the same for any length).
    """
    from mocapclean import io

    if span.read == (0, mesh.times.size) or job.solver != "reduced":
        return None
    if mesh.times.size > WHOLE_SOURCE_SAMPLES:
        progress.log(
            f"{mesh.prim} the noise model is derived from the frames read, not the whole source of "
            f"{mesh.times.size} samples: prepare an asset (mocapclean prepare) for ranges that agree"
        )
        return None
    return io.read_points(job.input, mesh.prim, mesh.times, n_vertices=mesh.n_vertices)


def _report(job: CleanCommand, info, kept: dict, parameters: dict, thresholds: dict) -> dict:
    """The JSON report of the kept frames of every mesh (prim -> (times, result))."""
    from mocapclean.report import json as report_json

    return report_json.build_report(
        meshes=[
            _mesh_report(prim, times, result, parameters, thresholds, job.qa_level)
            for prim, (times, result) in kept.items()
        ],
        command_line=list(job.command_line) or ["mocapclean", "clean", str(job.input), "-o", str(job.output)],
        input_path=job.input,
        input_fingerprint=info.fingerprint,
        output_path=job.output,
        parameters=parameters,
        frames_per_second=info.frames_per_second,
        qa_layer_path=job.qa_layer,
    )


def _write_options(job: CleanCommand, info, selected) -> dict:
    """The adapter's options of the cleaned layer: a chunk's kept range, or the source outside ``--frames``."""
    if job.handles is not None:
        # A chunk holds its own frames; the handles stay as context of the velocities at its ends.
        return {
            "keep": {
                mesh.prim: (float(mesh.times[span.keep[0]]), float(mesh.times[span.keep[1] - 1]))
                for mesh, span in selected
            }
        }
    return {"fill_from_source": True} if job.config.frames is not None and info.format == "usd" else {}


def _write_outputs(job: CleanCommand, info, report: dict, points: dict, values: dict, options: dict, *, progress):
    """Write the layer, the QA layer and the report, which appear together or not at all.

    ``points``: prim -> (times, points) of the layer; ``values``: the per-vertex QA values of
    :func:`mocapclean.cli.report.mesh_values`; ``options`` go to :func:`mocapclean.io.write_cleaned`.
    """
    from mocapclean import io
    from mocapclean.cli import report as qa
    from mocapclean.io import atomic
    from mocapclean.report import json as report_json

    status = qa.frame_status(report)
    parameters = _parameters(job)
    progress.log(f"writing {job.output}")
    with atomic.transaction():
        clock = time.perf_counter()
        dropped = io.write_cleaned(
            job.input,
            job.output,
            points,
            provenance=parameters,
            sublayer_source=job.config.sublayer_source,
            frame_status=status,
            **options,
        )
        write_s = time.perf_counter() - clock
        for mesh in report["meshes"]:
            mesh["summary"]["timings"]["write_s"] = write_s / len(points)
        if job.qa_layer is not None:
            layer_meshes = qa.qa_layer_meshes(report, values)
            io.write_qa_layer(job.input, job.qa_layer, layer_meshes, provenance=parameters, frame_status=status)
        report_json.write_report(job.report_path, report)
    progress.log(f"wrote {job.output} and {job.report_path} in {write_s:.1f}s")
    for prim, names in dropped.items():
        if names:
            how = "blocked at the cleaned times" if info.format == "usd" else "not copied"
            progress.log(f"{prim}: {', '.join(names)} {how} (they follow the points)")


def _parameters(job: CleanCommand) -> dict:
    """The effective parameters echoed in the layer and the report: config, solver, asset file, handles."""
    asset = {} if job.asset is None else {"asset": str(job.asset.resolve())}
    handles = {} if job.handles is None else {"handles": list(job.handles)}
    return {**job.config.to_dict(), "solver": job.solver, **asset, **handles}


def _chosen(choices: dict, times: np.ndarray) -> dict:
    """What was measured and chosen from the data, frame lists by time code, for the report."""
    from mocapclean.clean import FRAME_LISTS

    return {
        **choices,
        **{name: [float(times[k]) for k in choices.get(name, []) if k < len(times)] for name in FRAME_LISTS},
    }


def _read_range(mesh, config: CleanConfig, handles: tuple[int, int] | None, path: Path):
    """The samples of ``mesh`` read and kept for ``config.frames`` (all without it) and ``handles``."""
    from mocapclean.chunks import read_range
    from mocapclean.errors import InputError

    times = mesh.times
    start, end = config.frames if config.frames is not None else (None, None)
    keep = np.ones(times.size, dtype=bool)
    if start is not None:
        keep &= times >= start
    if end is not None:
        keep &= times <= end
    inside = np.flatnonzero(keep)
    span = read_range(times.size, (int(inside[0]), int(inside[-1]) + 1), handles or (0, 0)) if inside.size else None
    count = 0 if span is None else span.read[1] - span.read[0]
    if count < 3:
        raise InputError(
            f"{path}: {mesh.prim}: frames {start if start is not None else ''}:{end if end is not None else ''} "
            f"select {inside.size} samples{'' if handles is None else f' ({count} with handles)'} "
            f"(of {mesh.frame_range[0]:g}..{mesh.frame_range[1]:g}); cleaning needs at least 3"
        )
    return span


def _mesh_report(prim: str, times: np.ndarray, result, parameters: dict, thresholds: dict, qa: str) -> dict:
    from mocapclean.report.json import build_mesh_report

    # write_s is set once the layer is written (the layer records the report's verdict).
    timings = {
        "read_s": result.timings["read_s"],
        "prepare_s": result.timings["prepare_s"],
        "flow_s": result.timings["flow_s"],
        "write_s": 0.0,
        "qa_s": result.timings["qa_s"],
    }
    # energy_in, energy_out, gradient_norm_in, ...: the FrameMetrics of the input and of the output.
    metrics = {
        f"{name}_{side}": getattr(frame_metrics, name)
        for side, frame_metrics in (("in", result.metrics_in), ("out", result.metrics_out))
        for name in ("energy", "gradient_norm", "jitter", "region_jitter", "curve_length")
    }
    # The per-frame measurements the report takes as the result holds them.
    measured = {
        name: getattr(result, name)
        for name in ("displacement_rms", "displacement_max", "converged", "bbox_diagonal", "frame_diagonals")
    }
    return build_mesh_report(
        prim,
        times=times,
        **metrics,
        **measured,
        regions=list(
            zip(result.region_names, np.bincount(result.regions, minlength=len(result.region_names)).tolist())
        ),
        n_vertices=result.points.shape[1],
        n_ghost_vertices=result.model.n_ghost_vertices,
        subspace_size=result.model.subspace_size,
        qa=qa,
        thresholds=thresholds,
        parameters={**parameters, "n_windows": result.n_windows, "chosen": _chosen(result.choices, times)},
        timings=timings,
    )
