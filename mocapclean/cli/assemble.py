"""``mocapclean assemble``: merge the chunk layers of a shot into one cleaned layer and report.

Each chunk is a layer of ``mocapclean clean SRC --frames A:B --handles N -o CHUNK`` and its
report (``CHUNK`` with ``.report.json``). The chunks must be of one source, one set of meshes and
one set of parameters, and cover a range of the source's samples without gaps or overlaps. The
time samples are copied into one layer, which stands alone (the chunks can be deleted) and composes
over the source like ``clean``'s layer, where value clips would leave several files and hold the
first and last clip's values outside the range; see :func:`mocapclean.io.assemble_chunks`.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from mocapclean.cli.options import NOT_A_DIRECTORY

__all__ = ["command", "run"]


@click.command(name="assemble")
@click.argument("chunks", nargs=-1, required=True, type=NOT_A_DIRECTORY)
@click.option("-o", "--output", required=True, type=NOT_A_DIRECTORY, help="The assembled layer (.usda/.usdc/.usd).")
@click.option(
    "--report", "report_path", type=NOT_A_DIRECTORY, help="The merged JSON report; default OUTPUT with .report.json."
)
def command(chunks, output, report_path) -> None:
    """Merge the CHUNK layers of one shot (clean --handles) into one cleaned layer OUTPUT."""
    run(tuple(chunks), output, report_path, command_line=("mocapclean", *sys.argv[1:]))


def run(
    chunks: tuple[Path, ...], output: Path, report_path: Path | None = None, *, command_line=(), metadata=None
) -> dict:
    """Assemble the layer, then write the merged report; return the report.

    ``metadata`` goes into the layer (see :func:`mocapclean.io.assemble_chunks`).

    Raises
    ------
    InputError
        A chunk or its report is missing or is not a chunk; the chunks disagree or leave a gap
        or overlap.
    OutputError
        An output that is an input, or cannot be written.
    QualityWarning
        After writing, when frames of a chunk did not converge or exceeded the QA thresholds
        (exit 3, as the chunk itself).
    """
    from mocapclean import io
    from mocapclean.config import CleanConfig
    from mocapclean.errors import InputError, QualityWarning
    from mocapclean.io import checks
    from mocapclean.report import json as report_json

    report_path = report_path if report_path is not None else output.with_suffix(".report.json")
    reports = []
    for chunk in chunks:
        path = chunk.with_suffix(".report.json")
        checks.require_input_file(path)
        try:
            reports.append(report_json.upgraded_report(json.loads(path.read_text())))
        except (OSError, ValueError) as error:
            raise InputError(f"{path}: not a readable report of chunk {chunk} ({error})") from None
    checks.refuse_overwrite(report_path, [*chunks, output, *(c.with_suffix(".report.json") for c in chunks)])
    summary = io.assemble_chunks(chunks, output, metadata=metadata)
    report = report_json.merge_reports(
        reports,
        command_line=list(command_line) or ["mocapclean", "assemble", *map(str, chunks)],
        output_path=output,
        parameters=summary["parameters"],
    )
    report_json.write_report(report_path, report)
    thresholds = {name: summary["parameters"][name] for name in ("qa_max_displacement", "qa_max_unconverged")}
    violations = report_json.summarize_quality(report, CleanConfig(**thresholds).qa_thresholds())
    if violations:
        raise QualityWarning(f"outputs written ({output}, {report_path}), but: " + "; ".join(violations))
    return report
