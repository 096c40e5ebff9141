"""What a pipeline reads besides the points: prim paths, time and unit metadata, primvars, and what inspect claims."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import grid_mesh, make_abc_cache, make_usd_cache, wave_motion
from shapes import bend, box_mesh

EXE = str(Path(sys.executable).with_name("mocapclean"))


def _run(*args):
    run = subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return run


@pytest.fixture
def poses(tmp_path):
    """Four bent poses of a box at /Asset/geo/body, 30 time codes/s, Z up, metres, with UVs and normals."""
    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 3.0))
    directions = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    controls = bend(V, [0.0, np.pi / 3, np.pi / 3, 0.0], direction=directions)
    return make_usd_cache(
        tmp_path,
        controls,
        F,
        name="poses.usda",
        prim="/Asset/geo/body",
        fps=30.0,
        up_axis="Z",
        meters_per_unit=1.0,
        uvs=True,
        normals=True,
    )


def _check_like_the_source(output: Path, source: Path):
    from pxr import Usd, UsdGeom

    stage, original = Usd.Stage.Open(str(output)), Usd.Stage.Open(str(source))
    assert stage.GetTimeCodesPerSecond() == 30.0 and stage.GetFramesPerSecond() == 30.0
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Asset/geo/body"))
    assert mesh and stage.GetDefaultPrim().GetPath() == "/Asset"
    st, source_st = (
        UsdGeom.PrimvarsAPI(UsdGeom.Mesh(s.GetPrimAtPath("/Asset/geo/body"))).GetPrimvar("st")
        for s in (stage, original)
    )
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    np.testing.assert_array_equal(np.asarray(st.Get()), np.asarray(source_st.Get()))
    # The normals belonged to the source's points.
    assert not mesh.GetNormalsAttr().HasAuthoredValue()


def test_geodesic_output_keeps_the_source_prim_time_units_and_primvars(poses, tmp_path):
    output = tmp_path / "geodesic.usda"
    _run("geodesic", poses, "--from", "1", "--to", "2", "--shapes", "4", "--basis-size", "8", "-o", output)
    _check_like_the_source(output, poses)


def test_bezier_output_keeps_the_source_prim_time_units_and_primvars(poses, tmp_path):
    output = tmp_path / "curve.usda"
    _run(
        "bezier",
        poses,
        "--control",
        "1,2,3,4",
        "--shapes",
        "6",
        "--auxiliary-shapes",
        "4",
        "--basis-size",
        "12",
        "-o",
        output,
    )
    _check_like_the_source(output, poses)


def test_clean_takes_ghost_vertices(tmp_path):
    rest, faces = grid_mesh(12, 10, quads=False)
    path = make_usd_cache(tmp_path, wave_motion(rest, 8, seed=1), faces)
    output = tmp_path / "out.usda"
    _run("clean", path, "-o", output, "--ghost-vertices", "40", "--steps", "2", "--quiet")
    summary = json.loads(output.with_suffix(".report.json").read_text())["meshes"][0]["summary"]
    assert summary["parameters"]["ghost_vertices"] == 40
    assert summary["n_ghost_vertices"] < len(rest)


def test_inspect_claims_no_units_for_alembic_and_says_what_verify_read(tmp_path):
    pytest.importorskip("alembic3d")
    rest, faces = grid_mesh(4, 3)
    abc = make_abc_cache(tmp_path, wave_motion(rest, 6), faces)
    listing = _run("inspect", abc).stdout
    assert "up axis and units not stored" in listing and "m/unit" not in listing
    document = json.loads(_run("inspect", abc, "--json").stdout)
    assert document["up_axis"] is None and document["meters_per_unit"] is None and document["verified"] is False
    assert "verified:" not in listing
    verified = _run("inspect", abc, "--verify").stdout
    assert f"verified: all 6 samples read, {len(rest)} vertices each" in verified
    assert json.loads(_run("inspect", abc, "--verify", "--json").stdout)["verified"] is True


def test_clean_says_what_the_layer_blocks(tmp_path):
    from pxr import Sdf

    rest, faces = grid_mesh(4, 3)
    path = make_usd_cache(tmp_path, wave_motion(rest, 6), faces, normals=True, uvs=True)
    output = tmp_path / "out.usda"
    run = _run("clean", path, "-o", output, "--solver", "full", "--steps", "2")
    assert "/World/mesh: normals blocked at the cleaned times (they follow the points)" in run.stderr
    meshes = Sdf.Layer.FindOrOpen(str(output)).customLayerData["mocapclean"]["meshes"]
    assert list(meshes["/World/mesh"]["blocked"]) == ["normals"]
