"""The JSON QA report of ``mocapclean clean``: building, validating, writing, and QA checks.

The report follows ``schema.json`` next to this module (JSON Schema draft 2020-12, version
:data:`SCHEMA_VERSION`). It never contains NaN or infinity, which JSON does not have: such a
value is written as ``null`` and the record's ``notes`` say why (e.g. the last frame has no
segment to a next frame, or the solver diverged).
"""

from __future__ import annotations

import functools
import json
import shlex
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from mocapclean import __version__
from mocapclean.errors import MissingExtraError
from mocapclean.io.atomic import atomic_output

__all__ = [
    "SCHEMA_VERSION",
    "SCHEMA_PATH",
    "build_mesh_report",
    "build_report",
    "read_report",
    "upgraded_report",
    "merge_reports",
    "validate_report",
    "write_report",
    "summarize_quality",
]

SCHEMA_VERSION = "2.1"
#: Earlier schema versions that :func:`upgraded_report` reads: 2.0 spelled the QA levels ``full`` and ``fast``.
_UPGRADABLE = ("2.0",)
SCHEMA_PATH = Path(__file__).with_name("schema.json")

_TIMINGS = ("read_s", "prepare_s", "flow_s", "write_s")
_THRESHOLDS = ("max_displacement", "max_unconverged", "max_jitter_ratio")
#: A frame is flagged when its output jitter or gradient norm exceeds the input's by more than this
#: fraction (rounding and a converged solver's residual stay far below it).
RISE_TOLERANCE = 0.01
_NO_NEXT_FRAME = "last frame: no segment to a next frame"


def build_mesh_report(
    prim,
    *,
    times,
    energy_in,
    energy_out,
    gradient_norm_in,
    gradient_norm_out,
    jitter_in,
    jitter_out,
    region_jitter_in,
    region_jitter_out,
    regions,
    displacement_rms,
    displacement_max,
    converged,
    bbox_diagonal,
    frame_diagonals,
    curve_length_in,
    curve_length_out,
    n_vertices,
    n_ghost_vertices,
    subspace_size,
    qa,
    thresholds,
    parameters,
    timings,
):
    """The report of one mesh: a record per frame, a summary and a verdict.

    Parameters
    ----------
    prim : str
        Path of the mesh in the input.
    times : (T,) array_like of float
        Time codes of the cleaned frames.
    energy_in, energy_out : (T - 1,) or (T,) array_like of float
        Deformation energy ``E(x_i, x_i+1)`` of the segment from each frame to the next, of the
        input and of the output. With ``T - 1`` values the last frame gets null.
    gradient_norm_in, gradient_norm_out : (T,) array_like of float
        Norm of the left-hand side of eq. (3) per frame (NaN where undefined, e.g. at fixed ends).
    jitter_in, jitter_out : (T,) array_like of float
        RMS over vertices of the second difference of the positions (length units; NaN at the
        ends and where not measured).
    region_jitter_in, region_jitter_out : (T, R) array_like of float
        The same per region.
    regions : sequence of (str, int)
        Name and vertex count of each of the ``R`` regions.
    displacement_rms, displacement_max : (T,) array_like of float
        RMS and maximum over vertices of ``|output - input|`` per frame.
    converged : (T,) array_like of bool
        Whether the solver converged on each frame (a frame that did not keeps its input).
    bbox_diagonal : float
        Bounding-box diagonal of the input mesh over the cleaned frames (> 0).
    frame_diagonals : (T,) array_like of float
        Bounding-box diagonal of each input frame (> 0): per-frame relative values divide by it.
    curve_length_in, curve_length_out : float
        Energy (4) of the paper of the input and output curves.
    n_vertices : int
        Vertices of the mesh.
    n_ghost_vertices, subspace_size : int or None
        Size of the ghost mesh and of the subspace; None where not used.
    qa : {'all', 'sampled', 'none'}
        Which metrics were measured (:data:`mocapclean.config.QA_LEVELS`).
    thresholds : Mapping
        The verdict's thresholds (``CleanConfig.qa_thresholds()``), recorded in the summary.
    parameters : Mapping
        The effective parameters for this mesh (JSON-ready, e.g. ``CleanConfig.to_dict()``).
    timings : Mapping of str to float
        Seconds per phase: at least ``read_s``, ``prepare_s``, ``flow_s``, ``write_s``.

    Returns
    -------
    dict
        ``{"prim", "regions", "frames", "summary", "verdict"}`` as in the schema.
    """
    times = _time_codes(times)
    n_frames = times.shape[0]
    energy_in, energy_out, segments_padded = _segment_energies(energy_in, energy_out, n_frames)
    energy_scale = _energy_scale(energy_in)
    bbox_diagonal, diagonals = _diagonals(bbox_diagonal, frame_diagonals, n_frames)
    absolute_jitter = {
        "in": _frame_values(jitter_in, n_frames, "jitter_in"),
        "out": _frame_values(jitter_out, n_frames, "jitter_out"),
    }
    regions = [(str(name), int(size)) for name, size in regions]
    region_jitter = _region_jitter(region_jitter_in, region_jitter_out, n_frames, len(regions))
    per_frame = _per_frame(
        n_frames,
        energy_in=energy_in,
        energy_out=energy_out,
        energy_scale=energy_scale,
        gradient_norm_in=gradient_norm_in,
        gradient_norm_out=gradient_norm_out,
        absolute_jitter=absolute_jitter,
        displacement_rms=displacement_rms,
        displacement_max=displacement_max,
        diagonals=diagonals,
    )
    converged = _converged(converged, n_frames)
    _check_timings(timings)
    flags = _flags(per_frame)
    frames = _frame_records(times, per_frame, region_jitter, diagonals, converged, flags, segments_padded)
    # The summary's parts add their notes to one dict, in the order of the summary's fields.
    notes = {}
    summary = {
        **_extent_summary(
            times,
            diagonals,
            bbox_diagonal=bbox_diagonal,
            n_vertices=n_vertices,
            n_ghost_vertices=n_ghost_vertices,
            subspace_size=subspace_size,
            qa=qa,
        ),
        **_length_summary(energy_scale, curve_length_in, curve_length_out, notes),
        **_jitter_summary(absolute_jitter, region_jitter, regions, bbox_diagonal, notes),
        **_displacement_summary(per_frame, notes),
        **_frame_lists(times, converged, flags),
        **_settings_summary(thresholds, parameters, timings),
        "notes": notes,
    }
    mesh = {"prim": str(prim), "frames": frames, "summary": summary}
    mesh["verdict"] = _verdict(prim, mesh, thresholds)
    return mesh


def build_report(
    *,
    meshes,
    command_line,
    input_path,
    input_fingerprint,
    output_path,
    parameters,
    frames_per_second=None,
    qa_layer_path=None,
    created=None,
):
    """The whole report of a run.

    Parameters
    ----------
    meshes : sequence of dict
        Results of :func:`build_mesh_report`, one per mesh.
    command_line : str or sequence of str
        The command as run (``sys.argv``); a sequence is shell-quoted into one string.
    input_path : str or os.PathLike
        The input file.
    input_fingerprint : str or None
        Content fingerprint of the input, as computed by the I/O layer.
    output_path : str or os.PathLike or None
        The cleaned layer written.
    parameters : Mapping
        The effective parameters of the run (``CleanConfig.to_dict()``).
    frames_per_second : float, optional
        The input's playback rate (HH:MM:SS:FF time codes of the HTML page); None if unknown.
    qa_layer_path : str or os.PathLike, optional
        The QA heat-map layer written (``clean --qa-layer``).
    created : datetime.datetime, optional
        Time stamp; now (UTC) when omitted.

    Returns
    -------
    dict
        A report that validates against ``schema.json``.
    """
    if not isinstance(command_line, str):
        command_line = shlex.join(str(arg) for arg in command_line)
    created = created or datetime.now(UTC)
    return {
        "schema_version": SCHEMA_VERSION,
        "tool_version": __version__,
        "created": created.isoformat(timespec="seconds"),
        "command_line": command_line,
        "input": {
            "path": str(input_path),
            "fingerprint": input_fingerprint,
            "frames_per_second": None if frames_per_second is None else float(frames_per_second),
        },
        "output": {
            "path": None if output_path is None else str(output_path),
            "qa_layer": None if qa_layer_path is None else str(qa_layer_path),
        },
        "parameters": dict(parameters),
        "meshes": list(meshes),
    }


def merge_reports(reports, *, command_line, output_path, parameters):
    """The report of a shot assembled from chunks: the chunks' frames in time order, summaries redone.

    Parameters
    ----------
    reports : sequence of dict
        Reports of the chunks (``clean --handles``), of the same input and meshes, in any order.
    command_line : str or sequence of str
        The assembling command.
    output_path : str or os.PathLike
        The assembled layer.
    parameters : Mapping
        The parameters the chunks share (without their ranges).

    Returns
    -------
    dict
        A report of the assembled layer: relative displacements are against the largest of the
        chunks' bounding-box diagonals; curve lengths and timings are the chunks' sums.
    """
    reports = sorted(reports, key=lambda r: r["meshes"][0]["summary"]["frame_range"][0])
    meshes = []
    for index, prim in enumerate(mesh["prim"] for mesh in reports[0]["meshes"]):
        parts = [report["meshes"][index] for report in reports]
        frames = [frame for part in parts for frame in part["frames"]]
        values = functools.partial(_record_values, frames)
        regional = functools.partial(_record_regions, frames)
        total = functools.partial(_summary_total, parts)
        first = parts[0]["summary"]
        timings = {
            name: sum(part["summary"]["timings"].get(name, 0.0) for part in parts)
            for name in parts[0]["summary"]["timings"]
        }
        # Frame records hold jitter relative to the frame's own diagonal.
        diagonals = values("bbox_diagonal")
        meshes.append(
            build_mesh_report(
                prim,
                times=values("time"),
                energy_in=values("energy_in"),
                energy_out=values("energy_out"),
                gradient_norm_in=values("gradient_norm_in"),
                gradient_norm_out=values("gradient_norm_out"),
                jitter_in=values("jitter_in") * diagonals,
                jitter_out=values("jitter_out") * diagonals,
                region_jitter_in=regional("region_jitter_in") * diagonals[:, None],
                region_jitter_out=regional("region_jitter_out") * diagonals[:, None],
                regions=[(region["name"], region["n_vertices"]) for region in first["regions"]],
                displacement_rms=values("displacement_rms"),
                displacement_max=values("displacement_max"),
                converged=np.array([frame["converged"] for frame in frames], dtype=bool),
                bbox_diagonal=max(part["summary"]["bbox_diagonal"] for part in parts),
                frame_diagonals=diagonals,
                curve_length_in=total("curve_length_in"),
                curve_length_out=total("curve_length_out"),
                n_vertices=first["n_vertices"],
                n_ghost_vertices=first["n_ghost_vertices"],
                subspace_size=first["subspace_size"],
                qa=first["qa"],
                thresholds=first["thresholds"],
                parameters={**parameters, "n_chunks": len(parts)},
                timings=timings,
            )
        )
    head = reports[0]
    return build_report(
        meshes=meshes,
        command_line=command_line,
        input_path=head["input"]["path"],
        input_fingerprint=head["input"]["fingerprint"],
        output_path=output_path,
        parameters=parameters,
    )


def validate_report(report):
    """Check a report against ``schema.json``.

    Raises
    ------
    ValueError
        Naming the first offending field (its JSON path) and what is wrong.
    MissingExtraError
        When ``jsonschema`` (a development dependency) is not installed.
    """
    try:
        import jsonschema
    except ImportError:
        raise MissingExtraError("validating a report", "dev", "jsonschema") from None
    validator = jsonschema.Draft202012Validator(json.loads(SCHEMA_PATH.read_text()))
    error = jsonschema.exceptions.best_match(validator.iter_errors(report))
    if error is not None:
        where = "/".join(str(part) for part in error.absolute_path) or "(top level)"
        raise ValueError(f"report does not follow schema {SCHEMA_VERSION} at {where}: {error.message}")


def write_report(path, report):
    """Write a report as JSON, atomically: the file appears complete or not at all.

    The report is validated against the schema first when ``jsonschema`` is installed (it is
    a development dependency; the library does not need it). NaN and infinity are refused.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file to write (its directory must exist).
    report : dict
        A report from :func:`build_report`.
    """
    try:
        validate_report(report)
    except MissingExtraError:
        pass
    text = json.dumps(report, indent=2, allow_nan=False) + "\n"
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def summarize_quality(report, thresholds):
    """The QA violations of a report, one line each (empty when the run passes).

    Parameters
    ----------
    report : Mapping
        A report from :func:`build_report`.
    thresholds : Mapping
        ``max_displacement``: largest allowed per-vertex displacement relative to the frame's
        bounding-box diagonal; ``max_unconverged``: frames per mesh allowed not to converge;
        ``max_jitter_ratio``: largest allowed ratio of output to input jitter (see
        ``CleanConfig.qa_thresholds()``).

    Returns
    -------
    list of str
        Messages naming the mesh, the frames and the threshold.
    """
    return [f"{mesh['prim']}: {reason}" for mesh in report["meshes"] for reason in _violations(mesh, thresholds)]


def _violations(mesh, thresholds):
    """Why one mesh's report fails the thresholds (empty when it passes), without the prim."""
    max_displacement = float(thresholds["max_displacement"])
    max_unconverged = int(thresholds["max_unconverged"])
    max_jitter_ratio = float(thresholds["max_jitter_ratio"])
    summary = mesh["summary"]
    violations = []
    if summary["n_not_converged"] > max_unconverged:
        violations.append(
            f"{summary['n_not_converged']} frames did not converge and kept their input "
            f"(allowed {max_unconverged}): times {_list_times(summary['not_converged_times'])}"
        )
    ratio = summary["jitter_ratio"]
    if ratio is not None and ratio > max_jitter_ratio:
        rose = summary["flagged_times"]["jitter_rose"]
        violations.append(
            f"jitter {'rose' if ratio > 1 else 'fell too little'}: output/input {ratio:.2f} (allowed "
            f"{max_jitter_ratio:.2f}), "
            f"rising on {len(rose)} frames" + (f": times {_list_times(rose)}" if rose else "")
        )
    over = [
        f
        for f in mesh["frames"]
        if f["displacement_max_rel"] is not None and f["displacement_max_rel"] > max_displacement
    ]
    if over:
        worst = max(over, key=lambda f: f["displacement_max_rel"])
        violations.append(
            f"{len(over)} frames move a vertex by more than {max_displacement:.2%} of the bounding-box "
            f"diagonal (worst {worst['displacement_max_rel']:.2%} at time {worst['time']:g}): "
            f"times {_list_times([f['time'] for f in over])}"
        )
    undefined = [f["time"] for f in mesh["frames"] if f["displacement_max_rel"] is None]
    if undefined:
        violations.append(f"displacement is not finite at times {_list_times(undefined)}")
    return violations


def _pass_line(summary):
    jitter = "jitter not measured" if summary["jitter_ratio"] is None else f"jitter x{summary['jitter_ratio']:.2f}"
    moved = summary["displacement_max_rel"]
    return f"{jitter}, largest move {moved:.2%} of the diagonal, every frame converged" if moved is not None else jitter


# -- the parts of build_mesh_report ----------------------------------------------------------

_UNMEASURED = "not measured (--qa none, or fewer than 3 frames)"
_NOT_FINITE_SOMEWHERE = "not finite on some frames (see their notes)"


def _time_codes(times):
    """``times`` as a float array, checked: 1-D, non-empty, finite."""
    times = np.asarray(times, dtype=np.float64)
    n_frames = times.shape[0] if times.ndim == 1 else 0
    if n_frames < 1 or not np.all(np.isfinite(times)):
        raise ValueError(f"times must be a non-empty 1-D array of finite time codes, got shape {times.shape}")
    return times


def _segment_energies(energy_in, energy_out, n_frames):
    """The segment energies ``(T,)`` of the input and output, and the names of those given for ``T - 1`` segments
    (their last frame, which has no segment to a next frame, gets NaN)."""
    segments_padded = {
        name
        for name, values in (("energy_in", energy_in), ("energy_out", energy_out))
        if np.size(values) == n_frames - 1
    }
    energy_in = _segment_values(energy_in, n_frames, "energy_in")
    energy_out = _segment_values(energy_out, n_frames, "energy_out")
    return energy_in, energy_out, segments_padded


def _energy_scale(energy_in):
    """The input's mean finite segment energy (NaN when not positive): energies over it compare across shots of any
    size and stiffness."""
    measured_in = energy_in[np.isfinite(energy_in)]
    return float(measured_in.mean()) if measured_in.size and measured_in.mean() > 0 else float("nan")


def _diagonals(bbox_diagonal, frame_diagonals, n_frames):
    """The shot's bounding-box diagonal (float) and the frames' ``(T,)``, checked positive."""
    bbox_diagonal = float(bbox_diagonal)
    if not np.isfinite(bbox_diagonal) or bbox_diagonal <= 0.0:
        raise ValueError(f"bbox_diagonal must be a positive number, got {bbox_diagonal}")
    diagonals = _frame_values(frame_diagonals, n_frames, "frame_diagonals")
    if not np.all(diagonals > 0):
        raise ValueError("frame_diagonals must be positive")
    return bbox_diagonal, diagonals


def _region_jitter(region_jitter_in, region_jitter_out, n_frames, n_regions):
    """``{"in", "out"}`` per-region jitter ``(T, R)`` float arrays, shapes checked."""
    region_jitter = {}
    for side, values in (("in", region_jitter_in), ("out", region_jitter_out)):
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (n_frames, n_regions):
            raise ValueError(f"region_jitter_{side} must have shape ({n_frames}, {n_regions}), got {values.shape}")
        region_jitter[side] = values
    return region_jitter


def _per_frame(
    n_frames,
    *,
    energy_in,
    energy_out,
    energy_scale,
    gradient_norm_in,
    gradient_norm_out,
    absolute_jitter,
    displacement_rms,
    displacement_max,
    diagonals,
):
    """The ``(T,)`` float array of each scalar field of the frame records, in the records' order."""
    per_frame = {
        "energy_in": energy_in,
        "energy_out": energy_out,
        "energy_in_norm": energy_in / energy_scale,
        "energy_out_norm": energy_out / energy_scale,
        "gradient_norm_in": _frame_values(gradient_norm_in, n_frames, "gradient_norm_in"),
        "gradient_norm_out": _frame_values(gradient_norm_out, n_frames, "gradient_norm_out"),
        "jitter_in": absolute_jitter["in"] / diagonals,
        "jitter_out": absolute_jitter["out"] / diagonals,
        "displacement_rms": _frame_values(displacement_rms, n_frames, "displacement_rms"),
        "displacement_max": _frame_values(displacement_max, n_frames, "displacement_max"),
        "bbox_diagonal": diagonals,
    }
    per_frame["displacement_rms_rel"] = per_frame["displacement_rms"] / diagonals
    per_frame["displacement_max_rel"] = per_frame["displacement_max"] / diagonals
    return per_frame


def _converged(converged, n_frames):
    """``converged`` checked: a boolean array ``(T,)``."""
    converged = np.asarray(converged)
    if converged.shape != (n_frames,) or converged.dtype != bool:
        raise ValueError(
            f"converged must be a boolean array of shape ({n_frames},), got {converged.dtype} {converged.shape}"
        )
    return converged


def _check_timings(timings):
    """Refuse timings without one of the phases of :data:`_TIMINGS`."""
    missing = [name for name in _TIMINGS if name not in timings]
    if missing:
        raise ValueError(f"timings lacks {', '.join(missing)}")


def _flags(per_frame):
    """Per flag, the frames ``(T,)`` (bool) where the output's jitter or gradient norm rose above the input's."""
    return {
        name: _rose(per_frame[f"{quantity}_in"], per_frame[f"{quantity}_out"])
        for name, quantity in (("jitter_rose", "jitter"), ("gradient_norm_rose", "gradient_norm"))
    }


def _frame_records(times, per_frame, region_jitter, diagonals, converged, flags, segments_padded):
    """One JSON record per frame; a null value's reason in the record's ``notes``."""
    n_frames = times.shape[0]
    frames = []
    for i in range(n_frames):
        record, notes = {"time": float(times[i])}, {}
        for name, values in per_frame.items():
            last_segment = name.removesuffix("_norm") in segments_padded and i == n_frames - 1
            record[name] = _json_number(values[i], name, notes, _NO_NEXT_FRAME if last_segment else None)
        for side in ("in", "out"):
            name = f"region_jitter_{side}"
            row = region_jitter[side][i] / diagonals[i]
            record[name] = [None if not np.isfinite(v) else float(v) for v in row]
            if not np.isfinite(row).all():
                notes[name] = "undefined (NaN) for some regions: not measured on this frame"
        record["converged"] = bool(converged[i])
        record["flags"] = [name for name, rose in flags.items() if rose[i]]
        record["notes"] = notes
        frames.append(record)
    return frames


def _extent_summary(times, diagonals, *, bbox_diagonal, n_vertices, n_ghost_vertices, subspace_size, qa):
    """The summary's fields of what was cleaned: frames, mesh sizes, QA level, bounding boxes."""
    return {
        "frame_range": [float(times[0]), float(times[-1])],
        "n_frames": times.shape[0],
        "n_vertices": int(n_vertices),
        "n_ghost_vertices": None if n_ghost_vertices is None else int(n_ghost_vertices),
        "subspace_size": None if subspace_size is None else int(subspace_size),
        "qa": str(qa),
        "bbox_diagonal": bbox_diagonal,
        "frame_bbox_diagonal_range": [float(diagonals.min()), float(diagonals.max())],
    }


def _length_summary(energy_scale, curve_length_in, curve_length_out, notes):
    """The summary's energy scale and curve lengths (4), null ones explained in ``notes``."""
    return {
        "energy_scale": _json_number(
            energy_scale,
            "energy_scale",
            notes,
            "no finite positive input energy (not measured, or a motionless input)",
        ),
        "curve_length_in": _json_number(curve_length_in, "curve_length_in", notes, _partial(curve_length_in)),
        "curve_length_out": _json_number(curve_length_out, "curve_length_out", notes, _partial(curve_length_out)),
        "curve_length_ratio": _json_number(
            _ratio(curve_length_out, curve_length_in),
            "curve_length_ratio",
            notes,
            "undefined: the input's curve length is 0 or not measured",
        ),
    }


def _jitter_summary(absolute_jitter, region_jitter, regions, bbox_diagonal, notes):
    """The summary's RMS jitter over the frames relative to ``bbox_diagonal``, of the mesh and of each region."""
    jitter = {side: _rms(values) / bbox_diagonal for side, values in absolute_jitter.items()}
    return {
        "jitter_in": _json_number(jitter["in"], "jitter_in", notes, _UNMEASURED),
        "jitter_out": _json_number(jitter["out"], "jitter_out", notes, _UNMEASURED),
        "jitter_ratio": _json_number(_ratio(jitter["out"], jitter["in"]), "jitter_ratio", notes, _UNMEASURED),
        "regions": _region_summaries(region_jitter, regions, bbox_diagonal),
    }


def _region_summaries(region_jitter, regions, bbox_diagonal):
    """One summary per region: its name, size and jitter, with its own ``notes``."""
    summaries = []
    for k, (name, size) in enumerate(regions):
        notes = {}
        j_in, j_out = (_rms(region_jitter[side][:, k]) / bbox_diagonal for side in ("in", "out"))
        summaries.append(
            {
                "name": name,
                "n_vertices": size,
                "jitter_in": _json_number(j_in, "jitter_in", notes, _UNMEASURED),
                "jitter_out": _json_number(j_out, "jitter_out", notes, _UNMEASURED),
                "jitter_ratio": _json_number(_ratio(j_out, j_in), "jitter_ratio", notes, _UNMEASURED),
                "notes": notes,
            }
        )
    return summaries


def _displacement_summary(per_frame, notes):
    """The summary's displacements over the frames: RMS, largest, largest relative to its frame's diagonal."""
    rms = per_frame["displacement_rms"]
    return {
        "displacement_rms": _json_number(np.sqrt(np.mean(rms**2)), "displacement_rms", notes, _NOT_FINITE_SOMEWHERE),
        "displacement_max": _json_number(
            np.max(per_frame["displacement_max"]), "displacement_max", notes, _NOT_FINITE_SOMEWHERE
        ),
        "displacement_max_rel": _json_number(
            np.max(per_frame["displacement_max_rel"]), "displacement_max_rel", notes, _NOT_FINITE_SOMEWHERE
        ),
    }


def _frame_lists(times, converged, flags):
    """The summary's lists of frames to look at: those that did not converge, and those of each flag."""
    return {
        "n_not_converged": int(np.count_nonzero(~converged)),
        "not_converged_times": [float(t) for t in times[~converged]],
        "flagged_times": {name: [float(t) for t in times[rose]] for name, rose in flags.items()},
    }


def _settings_summary(thresholds, parameters, timings):
    """The summary's record of the run: the verdict's thresholds, the parameters, the timings."""
    return {
        "thresholds": {
            name: float(thresholds[name]) if name != "max_unconverged" else int(thresholds[name])
            for name in _THRESHOLDS
        },
        "parameters": dict(parameters),
        "timings": {name: float(seconds) for name, seconds in timings.items()},
    }


def _verdict(prim, mesh, thresholds):
    """Whether a mesh's report passes the thresholds, why not, and a line saying so."""
    reasons = _violations(mesh, thresholds)
    return {
        "passed": not reasons,
        "reasons": reasons,
        "line": f"{'PASS' if not reasons else 'FAIL'} {prim}: " + ("; ".join(reasons) or _pass_line(mesh["summary"])),
    }


def _partial(length):
    """Why a curve length is NaN (unmeasured segments), or None for :func:`_json_number`'s own reason."""
    return "not every segment measured (--qa-level sampled or none)" if np.isnan(length) else None


def _rose(before, after):
    """Frames where a quantity rose by more than :data:`RISE_TOLERANCE` (False where undefined)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(before) & np.isfinite(after) & (after > before * (1.0 + RISE_TOLERANCE))


def _rms(values):
    """RMS of the finite values; NaN when there are none."""
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite**2))) if finite.size else float("nan")


def _ratio(numerator, denominator):
    numerator, denominator = float(numerator), float(denominator)
    return numerator / denominator if np.isfinite(denominator) and denominator > 0 else float("nan")


def _list_times(times, limit=10):
    shown = ", ".join(f"{t:g}" for t in times[:limit])
    return shown + (f" and {len(times) - limit} more" if len(times) > limit else "")


def _frame_values(values, n_frames, name):
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (n_frames,):
        raise ValueError(f"{name} must have shape ({n_frames},), got {values.shape}")
    return values


def _segment_values(values, n_frames, name):
    values = np.asarray(values, dtype=np.float64)
    if values.shape == (n_frames - 1,):
        return np.r_[values, np.nan]
    return _frame_values(values, n_frames, name)


def _json_number(value, name, notes, reason=None):
    """A float for JSON; null for NaN/inf with the reason (given, or from the value) in ``notes``."""
    value = float(value)
    if np.isfinite(value):
        return value
    if reason is not None:
        notes[name] = reason
    elif np.isnan(value):
        notes[name] = "undefined (NaN): not computed for this frame"
    else:
        notes[name] = f"not finite ({value}): the computation diverged"
    return None


def _record_values(frames, name):
    """Field ``name`` of frame records, null as NaN."""
    return np.array([np.nan if frame[name] is None else frame[name] for frame in frames], dtype=np.float64)


def _record_regions(frames, name):
    """Per-region field ``name`` of frame records ``(frames, regions)``, null as NaN."""
    return np.array([[np.nan if v is None else v for v in frame[name]] for frame in frames], dtype=np.float64)


def _summary_total(parts, name):
    """The sum of summary field ``name`` over chunks' mesh reports (NaN if one is null)."""
    return float(sum(np.nan if part["summary"][name] is None else part["summary"][name] for part in parts))


def upgraded_report(report):
    """``report`` (a dict) of an earlier schema version in this version's spelling; others as they are.

    Schema 2.0 differs only in the names of the QA levels (``full``, ``fast``), renamed in place.
    """
    if isinstance(report, dict) and report.get("schema_version") in _UPGRADABLE:
        from mocapclean.config import QA_LEVEL_ALIASES

        for mesh in report.get("meshes", []):
            summary = mesh.get("summary", {})
            summary["qa"] = QA_LEVEL_ALIASES.get(summary.get("qa"), summary.get("qa"))
        report["schema_version"] = SCHEMA_VERSION
    return report


def read_report(path):
    """Read a report written by :func:`write_report` (this schema version, or 2.0), for ``mocapclean report``.

    Raises
    ------
    InputError
        A missing or unreadable file, not JSON, an unknown schema version, or (when ``jsonschema`` is
        installed) a report that does not follow the schema; the message names the file.
    """
    from mocapclean.errors import InputError

    path = Path(path)
    try:
        report = upgraded_report(json.loads(path.read_text(encoding="utf-8")))
    except OSError as error:
        raise InputError(f"{path}: cannot be read: {error.strerror}") from None
    except ValueError as error:
        raise InputError(f"{path}: not a JSON report: {error}") from None
    version = report.get("schema_version") if isinstance(report, dict) else None
    if version != SCHEMA_VERSION:
        raise InputError(
            f"{path}: a report of schema {version!r}; this mocapclean reads schema {SCHEMA_VERSION} "
            "(clean the shot again to get one)"
        )
    try:
        validate_report(report)
    except MissingExtraError:
        pass
    except ValueError as error:
        raise InputError(f"{path}: {error}") from None
    return report
