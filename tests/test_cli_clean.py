"""``mocapclean clean`` end to end: layer, report, exit codes, bad input (small meshes, full solver)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import grid_mesh, make_usd_cache, wave_motion

from mocapclean.cli import cli
from mocapclean.report.json import validate_report

FAST = ["--solver", "full", "--steps", "3", "--restore", "0.3", "--quiet"]


@pytest.fixture
def shot(tmp_path):
    rest, faces = grid_mesh(4, 3, quads=False)
    points = wave_motion(rest, 10, seed=4)
    return make_usd_cache(tmp_path, points, faces, normals=True, uvs=True), points


def _invoke(*args):
    return CliRunner().invoke(cli, ["clean", *map(str, args)], catch_exceptions=False)


def test_clean_writes_a_composing_layer_and_a_valid_report(shot, tmp_path):
    from pxr import Usd, UsdGeom

    path, points = shot
    output = tmp_path / "clean.usda"
    result = _invoke(path, "-o", output, *FAST, "--sublayer-source")
    assert result.exit_code in (0, 3), result.output
    report = json.loads(output.with_suffix(".report.json").read_text())
    validate_report(report)
    mesh = report["meshes"][0]
    assert len(mesh["frames"]) == 10 and mesh["summary"]["parameters"]["steps"] == 3
    stage = Usd.Stage.Open(str(output))
    prim = UsdGeom.Mesh(stage.GetPrimAtPath("/World/mesh"))
    assert list(prim.GetPointsAttr().GetTimeSamples()) == list(np.arange(1.0, 11.0))
    assert len(prim.GetExtentAttr().GetTimeSamples()) == 10
    assert len(prim.GetFaceVertexIndicesAttr().Get()) == 24 * 3
    assert UsdGeom.PrimvarsAPI(prim).GetPrimvar("st").Get() is not None
    cleaned = np.asarray(prim.GetPointsAttr().Get(5.0))
    assert not np.allclose(cleaned, points[4], atol=1e-7)


def test_restore_one_keeps_the_input(shot, tmp_path):
    path, points = shot
    output = tmp_path / "same.usda"
    assert _invoke(path, "-o", output, "--restore", "1", "--rigid", "keep", "--solver", "full", "--quiet").exit_code == 0
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(output))
    spec = layer.GetAttributeAtPath("/World/mesh.points")
    np.testing.assert_array_equal(np.asarray(layer.QueryTimeSample(spec.path, 3.0)), points[2].astype(np.float32))


@pytest.mark.parametrize(
    "args, message",
    [
        (["missing.usda"], "no such file"),
        (["{shot}", "--prim", "/World/nope"], "/World/nope"),
        (["{shot}", "--tau", "0"], "tau"),
        (["{shot}", "--restore", "1.5"], "restore"),
        (["{shot}", "--config", "{bad_config}"], "unknown key"),
        (["{text}"], "not a USD or Alembic file"),
    ],
)
def test_bad_input_exits_1_and_writes_nothing(shot, tmp_path, args, message):
    path, _ = shot
    bad_config = tmp_path / "bad.toml"
    bad_config.write_text("stepz = 3\n")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    args = [a.format(shot=path, bad_config=bad_config, text=text) for a in args]
    if args[0] == "missing.usda":
        args[0] = str(tmp_path / "missing.usda")
    output = tmp_path / "out.usda"
    result = CliRunner().invoke(cli, ["clean", *args, "-o", str(output), "--quiet"])
    assert result.exit_code == 1
    assert message in result.output and len(result.output.strip().splitlines()) == 1
    assert not output.exists() and not output.with_suffix(".report.json").exists()


def test_output_equal_to_input_is_refused(shot):
    path, _ = shot
    result = CliRunner().invoke(cli, ["clean", str(path), "-o", str(path), "--quiet"])
    assert result.exit_code == 1 and "overwrite" in result.output


def test_subprocess_run_prints_farm_progress(shot, tmp_path):
    path, _ = shot
    output = tmp_path / "sub.usdc"
    exe = Path(sys.executable).with_name("mocapclean")
    run = subprocess.run([str(exe), "clean", str(path), "-o", str(output), "--solver", "full", "--steps", "2", "--restore", "0.5"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode in (0, 3), run.stderr
    assert "Progress: 100%" in run.stderr and "window 1/1" in run.stderr
    assert output.exists() and output.with_suffix(".report.json").exists()
