"""``mocapclean farm-template``: a batch manifest as an Open Job Description job bundle.

Writes ``DIR/template.json`` (see :mod:`mocapclean.batch.farm`), ``DIR/configs/SHOT.toml``
(each shot's parameters, which its Clean tasks read) and ``DIR/tasks/STEP.txt`` (each step's
tasks as command lines, one per line, for farm managers that take a command file), and creates
the directories the tasks write into (chunks, assets, outputs), which must be on storage the
farm's workers share. ``openjd run DIR/template.json`` runs the job locally.
"""

from __future__ import annotations

from pathlib import Path

import click

from mocapclean.cli.options import manifest_argument, output_directory_option

__all__ = ["command", "run"]


@click.command(name="farm-template")
@manifest_argument
@output_directory_option("The job bundle directory to write.")
def command(manifest_path, directory) -> None:
    """Write the Open Job Description job bundle of the batch MANIFEST (TOML) into DIRECTORY."""
    template = run(manifest_path, directory)
    steps = template["steps"]
    tasks = sum(
        len(s["parameterSpace"]["taskParameterDefinitions"][0]["range"]) if "parameterSpace" in s else 1 for s in steps
    )
    click.echo(f"{directory / 'template.json'}: {len(steps)} steps, {tasks} tasks")


def run(manifest_path: Path, directory: Path) -> dict:
    """Plan the batch and write its job bundle; return the template.

    Raises
    ------
    ConfigError
        An invalid manifest.
    InputError
        A shot or capture that cannot be read or planned (naming it).
    OutputError
        A bundle directory that cannot be written.
    """
    from mocapclean.batch.farm import job_template, task_commands
    from mocapclean.batch.manifest import load_manifest
    from mocapclean.batch.plan import plan_shot
    from mocapclean.io import records

    manifest = load_manifest(manifest_path)
    plans = [plan_shot(manifest, shot, None) for shot in manifest.shots]
    configs = {shot.name: (directory / "configs" / f"{shot.name}.toml").resolve() for shot in manifest.shots}
    for path in [
        directory / "tasks" / "step.txt",
        *configs.values(),
        *(a.output for a in manifest.assets.values()),
        *(p.shot.output for p in plans),
        *(c.output for p in plans for c in p.chunks),
    ]:
        records.make_parent(path)
    for shot in manifest.shots:
        parameters = {**shot.config.to_dict(), "frames": None}
        records.write_toml(
            configs[shot.name],
            parameters,
            header=f"Parameters of shot {shot.name} ({manifest.path}), for its Clean tasks.",
        )
    template = job_template(manifest, plans, configs)
    for step, lines in task_commands(template).items():
        records.write_text(directory / "tasks" / f"{step}.txt", "\n".join(lines) + "\n")
    records.write_json(directory / "template.json", template)
    return template
