"""A batch as an Open Job Description job template (``jobtemplate-2023-09``), for render farms.

One step per task kind and subject, every task a ``mocapclean`` command line:

- ``Prepare-ASSET``: ``mocapclean prepare CAPTURES --prim PRIM -o ASSET.npz``;
- ``Clean-SHOT``: one task per chunk (task parameters ``Frames``, ``Handles`` and ``Chunk``,
  associated one to one), ``mocapclean clean INPUT --frames F --handles H --config SHOT.toml
  [--asset ASSET.npz] -o CHUNK``; depends on its asset's Prepare step;
- ``Assemble-SHOT``: ``mocapclean assemble CHUNK... -o OUTPUT``; depends on the shot's Clean step.

The executable is the job parameter ``MocapClean`` (default ``mocapclean`` on the worker's PATH).
Each command prints ``Progress: NN%`` and ``openjd_progress: NN`` lines.
"""

from __future__ import annotations

from pathlib import Path

from mocapclean.batch.manifest import Asset, Manifest
from mocapclean.batch.plan import ShotPlan

__all__ = ["SPECIFICATION", "job_template", "task_commands"]

SPECIFICATION = "jobtemplate-2023-09"


def job_template(manifest: Manifest, plans: list[ShotPlan], configs: dict[str, Path]) -> dict:
    """The job template of a batch (JSON-ready).

    Parameters
    ----------
    manifest : Manifest
    plans : list of ShotPlan
        Every shot's chunks.
    configs : dict of str to pathlib.Path
        Shot name -> the TOML config its Clean tasks read (the shot's parameters without frames).

    Returns
    -------
    dict
    """
    steps = [_prepare_step(asset) for asset in manifest.assets.values()]
    for plan in plans:
        steps += [_clean_step(manifest, plan, configs[plan.shot.name]), _assemble_step(plan)]
    return {
        "specificationVersion": SPECIFICATION,
        "name": f"mocapclean batch {manifest.path.stem}",
        "parameterDefinitions": [
            {
                "name": "MocapClean",
                "type": "STRING",
                "default": "mocapclean",
                "description": "The mocapclean executable on the workers.",
            },
        ],
        "steps": steps,
    }


def _run(args: list[str]) -> dict:
    return {"actions": {"onRun": {"command": "{{Param.MocapClean}}", "args": [str(arg) for arg in args]}}}


def _prepare_step(asset: Asset) -> dict:
    return {"name": f"Prepare-{asset.name}", "script": _run(asset.prepare_args())}


def _clean_step(manifest: Manifest, plan: ShotPlan, config: Path) -> dict:
    shot = plan.shot
    prims = [arg for prim in shot.prims for arg in ("--prim", prim)]
    asset = [] if shot.asset is None else ["--asset", manifest.assets[shot.asset].output]
    args = [
        "clean",
        shot.input,
        *prims,
        "--config",
        config,
        "--solver",
        shot.solver,
        *asset,
        "--frames",
        "{{Task.Param.Frames}}",
        "--handles",
        "{{Task.Param.Handles}}",
        "-o",
        "{{Task.Param.Chunk}}",
    ]
    step = {
        "name": f"Clean-{shot.name}",
        "parameterSpace": {
            "taskParameterDefinitions": [
                {"name": "Frames", "type": "STRING", "range": [c.frames_option for c in plan.chunks]},
                {"name": "Handles", "type": "STRING", "range": [c.handles_option for c in plan.chunks]},
                {"name": "Chunk", "type": "STRING", "range": [str(c.output) for c in plan.chunks]},
            ],
            # One task per chunk: the three parameters go together, not as a product.
            "combination": "(Frames, Handles, Chunk)",
        },
        "script": _run(args),
    }
    if shot.asset is not None:
        step["dependencies"] = [{"dependsOn": f"Prepare-{shot.asset}"}]
    return step


def _assemble_step(plan: ShotPlan) -> dict:
    args = ["assemble", *(c.output for c in plan.chunks), "-o", plan.shot.output]
    return {
        "name": f"Assemble-{plan.shot.name}",
        "dependencies": [{"dependsOn": f"Clean-{plan.shot.name}"}],
        "script": _run(args),
    }


def task_commands(template: dict, executable: str = "mocapclean") -> dict[str, list[str]]:
    """Every step's tasks as shell command lines, for farm managers without Open Job Description.

    Parameters
    ----------
    template : dict
        From :func:`job_template`.
    executable : str
        What ``{{Param.MocapClean}}`` becomes.

    Returns
    -------
    dict of str to list of str
        Step name -> one shell-quoted command per task, in task order.
    """
    import shlex

    commands = {}
    for step in template["steps"]:
        action = step["script"]["actions"]["onRun"]
        definitions = step.get("parameterSpace", {}).get("taskParameterDefinitions", [])
        # The parameters are associated one to one (see _clean_step), so task k takes value k of each.
        rows = [
            dict(zip((d["name"] for d in definitions), values)) for values in zip(*(d["range"] for d in definitions))
        ] or [{}]
        lines = []
        for row in rows:
            args = [action["command"], *action["args"]]
            for name, value in [("Param.MocapClean", executable), *((f"Task.Param.{k}", v) for k, v in row.items())]:
                args = [arg.replace("{{" + name + "}}", value) for arg in args]
            lines.append(shlex.join(args))
        commands[step["name"]] = lines
    return commands
