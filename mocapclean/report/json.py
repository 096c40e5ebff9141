"""The JSON QA report of ``mocapclean clean``: building, validating, writing, and QA checks.

The report follows ``schema.json`` next to this module (JSON Schema draft 2020-12, version
:data:`SCHEMA_VERSION`). It never contains NaN or infinity, which JSON does not have: such a
value is written as ``null`` and the record's ``notes`` say why (e.g. the last frame has no
segment to a next frame, or the solver diverged).
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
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
    "merge_reports",
    "validate_report",
    "write_report",
    "summarize_quality",
]

SCHEMA_VERSION = "1.0"
SCHEMA_PATH = Path(__file__).with_name("schema.json")

_TIMINGS = ("read_s", "prepare_s", "flow_s", "write_s")
_NO_NEXT_FRAME = "last frame: no segment to a next frame"


def build_mesh_report(
    prim,
    *,
    times,
    energy_in,
    energy_out,
    gradient_norm_in,
    gradient_norm_out,
    displacement_rms,
    displacement_max,
    converged,
    bbox_diagonal,
    curve_length_in,
    curve_length_out,
    n_vertices,
    n_ghost_vertices,
    subspace_size,
    parameters,
    timings,
):
    """The report of one mesh: a record per frame and a summary.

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
    displacement_rms, displacement_max : (T,) array_like of float
        RMS and maximum over vertices of ``|output - input|`` per frame.
    converged : (T,) array_like of bool
        Whether the solver converged on each frame (a frame that did not keeps its input).
    bbox_diagonal : float
        Bounding-box diagonal of the input mesh over the cleaned frames (> 0); relative
        displacements are divided by it.
    curve_length_in, curve_length_out : float
        Energy (4) of the paper of the input and output curves.
    n_vertices : int
        Vertices of the mesh.
    n_ghost_vertices, subspace_size : int or None
        Size of the ghost mesh and of the subspace; None where not used.
    parameters : Mapping
        The effective parameters for this mesh (JSON-ready, e.g. ``CleanConfig.to_dict()``).
    timings : Mapping of str to float
        Seconds per phase: at least ``read_s``, ``prepare_s``, ``flow_s``, ``write_s``.

    Returns
    -------
    dict
        ``{"prim", "frames", "summary"}`` as in the schema.
    """
    times = np.asarray(times, dtype=np.float64)
    n_frames = times.shape[0] if times.ndim == 1 else 0
    if n_frames < 1 or not np.all(np.isfinite(times)):
        raise ValueError(f"times must be a non-empty 1-D array of finite time codes, got shape {times.shape}")
    # Segment energies given for T - 1 segments leave the last frame without a value.
    segments_padded = {name for name, values in (("energy_in", energy_in), ("energy_out", energy_out)) if np.size(values) == n_frames - 1}
    per_frame = {
        "energy_in": _segment_values(energy_in, n_frames, "energy_in"),
        "energy_out": _segment_values(energy_out, n_frames, "energy_out"),
        "gradient_norm_in": _frame_values(gradient_norm_in, n_frames, "gradient_norm_in"),
        "gradient_norm_out": _frame_values(gradient_norm_out, n_frames, "gradient_norm_out"),
        "displacement_rms": _frame_values(displacement_rms, n_frames, "displacement_rms"),
        "displacement_max": _frame_values(displacement_max, n_frames, "displacement_max"),
    }
    bbox_diagonal = float(bbox_diagonal)
    if not np.isfinite(bbox_diagonal) or bbox_diagonal <= 0.0:
        raise ValueError(f"bbox_diagonal must be a positive number, got {bbox_diagonal}")
    per_frame["displacement_rms_rel"] = per_frame["displacement_rms"] / bbox_diagonal
    per_frame["displacement_max_rel"] = per_frame["displacement_max"] / bbox_diagonal
    converged = np.asarray(converged)
    if converged.shape != (n_frames,) or converged.dtype != bool:
        raise ValueError(f"converged must be a boolean array of shape ({n_frames},), got {converged.dtype} {converged.shape}")
    missing = [name for name in _TIMINGS if name not in timings]
    if missing:
        raise ValueError(f"timings lacks {', '.join(missing)}")

    frames = []
    for i in range(n_frames):
        record, notes = {"time": float(times[i])}, {}
        for name, values in per_frame.items():
            last_segment = name in segments_padded and i == n_frames - 1
            record[name] = _json_number(values[i], name, notes, _NO_NEXT_FRAME if last_segment else None)
        record["converged"] = bool(converged[i])
        record["notes"] = notes
        frames.append(record)

    summary_notes = {}
    rms = per_frame["displacement_rms"]
    aggregate = "not finite on some frames (see their notes)"
    summary = {
        "frame_range": [float(times[0]), float(times[-1])],
        "n_frames": n_frames,
        "n_vertices": int(n_vertices),
        "n_ghost_vertices": None if n_ghost_vertices is None else int(n_ghost_vertices),
        "subspace_size": None if subspace_size is None else int(subspace_size),
        "bbox_diagonal": bbox_diagonal,
        "curve_length_in": _json_number(curve_length_in, "curve_length_in", summary_notes),
        "curve_length_out": _json_number(curve_length_out, "curve_length_out", summary_notes),
        "displacement_rms": _json_number(np.sqrt(np.mean(rms**2)), "displacement_rms", summary_notes, aggregate),
        "displacement_max": _json_number(np.max(per_frame["displacement_max"]), "displacement_max", summary_notes, aggregate),
        "displacement_max_rel": _json_number(
            np.max(per_frame["displacement_max_rel"]), "displacement_max_rel", summary_notes, aggregate
        ),
        "n_not_converged": int(np.count_nonzero(~converged)),
        "not_converged_times": [float(t) for t in times[~converged]],
        "parameters": dict(parameters),
        "timings": {name: float(seconds) for name, seconds in timings.items()},
        "notes": summary_notes,
    }
    return {"prim": str(prim), "frames": frames, "summary": summary}


def build_report(*, meshes, command_line, input_path, input_fingerprint, output_path, parameters, created=None):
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
    created : datetime.datetime, optional
        Time stamp; now (UTC) when omitted.

    Returns
    -------
    dict
        A report that validates against ``schema.json``.
    """
    if not isinstance(command_line, str):
        command_line = shlex.join(str(arg) for arg in command_line)
    created = created or datetime.now(timezone.utc)
    return {
        "schema_version": SCHEMA_VERSION,
        "tool_version": __version__,
        "created": created.isoformat(timespec="seconds"),
        "command_line": command_line,
        "input": {"path": str(input_path), "fingerprint": input_fingerprint},
        "output": {"path": None if output_path is None else str(output_path)},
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

        def values(name):
            return np.array([np.nan if frame[name] is None else frame[name] for frame in frames], dtype=np.float64)

        def total(name):
            return float(sum(np.nan if part["summary"][name] is None else part["summary"][name] for part in parts))

        first = parts[0]["summary"]
        timings = {name: sum(part["summary"]["timings"].get(name, 0.0) for part in parts) for name in parts[0]["summary"]["timings"]}
        meshes.append(build_mesh_report(
            prim, times=values("time"), energy_in=values("energy_in"), energy_out=values("energy_out"),
            gradient_norm_in=values("gradient_norm_in"), gradient_norm_out=values("gradient_norm_out"),
            displacement_rms=values("displacement_rms"), displacement_max=values("displacement_max"),
            converged=np.array([frame["converged"] for frame in frames], dtype=bool),
            bbox_diagonal=max(part["summary"]["bbox_diagonal"] for part in parts),
            curve_length_in=total("curve_length_in"), curve_length_out=total("curve_length_out"),
            n_vertices=first["n_vertices"], n_ghost_vertices=first["n_ghost_vertices"], subspace_size=first["subspace_size"],
            parameters={**parameters, "n_chunks": len(parts)}, timings=timings,
        ))
    head = reports[0]
    return build_report(meshes=meshes, command_line=command_line, input_path=head["input"]["path"],
                        input_fingerprint=head["input"]["fingerprint"], output_path=output_path, parameters=parameters)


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
        ``max_displacement``: largest allowed per-vertex displacement relative to the
        bounding-box diagonal; ``max_unconverged``: frames per mesh allowed not to converge
        (see ``CleanConfig.qa_thresholds()``).

    Returns
    -------
    list of str
        Messages naming the mesh, the frames and the threshold.
    """
    max_displacement = float(thresholds["max_displacement"])
    max_unconverged = int(thresholds["max_unconverged"])
    violations = []
    for mesh in report["meshes"]:
        prim, summary = mesh["prim"], mesh["summary"]
        if summary["n_not_converged"] > max_unconverged:
            violations.append(
                f"{prim}: {summary['n_not_converged']} frames did not converge and kept their input "
                f"(allowed {max_unconverged}): times {_list_times(summary['not_converged_times'])}"
            )
        over = [f for f in mesh["frames"] if f["displacement_max_rel"] is not None and f["displacement_max_rel"] > max_displacement]
        if over:
            worst = max(over, key=lambda f: f["displacement_max_rel"])
            violations.append(
                f"{prim}: {len(over)} frames move a vertex by more than {max_displacement:.2%} of the bounding-box "
                f"diagonal (worst {worst['displacement_max_rel']:.2%} at time {worst['time']:g}): "
                f"times {_list_times([f['time'] for f in over])}"
            )
        undefined = [f["time"] for f in mesh["frames"] if f["displacement_max_rel"] is None]
        if undefined:
            violations.append(f"{prim}: displacement is not finite at times {_list_times(undefined)}")
    return violations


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
