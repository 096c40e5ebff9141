"""The documentation agrees with the code: generated references are current, documented commands exist."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import click
import pytest

from mocapclean.cli import cli

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "pipelines" / "README.md"]


def _generator():
    spec = importlib.util.spec_from_file_location("docs_generate", ROOT / "docs" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _commands() -> dict[str, set[str]]:
    """Command name -> its option strings (the group's own options under '')."""
    root = click.Context(cli, info_name="mocapclean", **cli.context_settings)
    options = {"": {opt for param in cli.params for opt in param.opts + param.secondary_opts}}
    for name in cli.list_commands(root):
        command = cli.get_command(root, name)
        ctx = click.Context(command, info_name=name, parent=root)
        options[name] = {opt for param in command.get_params(ctx) for opt in param.opts + param.secondary_opts}
    return options


def _invocations(text: str):
    """Every ``mocapclean COMMAND ...`` in code (shell blocks, line by line, and inline code spans)."""
    fenced = re.findall(r"^```([^\n]*)\n(.*?)^```", text, flags=re.DOTALL | re.MULTILINE)
    shell = [block for language, block in fenced if language.strip() not in ("python", "toml", "usda")]
    lines = [line for block in shell for line in block.replace("\\\n", " ").splitlines()]
    spans = re.findall(r"`([^`\n]+)`", re.sub(r"^```.*?^```", "", text, flags=re.DOTALL | re.MULTILINE))
    for code in lines + spans:
        code = code.split("  #", 1)[0]
        for match in re.finditer(r"(?:^|[\s/$])mocapclean(?: +([a-z][a-z-]*))?((?: +[^ ]+)*)", code):
            yield match.group(1) or "", match.group(2)


def test_generated_references_are_current():
    assert _generator().stale() == [], "run: python docs/generate.py"


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda path: str(path.relative_to(ROOT)))
def test_documented_commands_and_options_exist(document):
    commands = _commands()
    for name, rest in _invocations(document.read_text()):
        command = name if name in commands else ""
        if name and name not in commands:
            # `mocapclean prepare` is a command; "mocapclean cleans ..." in code would be prose.
            pytest.fail(f"{document.name}: 'mocapclean {name}' is not a command")
        for option in re.findall(r"(?<![\w-])(--?[a-z][a-z-]*)", rest):
            assert option in commands[command] | {"--help"}, f"{document.name}: mocapclean {name} has no {option}"


def test_readme_keeps_the_commands_ci_and_newcomers_run():
    readme = (ROOT / "README.md").read_text()
    dev = (ROOT / "dev").read_text()
    for command in ("./dev demo", "./dev test", "./dev lint"):
        assert command in readme
        assert f"  {command.split()[1]})" in dev
    assert "./dev lint" in (ROOT / ".ci" / "run").read_text() and "./dev test" in (ROOT / ".ci" / "run").read_text()
