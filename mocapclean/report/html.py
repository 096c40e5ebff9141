"""Self-contained HTML pages of QA reports: one page per shot, and an index of shots.

A shot's page embeds its images (PNG as data URIs), so it can be mailed or attached to a review
ticket as one file; the EXR heat maps are linked next to it. The index is a sortable table (a few
lines of inline script, no external resources), worst shot first.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from mocapclean.io.atomic import atomic_output

__all__ = ["shot_page", "index_page", "write_page", "shot_row", "timecode"]

#: Frames listed as the ones that moved most.
MOST_MOVED = 5
#: Unconverged and flagged frames listed per mesh (the rest are counted).
LISTED_FRAMES = 50

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1100px; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: left; }
th { background: #eee; }
.pass { color: #0a6b0a; font-weight: bold; }
.fail { color: #b00000; font-weight: bold; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.3em 0; }
code { background: #f4f4f4; }
"""


def timecode(time: float, fps: float | None) -> str:
    """``HH:MM:SS:FF`` (non-drop) of a time code at ``fps`` frames per second; the time code alone without fps."""
    if fps is None or not fps > 0 or not math.isfinite(time):
        return f"{time:g}"
    rate = max(1, round(fps))
    frames = round(time)
    sign, frames = ("-" if frames < 0 else ""), abs(frames)
    seconds, frame = divmod(frames, rate)
    minutes, second = divmod(seconds, 60)
    hour, minute = divmod(minutes, 60)
    return f"{time:g} ({sign}{hour:02d}:{minute:02d}:{second:02d}:{frame:02d})"


def _e(value) -> str:
    return html.escape(str(value))


def _number(value, style="{:.4g}") -> str:
    return "n/a" if value is None else style.format(value)


def _image(data: bytes, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(data).decode("ascii")}">'


def _table(header: Sequence[str] | None, rows: Sequence[Sequence[str]]) -> str:
    head = "" if header is None else "<thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr></thead>"
    body = "".join("<tr>" + "".join(f"<td>{cell}</td>" for cell in row) + "</tr>" for row in rows)
    return f"<table>{head}<tbody>{body}</tbody></table>"


def shot_page(report: Mapping, name: str, assets: Mapping[str, Mapping]) -> str:
    """The HTML page of one shot.

    Parameters
    ----------
    report : Mapping
        The JSON report (:func:`mocapclean.report.json.build_report`).
    name : str
        The shot's name (title).
    assets : mapping of str to mapping
        Per prim: ``plots`` and ``heatmap`` (PNG bytes) and ``exr`` (the heat map's path relative
        to the page).

    Returns
    -------
    str
    """
    fps = report["input"]["frames_per_second"]
    parts = [
        f"<h1>QA report: {_e(name)}</h1>",
        _table(
            None,
            [
                ("input", f"<code>{_e(report['input']['path'])}</code>"),
                ("input sha256", f"<code>{_e(report['input']['fingerprint'])}</code>"),
                ("cleaned layer", f"<code>{_e(report['output']['path'])}</code>"),
                ("created", _e(report["created"])),
                ("command", f"<code>{_e(report['command_line'])}</code>"),
            ],
        ),
        "<h2>Verdict</h2>",
        "<ul>"
        + "".join(
            f'<li class="{"pass" if m["verdict"]["passed"] else "fail"}">{_e(m["verdict"]["line"])}</li>'
            for m in report["meshes"]
        )
        + "</ul>",
    ]
    for mesh in report["meshes"]:
        parts.append(_mesh_section(mesh, assets[mesh["prim"]], fps))
    return _document(f"QA {name}", "\n".join(parts))


def _mesh_section(mesh: Mapping, assets: Mapping, fps: float | None) -> str:
    """A mesh's part of a shot page: verdict, summary, regions, the frames to look at, plots and heat map."""
    summary, frames, prim = mesh["summary"], mesh["frames"], mesh["prim"]
    verdict = mesh["verdict"]
    parts = [
        f"<h2>{_e(prim)}</h2>",
        f'<p class="{"pass" if verdict["passed"] else "fail"}">{_e(verdict["line"])}</p>',
        _table(("summary", ""), _summary_rows(summary, fps)),
        "<h3>Regions</h3>",
        _regions_table(summary["regions"]),
        "<h3>Frames that did not converge</h3>",
        _not_converged(frames, fps),
        "<h3>Frames that moved most</h3>",
        _most_moved(frames, fps),
        "<h3>Flagged frames</h3>",
        _flagged(frames, fps),
        "<h3>Plots</h3>",
        _image(assets["plots"], f"QA plots of {prim}"),
        "<h3>Displacement heat map</h3>",
        (
            f'<p>Rows are frames, columns vertices. Full values: <a href="{_e(assets["exr"])}">{_e(assets["exr"])}</a> '
            "(OpenEXR, float32: displacement, energy_in, energy_out).</p>"
        ),
        _image(assets["heatmap"], f"displacement heat map of {prim}"),
    ]
    return "\n".join(parts)


def _summary_rows(summary: Mapping, fps: float | None) -> list:
    """The rows of a mesh's summary table: its numbers beside the thresholds they are held to."""
    thresholds = summary["thresholds"]
    ratio = summary["jitter_ratio"]
    return [
        (
            "frames",
            (
                f"{summary['n_frames']} ({timecode(summary['frame_range'][0], fps)} to "
                f"{timecode(summary['frame_range'][1], fps)})"
            ),
        ),
        (
            "vertices",
            f"{summary['n_vertices']}"
            + (f", ghost mesh {summary['n_ghost_vertices']}" if summary["n_ghost_vertices"] else ""),
        ),
        ("QA metrics", _e(summary["qa"])),
        ("jitter in / out (of the diagonal)", f"{_number(summary['jitter_in'])} / {_number(summary['jitter_out'])}"),
        ("jitter ratio out / in", f"{_number(ratio, '{:.3f}')} (allowed {thresholds['max_jitter_ratio']:.3f})"),
        (
            "curve length (4) in / out",
            (
                f"{_number(summary['curve_length_in'])} / {_number(summary['curve_length_out'])} "
                f"(ratio {_number(summary['curve_length_ratio'], '{:.3f}')})"
            ),
        ),
        (
            "largest displacement",
            (
                f"{_number(summary['displacement_max_rel'], '{:.3%}')} of the frame's diagonal "
                f"(allowed {thresholds['max_displacement']:.3%})"
            ),
        ),
        ("frames not converged", f"{summary['n_not_converged']} (allowed {thresholds['max_unconverged']})"),
        ("frames whose jitter rose", str(len(summary["flagged_times"]["jitter_rose"]))),
        ("frames whose gradient norm rose", str(len(summary["flagged_times"]["gradient_norm_rose"]))),
        (
            "bounding-box diagonal",
            (
                f"{summary['bbox_diagonal']:.4g} (per frame {summary['frame_bbox_diagonal_range'][0]:.4g}"
                f" to {summary['frame_bbox_diagonal_range'][1]:.4g})"
            ),
        ),
        ("timings", _e(", ".join(f"{k} {v:.2f}s" for k, v in summary["timings"].items()))),
    ]


def _regions_table(regions: Sequence[Mapping]) -> str:
    """The table of the regions' sizes and jitter."""
    return _table(
        ("region", "vertices", "jitter in", "jitter out", "ratio"),
        [
            (
                _e(r["name"]),
                str(r["n_vertices"]),
                _number(r["jitter_in"]),
                _number(r["jitter_out"]),
                _number(r["jitter_ratio"], "{:.3f}"),
            )
            for r in regions
        ],
    )


def _not_converged(frames: Sequence[Mapping], fps: float | None) -> str:
    """The frames that did not converge (the first :data:`LISTED_FRAMES`, the rest counted), or a line that none."""
    not_converged = [f for f in frames if not f["converged"]]
    if not not_converged:
        return "<p>None: every frame converged.</p>"
    return _table(
        ("time code", "max displacement"),
        [
            (timecode(f["time"], fps), _number(f["displacement_max_rel"], "{:.3%}"))
            for f in not_converged[:LISTED_FRAMES]
        ],
    ) + _more(not_converged)


def _most_moved(frames: Sequence[Mapping], fps: float | None) -> str:
    """The :data:`MOST_MOVED` frames with the largest relative displacement, largest first."""
    moved = sorted(
        (f for f in frames if f["displacement_max_rel"] is not None), key=lambda f: -f["displacement_max_rel"]
    )
    return _table(
        ("time code", "max displacement", "RMS displacement", "converged"),
        [
            (
                timecode(f["time"], fps),
                _number(f["displacement_max_rel"], "{:.3%}"),
                _number(f["displacement_rms_rel"], "{:.3%}"),
                "yes" if f["converged"] else '<span class="fail">no</span>',
            )
            for f in moved[:MOST_MOVED]
        ],
    )


def _flagged(frames: Sequence[Mapping], fps: float | None) -> str:
    """The flagged frames with the numbers behind their flags (the first :data:`LISTED_FRAMES`), or a line that none."""
    flagged = [f for f in frames if f["flags"]]
    if not flagged:
        return "<p>None: no frame's jitter or gradient norm rose.</p>"
    return _table(
        ("time code", "flags", "jitter in", "jitter out", "gradient norm in", "gradient norm out"),
        [
            (
                timecode(f["time"], fps),
                _e(", ".join(f["flags"])),
                _number(f["jitter_in"]),
                _number(f["jitter_out"]),
                _number(f["gradient_norm_in"]),
                _number(f["gradient_norm_out"]),
            )
            for f in flagged[:LISTED_FRAMES]
        ],
    ) + _more(flagged)


def _more(frames: Sequence) -> str:
    return (
        f"<p>and {len(frames) - LISTED_FRAMES} more (all in the JSON report).</p>"
        if len(frames) > LISTED_FRAMES
        else ""
    )


def shot_row(report: Mapping, name: str, page: str) -> dict:
    """The index's summary of one shot: its worst mesh's numbers, and the page's path."""
    meshes = report["meshes"]
    ratios = [m["summary"]["jitter_ratio"] for m in meshes if m["summary"]["jitter_ratio"] is not None]
    moved = [m["summary"]["displacement_max_rel"] for m in meshes if m["summary"]["displacement_max_rel"] is not None]
    return {
        "shot": name,
        "page": page,
        "passed": all(m["verdict"]["passed"] for m in meshes),
        "meshes": len(meshes),
        "frames": max(m["summary"]["n_frames"] for m in meshes),
        "jitter_ratio": max(ratios) if ratios else None,
        "displacement_max_rel": max(moved) if moved else None,
        "not_converged": sum(m["summary"]["n_not_converged"] for m in meshes),
        "reasons": [m["verdict"]["line"] for m in meshes if not m["verdict"]["passed"]],
    }


def _badness(row: Mapping) -> tuple:
    """Sort key, worst first: failed shots, then higher jitter ratio, displacement, unconverged frames."""
    return (row["passed"], -(row["jitter_ratio"] or 0.0), -(row["displacement_max_rel"] or 0.0), -row["not_converged"])


def index_page(rows: Sequence[Mapping]) -> str:
    """The index of several shots: one row each, worst first, sortable by clicking a column."""
    body = []
    for row in sorted(rows, key=_badness):
        cells = [
            (row["shot"], f'<a href="{_e(row["page"])}">{_e(row["shot"])}</a>'),
            (
                int(row["passed"]),
                '<span class="pass">PASS</span>' if row["passed"] else '<span class="fail">FAIL</span>',
            ),
            (row["jitter_ratio"] if row["jitter_ratio"] is not None else "", _number(row["jitter_ratio"], "{:.3f}")),
            (
                row["displacement_max_rel"] if row["displacement_max_rel"] is not None else "",
                _number(row["displacement_max_rel"], "{:.3%}"),
            ),
            (row["not_converged"], str(row["not_converged"])),
            (row["meshes"], str(row["meshes"])),
            (row["frames"], str(row["frames"])),
            ("; ".join(row["reasons"]), _e("; ".join(row["reasons"]))),
        ]
        body.append(
            "<tr>" + "".join(f'<td data-key="{_e(json.dumps(key))}">{cell}</td>' for key, cell in cells) + "</tr>"
        )
    header = ("shot", "verdict", "jitter ratio", "max displacement", "not converged", "meshes", "frames", "why")
    table = (
        '<table id="shots"><thead><tr>'
        + "".join(f'<th onclick="sortBy({k})">{_e(h)}</th>' for k, h in enumerate(header))
        + "</tr></thead><tbody>"
        + "".join(body)
        + "</tbody></table>"
    )
    script = """<script>
function sortBy(column) {
  const body = document.querySelector('#shots tbody');
  const rows = Array.from(body.rows);
  const key = row => JSON.parse(row.cells[column].dataset.key);
  const up = body.dataset.column == column && body.dataset.order != 'up';
  rows.sort((a, b) => { const x = key(a), y = key(b); return (x < y ? -1 : x > y ? 1 : 0) * (up ? 1 : -1); });
  body.dataset.column = column; body.dataset.order = up ? 'up' : 'down';
  rows.forEach(row => body.appendChild(row));
}
</script>"""
    intro = f"<h1>QA index: {len(rows)} shots</h1><p>Worst first; click a column to sort by it (again to reverse).</p>"
    return _document("QA index", intro + table + script)


def _document(title: str, body: str) -> str:
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
        f"<style>{_STYLE}</style></head><body>\n{body}\n</body></html>\n"
    )


def write_page(path, text: str) -> Path:
    """Write an HTML page atomically; return the path."""
    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
