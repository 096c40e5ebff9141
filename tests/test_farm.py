"""``mocapclean farm-template``: the Open Job Description bundle of a manifest, run locally with ``openjd run``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mocapclean.cli import cli
from test_batch import _write_batch
from test_chunks import _diagonal, composed


def _bundle(tmp_path, shots):
    manifest = _write_batch(tmp_path, shots=shots)
    bundle = tmp_path / "bundle"
    result = CliRunner().invoke(cli, ["farm-template", str(manifest), "-o", str(bundle)])
    assert result.exit_code == 0, result.output
    return bundle, json.loads((bundle / "template.json").read_text())


def test_the_template_has_a_prepare_step_per_asset_a_clean_step_of_chunks_and_an_assemble_step_per_shot(tmp_path):
    _, template = _bundle(tmp_path, (0, 1, 2))
    assert template["specificationVersion"] == "jobtemplate-2023-09"
    steps = {step["name"]: step for step in template["steps"]}
    assert sorted(steps) == sorted(
        [
            "Prepare-grid",
            "Prepare-quads",
            *(f"{kind}-{shot}" for kind in ("Clean", "Assemble") for shot in ("sh010", "sh020", "sh030")),
        ]
    )
    assert steps["Clean-sh020"]["dependencies"] == [{"dependsOn": "Prepare-grid"}]
    assert steps["Assemble-sh020"]["dependencies"] == [{"dependsOn": "Clean-sh020"}]
    frames = steps["Clean-sh020"]["parameterSpace"]["taskParameterDefinitions"][0]["range"]
    # sh020 keeps 5..25: 21 samples in chunks of at most 10, with handles clipped to the range.
    assert frames == ["5.0:11.0", "12.0:18.0", "19.0:25.0"]
    handles = steps["Clean-sh020"]["parameterSpace"]["taskParameterDefinitions"][1]["range"]
    assert handles[0].startswith("0:") and handles[-1].endswith(":0")


def test_openjd_run_of_the_bundle_gives_the_layer_of_clean(tmp_path):
    openjd = Path(sys.executable).with_name("openjd")
    if not openjd.exists():
        pytest.skip("openjd-cli is not installed (the dev extra has it)")
    bundle, _ = _bundle(tmp_path, (2,))
    exe = Path(sys.executable).with_name("mocapclean")
    run = subprocess.run(
        [str(openjd), "run", str(bundle / "template.json"), "-p", f"MocapClean={exe}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "openjd_progress: 100" in run.stdout and "Progress: 100%" in run.stdout
    alone = tmp_path / "alone.usdc"
    config = tmp_path / "tolerance.toml"
    config.write_text("solver_tol = 1e-6\n")
    result = CliRunner().invoke(
        cli,
        [
            "clean",
            str(tmp_path / "sh030.usda"),
            "-o",
            str(alone),
            "--asset",
            str(tmp_path / "work" / "assets" / "quads.npz"),
            "--config",
            str(config),
            "--steps",
            "3",
            "--restore",
            "0.3",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    times = np.arange(1, 25)
    farm = composed(tmp_path / "out" / "sh030.usdc", tmp_path / "sh030.usda", times)
    single = composed(alone, tmp_path / "sh030.usda", times)
    assert np.abs(farm - single).max() < 1e-3 * _diagonal(single)


def test_the_bundle_lists_every_task_as_a_command_line(tmp_path):
    import shlex

    bundle, template = _bundle(tmp_path, (1,))
    lines = (bundle / "tasks" / "Clean-sh020.txt").read_text().splitlines()
    assert len(lines) == 3
    first = shlex.split(lines[0])
    assert first[:3] == ["mocapclean", "clean", str(tmp_path / "sh020.usda")]
    assert first[first.index("--frames") + 1] == "5.0:11.0" and first[first.index("--handles") + 1].startswith("0:")
    assert shlex.split((bundle / "tasks" / "Assemble-sh020.txt").read_text())[-2:] == [
        "-o",
        str(tmp_path / "out" / "sh020.usdc"),
    ]
    assert (bundle / "tasks" / "Prepare-grid.txt").read_text().startswith("mocapclean prepare ")
