"""The ``mocapclean`` command line.

One module per command (``mocapclean.cli.<command>``), each exposing a click command named
``command`` built over a frozen config dataclass. Commands are imported lazily so that
``mocapclean --help`` and short commands do not pay for importing pxr, scipy or pymeshlab.
Exceptions of :mod:`mocapclean.errors` are mapped to exit codes here and nowhere else.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import signal
import sys

import click

from mocapclean import __version__
from mocapclean.cli.options import FILE
from mocapclean.errors import MocapCleanError
from mocapclean.io import atomic

__all__ = ["COMMANDS", "FILE", "LazyGroup", "cli", "exit_code_for", "main"]

#: command name -> (module, one-line help shown by ``mocapclean --help``)
COMMANDS = {
    "inspect": (
        "mocapclean.cli.inspect",
        "List animated meshes of a USD or Alembic cache and whether they can be cleaned.",
    ),
    "prepare": (
        "mocapclean.cli.prepare",
        "Derive the PCA subspace and ghost mesh of an asset once, into an asset file.",
    ),
    "clean": ("mocapclean.cli.clean", "Clean the motion of animated meshes; write a cleaned layer and a JSON report."),
    "report": ("mocapclean.cli.report", "Render QA pages, plots and EXR heat maps of clean's JSON reports."),
    "assemble": (
        "mocapclean.cli.assemble",
        "Merge the chunk layers of a shot (clean --handles) into one cleaned layer.",
    ),
    "batch": ("mocapclean.cli.batch", "Clean the shots of a batch manifest in chunks on Dask distributed."),
    "farm-template": (
        "mocapclean.cli.farm_template",
        "Write an Open Job Description job bundle for a batch manifest (render farms).",
    ),
    "geodesic": ("mocapclean.cli.geodesic", "Compute a discrete geodesic (elastic in-between) between two poses."),
    "bezier": ("mocapclean.cli.bezier", "Compute a Bezier curve in shape space through control poses (de Casteljau)."),
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported only when they are run."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [name for name, (module, _) in COMMANDS.items() if _module_exists(module)]

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS or not _module_exists(COMMANDS[name][0]):
            return None
        module = importlib.import_module(COMMANDS[name][0])
        return module.command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][1]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def _module_exists(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def exit_code_for(error: BaseException) -> int:
    """The process exit code for an exception raised by a command (see :mod:`mocapclean.errors`)."""
    if isinstance(error, MocapCleanError):
        return error.exit_code
    if isinstance(error, KeyboardInterrupt):
        return 128 + signal.SIGINT
    return 1


def _cancel(signum: int, frame) -> None:
    """Cancel the run on SIGINT or SIGTERM: remove its temporary files, stop its workers, exit 128 + signal.

    The process exits from the handler, so no library code (pxr's import catches
    KeyboardInterrupt) can swallow the cancel. Outputs being renamed into place are safe: a
    transaction holds these signals back and rolls back when one is pending.
    """
    atomic.remove_live_temporaries()
    if "multiprocessing" in sys.modules:
        for child in sys.modules["multiprocessing"].active_children():
            child.kill()
    os.write(2, f"mocapclean: cancelled ({signal.Signals(signum).name}); no partial output was left\n".encode())
    os._exit(128 + signum)


class _Group(LazyGroup):
    """The top-level group: maps library errors to one stderr line and an exit code, in one place."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except MocapCleanError as error:
            click.echo(f"mocapclean: error: {error}", err=True)
            ctx.exit(exit_code_for(error))
        except KeyboardInterrupt as error:
            click.echo("mocapclean: interrupted; no partial output was left", err=True)
            ctx.exit(exit_code_for(error))


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="mocapclean")
def cli() -> None:
    """Clean the motion of deformable meshes (4D capture, animation caches) in USD and Alembic.

    Exit codes: 0 success, 1 bad input or failure, 2 usage error,
    3 outputs written but some frames did not converge or exceeded QA thresholds.
    """


def main() -> None:
    """Console entry point: SIGINT and SIGTERM cancel the run alike (before any command is imported)."""
    for signum in atomic.CANCEL_SIGNALS:
        signal.signal(signum, _cancel)
    cli(prog_name="mocapclean")
