"""Click parameter types and options that several commands share, so that they check and read alike."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import click

__all__ = [
    "DIRECTORY",
    "FILE",
    "NOT_A_DIRECTORY",
    "ChoiceWithAliases",
    "choice_option",
    "manifest_argument",
    "output_directory_option",
    "quiet_option",
]

#: The type of every file argument the command checks itself, so that a missing, unreadable or
#: directory path is one line and exit 1 (click's own check exits 2).
FILE = click.Path(path_type=Path, readable=False)
#: A file path that click refuses when it names a directory (exit 2).
NOT_A_DIRECTORY = click.Path(path_type=Path, dir_okay=False)
#: A directory path that click refuses when it names a file (exit 2).
DIRECTORY = click.Path(path_type=Path, file_okay=False)

#: ``--quiet``: no progress lines.
quiet_option = click.option("--quiet", is_flag=True, help="No progress on stderr.")
#: The batch manifest (TOML) of ``batch`` and ``farm-template``.
manifest_argument = click.argument("manifest_path", metavar="MANIFEST", type=NOT_A_DIRECTORY)


class ChoiceWithAliases(click.Choice):
    """A :class:`click.Choice` that also takes earlier spellings of its choices, given as the choice, not in help."""

    def __init__(self, choices: Sequence[str], aliases: Mapping[str, str]):
        super().__init__(choices)
        self.aliases = dict(aliases)

    def convert(self, value, param, ctx):
        return super().convert(self.aliases.get(value, value), param, ctx)


def choice_option(flag: str, choices: Sequence[str], help: str, aliases: Mapping[str, str] | None = None):
    """An option of one of ``choices``, the first by default; ``aliases``: earlier spellings still taken."""
    return click.option(
        flag, type=ChoiceWithAliases(choices, aliases or {}), default=choices[0], show_default=True, help=help
    )


def output_directory_option(help: str):
    """The required ``-o/--output`` directory a command writes into, passed as ``directory``."""
    return click.option("-o", "--output", "directory", required=True, type=DIRECTORY, help=help)
