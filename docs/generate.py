"""Regenerate the reference parts of docs/cli.md and docs/report.md from the code.

    python docs/generate.py          # rewrite the generated regions
    python docs/generate.py --check  # exit 1, naming them, if they are out of date

A generated region runs from ``<!-- generated: NAME -->`` to ``<!-- end: NAME -->``. The command
reference comes from the click commands (what ``--help`` prints), the config reference from
:class:`mocapclean.config.CleanConfig` (its docstring, defaults and checks), the report reference
from ``mocapclean/report/schema.json``. Everything outside the regions is written by hand.
``tests/test_docs.py`` fails when a region is out of date.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
import sys
from pathlib import Path

import click

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent


def _cell(text: str) -> str:
    """Text for a Markdown table cell: one line, pipes escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _paragraphs(text: str) -> str:
    return "\n\n".join(" ".join(block.split()) for block in inspect.cleandoc(text or "").split("\n\n") if block.strip())


def _command_reference(name: str, command: click.Command, parent: click.Context) -> list[str]:
    ctx = click.Context(command, info_name=name, parent=parent)
    lines = [f"### `{parent.info_name} {name}`", "", "```", command.get_usage(ctx), "```", ""]
    lines += [_paragraphs(command.help), ""]
    # The arguments are in the usage line; the options as --help lists them.
    rows = [param.get_help_record(ctx) for param in command.get_params(ctx) if isinstance(param, click.Option)]
    lines += ["| option | meaning |", "|---|---|"]
    lines += [f"| `{_cell(opts)}` | {_cell(help_text)} |" for opts, help_text in (row for row in rows if row)]
    return [*lines, ""]


def commands_region() -> str:
    """Every command: usage, description and options, as ``--help`` shows them."""
    from mocapclean.cli import cli

    root = click.Context(cli, info_name="mocapclean", **cli.context_settings)
    lines = []
    for name in cli.list_commands(root):
        lines += _command_reference(name, cli.get_command(root, name), root)
    return "\n".join(lines).rstrip("\n")


def _attribute_docs() -> dict[str, str]:
    """Field name -> description, from the ``Attributes`` section of CleanConfig's docstring."""
    from mocapclean.config import CleanConfig

    text = inspect.cleandoc(CleanConfig.__doc__ or "")
    section = text.split("Attributes\n----------\n", 1)[1]
    docs, names, body = {}, [], []
    for line in section.splitlines() + ["end : -"]:
        if line and not line.startswith(" "):
            for field in names:
                docs[field] = " ".join(" ".join(body).split())
            names = [part.strip() for part in line.split(" : ", 1)[0].split(",")]
            body = []
        else:
            body.append(line.strip())
    return {name: re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text).replace("``", "`") for name, text in docs.items()}


def _toml(value) -> str:
    if value is None:
        return "not set"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, tuple):
        return "`[]`" if not value else f"`{list(value)}`"
    return f"`{value!r}`"


def config_region() -> str:
    """Every key of a clean config: default, allowed values, the clean option that overrides it, meaning."""
    from mocapclean import config
    from mocapclean.cli import cli

    clean = cli.get_command(click.Context(cli, info_name="mocapclean"), "clean")
    options = {param.name: param.opts[-1] for param in clean.params if isinstance(param, click.Option)}
    docs = _attribute_docs()
    allowed = {
        "frames": 'inclusive time codes `"START:END"` or `[START, END]`; either end may be left open',
        "pin_frames": 'frame numbers and inclusive ranges, `"1,5,10-20"` or `[1, 5, [10, 20]]`',
        "sublayer_source": "`true` or `false`",
    }
    together = {
        "overlap": "; below `window`",
        "subspace_min": "; at most `subspace_max`",
    }
    lines = []
    for field in dataclasses.fields(config.CleanConfig):
        key = field.name
        if key in config._CHOICES:
            rule = "one of " + ", ".join(f'`"{choice}"`' for choice in config._CHOICES[key])
        elif key in config._RANGES:
            rule = f"`{config._RANGES[key][4]}`"
        else:
            rule = allowed[key]
        if key in config._AUTO:
            rule += ', or `"auto"`'
        rule += together.get(key, "")
        option = f"; `clean {options[key]}`" if key in options else ""
        lines.append(f"- **`{key}`** = {_toml(field.default)} ({rule}{option}): {docs[key]}")
    return "\n".join(lines)


def _type(schema: dict, defs: dict) -> str:
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        return {
            "number_or_null": "number or null",
            "nonnegative_or_null": "number >= 0 or null",
            "region_values": "array: per region, number >= 0 or null",
            "notes": "object: field -> why it is null",
            "frame": "object: frame record",
            "summary": "object: summary",
            "mesh": "object: mesh",
            "timings": "object: seconds per phase",
        }[name]
    if "const" in schema:
        return f'`"{schema["const"]}"`'
    if "enum" in schema:
        return "one of " + ", ".join(f'`"{value}"`' for value in schema["enum"])
    kinds = schema.get("type", "object")
    kinds = [kinds] if isinstance(kinds, str) else kinds
    text = " or ".join(kinds)
    if "array" in kinds and "items" in schema:
        text = f"array of ({_type(schema['items'], defs)})"
    for bound, sign in (("minimum", ">="), ("exclusiveMinimum", ">")):
        if bound in schema:
            text = text.replace(kinds[0], f"{kinds[0]} {sign} {schema[bound]}", 1)
    return text


def _fields(title: str, schema: dict, defs: dict) -> list[str]:
    lines = [f"#### {title}", ""]
    if schema.get("description"):
        lines += [schema["description"], ""]
    lines += ["| field | type | meaning |", "|---|---|---|"]
    required = set(schema.get("required", ()))
    for name, field in schema["properties"].items():
        meaning = field.get("description") or defs.get(field.get("$ref", "").rsplit("/", 1)[-1], {}).get(
            "description", ""
        )
        mark = "" if name in required else " (optional)"
        lines.append(f"| `{name}`{mark} | {_cell(_type(field, defs))} | {_cell(meaning)} |")
    return [*lines, ""]


def report_region() -> str:
    """Every field of the JSON report, from its schema."""
    schema = json.loads((ROOT / "mocapclean" / "report" / "schema.json").read_text())
    defs = schema["$defs"]
    summary = defs["summary"]["properties"]
    parts = [
        ("The report", schema),
        ("`input`", schema["properties"]["input"]),
        ("`output`", schema["properties"]["output"]),
        ("`meshes[]`", defs["mesh"]),
        ("`meshes[].frames[]`: one record per frame", defs["frame"]),
        ("`meshes[].summary`", defs["summary"]),
        ("`meshes[].summary.regions[]`", summary["regions"]["items"]),
        ("`meshes[].summary.flagged_times`", summary["flagged_times"]),
        ("`meshes[].summary.thresholds`", summary["thresholds"]),
        ("`meshes[].summary.timings`", defs["timings"]),
        ("`meshes[].verdict`", defs["mesh"]["properties"]["verdict"]),
    ]
    lines = []
    for title, part in parts:
        lines += _fields(title, part, defs)
    return "\n".join(lines).rstrip("\n")


REGIONS = {
    DOCS / "cli.md": {"commands": commands_region, "config": config_region},
    DOCS / "report.md": {"report": report_region},
}


def _replaced(text: str, name: str, body: str, path: Path) -> str:
    pattern = re.compile(rf"(<!-- generated: {name} -->\n).*?(<!-- end: {name} -->)", re.DOTALL)
    if not pattern.search(text):
        raise SystemExit(f"{path}: no generated region '{name}'")
    return pattern.sub(lambda match: match.group(1) + body + "\n" + match.group(2), text)


def stale() -> list[str]:
    """The generated regions that differ from what the code gives now ("FILE: NAME")."""
    out = []
    for path, regions in REGIONS.items():
        text = path.read_text()
        for name, build in regions.items():
            if _replaced(text, name, build(), path) != text:
                out.append(f"{path.relative_to(ROOT)}: {name}")
    return out


def main(argv: list[str]) -> int:
    if argv == ["--check"]:
        old = stale()
        for region in old:
            print(f"out of date: {region} (run python docs/generate.py)", file=sys.stderr)
        return 1 if old else 0
    if argv:
        print(__doc__, file=sys.stderr)
        return 2
    for path, regions in REGIONS.items():
        text = path.read_text()
        for name, build in regions.items():
            text = _replaced(text, name, build(), path)
        path.write_text(text)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main(sys.argv[1:]))
