"""``mocapclean clean`` end to end: composed layer, Alembic, report, corner smoothing, exit codes, bad input.

Small meshes and the full-order solver throughout, so that the whole file runs in seconds.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import grid_mesh, make_abc_cache, make_usd_cache, wave_motion
from mocapclean import io
from mocapclean.clean import build_model, clean_curve, jitter
from mocapclean.cli import cli
from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology
from mocapclean.report.json import validate_report
from shapes import bend, box_mesh

CONFIGS = Path(__file__).resolve().parent.parent / "sample_configs"

FAST = ["--solver", "full", "--steps", "3", "--restore", "0.3", "--quiet"]


@pytest.fixture
def shot(tmp_path):
    rest, faces = grid_mesh(4, 3, quads=False)
    points = wave_motion(rest, 10, seed=4)
    return make_usd_cache(tmp_path, points, faces, normals=True, uvs=True), points


def _invoke(*args):
    return CliRunner().invoke(cli, ["clean", *map(str, args)], catch_exceptions=False)


def _cleaned_by_the_library(path, prim):
    """What the library's in-memory clean gives for the cache's points with the FAST parameters."""
    mesh = io.read_info(path).mesh(prim)
    topology = MeshTopology.from_polygons(mesh.face_vertex_counts, mesh.face_vertex_indices, mesh.n_vertices)
    return clean_curve(
        io.read_points(path, prim), topology, CleanConfig(steps=3, restore=0.3), times=mesh.times, solver="full"
    ).points


@pytest.mark.parametrize("sublayer_source", [True, False], ids=["sublayer-source", "composed-by-pipeline"])
def test_composed_layer_plays_the_cleaned_points_over_the_source(shot, tmp_path, sublayer_source):
    from pxr import Sdf, Usd, UsdGeom

    path, points = shot
    output = tmp_path / "clean.usda"
    result = _invoke(path, "-o", output, *FAST, *(["--sublayer-source"] if sublayer_source else []))
    assert result.exit_code == 0, result.output
    report = json.loads(output.with_suffix(".report.json").read_text())
    validate_report(report)
    assert len(report["meshes"][0]["frames"]) == 10 and report["meshes"][0]["summary"]["parameters"]["steps"] == 3
    layer = Sdf.Layer.FindOrOpen(str(output))
    # The layer holds only the changed attributes; topology and primvars stay in the source.
    assert layer.GetAttributeAtPath("/World/mesh.faceVertexIndices") is None
    assert layer.GetAttributeAtPath("/World/mesh.primvars:st") is None
    if sublayer_source:
        stage = Usd.Stage.Open(str(output))
    else:
        root = Sdf.Layer.CreateAnonymous(".usda")
        root.subLayerPaths = [str(output), str(path)]
        stage = Usd.Stage.Open(root)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/mesh"))
    source_stage = Usd.Stage.Open(str(path))
    original = UsdGeom.Mesh(source_stage.GetPrimAtPath("/World/mesh"))
    times = np.arange(1.0, 11.0)
    expected = _cleaned_by_the_library(path, "/World/mesh")
    assert list(mesh.GetPointsAttr().GetTimeSamples()) == list(times)
    assert list(mesh.GetExtentAttr().GetTimeSamples()) == list(times)
    for t, frame, source in zip(times, expected, points):
        cleaned = np.asarray(mesh.GetPointsAttr().Get(t), dtype=np.float64)
        np.testing.assert_allclose(cleaned, frame, rtol=0, atol=1e-6)
        assert np.abs(cleaned - source).max() > 1e-4
        np.testing.assert_allclose(
            np.asarray(mesh.GetExtentAttr().Get(t)), [cleaned.min(axis=0), cleaned.max(axis=0)], atol=1e-7
        )
        # The source's normals belong to its points: blocked where the points changed.
        assert mesh.GetNormalsAttr().Get(t) is None
    for attr in ("GetFaceVertexCountsAttr", "GetFaceVertexIndicesAttr"):
        np.testing.assert_array_equal(
            np.asarray(getattr(mesh, attr)().Get()), np.asarray(getattr(original, attr)().Get())
        )
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    np.testing.assert_array_equal(
        np.asarray(st.Get()), np.asarray(UsdGeom.PrimvarsAPI(original).GetPrimvar("st").Get())
    )


def test_restore_one_keeps_the_input(shot, tmp_path):
    path, points = shot
    output = tmp_path / "same.usda"
    assert (
        _invoke(path, "-o", output, "--restore", "1", "--rigid", "keep", "--solver", "full", "--quiet").exit_code == 0
    )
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
    run = subprocess.run(
        [str(exe), "clean", str(path), "-o", str(output), "--solver", "full", "--steps", "2", "--restore", "0.5"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode in (0, 3), run.stderr
    assert "Progress: 100%" in run.stderr and "window 1/1" in run.stderr
    assert output.exists() and output.with_suffix(".report.json").exists()


def _set_points(path, time, points):
    """Overwrite one time sample of the cache's points (to corrupt a single frame)."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.Open(str(path))
    UsdGeom.Mesh(stage.GetPrimAtPath("/World/mesh")).GetPointsAttr().Set(
        Vt.Vec3fArray.FromNumpy(np.asarray(points)), time
    )
    stage.GetRootLayer().Save()


def _static(tmp_path, points, faces):
    return make_usd_cache(tmp_path, points[:1], faces, name="static.usda")


def _vertex_added(at):
    def build(tmp_path, points, faces):
        path = make_usd_cache(tmp_path, points, faces, name=f"grows_at_{at:g}.usda")
        _set_points(path, at, np.concatenate([points[int(at) - 1], [[9.0, 9.0, 9.0]]]))
        return path

    return build


def _non_finite(frame, value):
    def build(tmp_path, points, faces):
        bad = points.copy()
        bad[frame, 3, 1] = value
        return make_usd_cache(tmp_path, bad, faces, name="non_finite.usda")

    return build


def _faces(edit):
    def build(tmp_path, points, faces):
        bad = faces.copy()
        edit(bad)
        return make_usd_cache(tmp_path, points, bad, name="bad_faces.usda")

    return build


def _repeat(faces):
    faces[3, 1] = faces[3, 0]


def _out_of_range(faces):
    faces[7, 2] = 99


# Each bad cache and what its one error line must say beyond its file name. A vertex count that
# changes at the last sample is seen by read_info; one in the middle only when that frame is read.
BAD_CACHES = {
    "no animated mesh": (_static, ["no animated mesh", "/World/mesh: static"]),
    "vertex count changes in the middle": (
        _vertex_added(5.0),
        ["/World/mesh: time 5: the vertex count changes from 20 to 21"],
    ),
    "vertex count changes at the end": (
        _vertex_added(10.0),
        ["/World/mesh: time 10: the vertex count changes from 20 to 21"],
    ),
    "NaN point": (_non_finite(6, np.nan), ["/World/mesh: time 7: 1 points are NaN or infinite (first: vertex 3)"]),
    "infinite point": (
        _non_finite(2, -np.inf),
        ["/World/mesh: time 3: 1 points are NaN or infinite (first: vertex 3)"],
    ),
    "face repeats a vertex": (_faces(_repeat), ["/World/mesh", "1 faces repeat a vertex (first: face 3"]),
    "face index out of range": (
        _faces(_out_of_range),
        ["/World/mesh", "vertex indices outside 0..19 (first: face 7, index 99)"],
    ),
}


@pytest.mark.parametrize("case", list(BAD_CACHES))
def test_bad_cache_exits_1_with_one_line_and_writes_nothing(tmp_path, case):
    build, expected = BAD_CACHES[case]
    rest, faces = grid_mesh(4, 3, quads=False)
    path = build(tmp_path, wave_motion(rest, 10, seed=4), faces)
    output = tmp_path / "out.usda"
    result = CliRunner().invoke(cli, ["clean", str(path), "-o", str(output), *FAST])
    assert result.exit_code == 1, result.output
    assert result.stdout == ""
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"mocapclean: error: {path}: ")
    for text in expected:
        assert text in line
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_alembic_capture_is_cleaned_into_a_new_archive(tmp_path):
    pytest.importorskip("alembic3d")
    rest, faces = grid_mesh(4, 3, quads=True)
    points = wave_motion(rest, 10, seed=5)
    path = make_abc_cache(tmp_path, points, faces, translation=(1.0, 2.0, 3.0), uvs=True)
    output = tmp_path / "cleaned.abc"
    result = _invoke(path, "-o", output, *FAST)
    assert result.exit_code == 0, result.output
    (before,), (after,) = io.read_info(path).meshes, io.read_info(output).meshes
    assert after.prim == before.prim == "/body/bodyShape" and after.cleanable
    np.testing.assert_array_equal(after.face_vertex_counts, before.face_vertex_counts)
    np.testing.assert_array_equal(after.face_vertex_indices, before.face_vertex_indices)
    np.testing.assert_array_equal(after.times, before.times)
    cleaned = io.read_points(output, after.prim)
    np.testing.assert_allclose(cleaned, _cleaned_by_the_library(path, before.prim), rtol=0, atol=1e-6)
    assert np.abs(cleaned - points).max(axis=(1, 2)).min() > 1e-4
    report = json.loads(output.with_suffix(".report.json").read_text())
    validate_report(report)
    assert report["meshes"][0]["prim"] == "/body/bodyShape"


def test_transition_smoothing_removes_the_velocity_corner_between_two_clips(tmp_path):
    """Two clips at constant angular speed, concatenated: the gradient spike at the join falls 10x."""
    V, F = box_mesh((1, 1, 6), (1.0, 1.0, 4.0))
    t = np.linspace(-1.0, 1.0, 13)
    # Clip 1 straightens a bend towards -x, clip 2 bends towards +y: the velocity turns at frame 6.
    directions = np.where((t < 0)[:, None], [[-1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    path = make_usd_cache(tmp_path, bend(V, np.pi / 3 * np.abs(t), direction=directions), F, name="clips.usda")
    output = tmp_path / "smoothed.usda"
    result = _invoke(
        path, "-o", output, "--config", CONFIGS / "transition_smoothing.toml", "--solver", "full", "--quiet"
    )
    assert result.exit_code == 0, result.output
    frames = json.loads(output.with_suffix(".report.json").read_text())["meshes"][0]["frames"]

    def values(name):
        return np.array([np.nan if f[name] is None else f[name] for f in frames])

    before, after = values("gradient_norm_in"), values("gradient_norm_out")
    assert np.nanargmax(before) == 6 and before[6] > 20 * np.nanmedian(before)
    assert after[6] < before[6] / 10
    # The corner is rounded off over its neighbours, not moved next to them.
    assert np.nanmax(after) < np.nanmax(before) / 2
    # restore = 0: the ends of the frame range stay fixed.
    displacement = values("displacement_max_rel")
    assert displacement[[0, -1]].max() < 1e-9 < displacement[1:-1].min()


def _prepare(cache, asset):
    result = CliRunner().invoke(cli, ["prepare", str(cache), "--prim", "/World/mesh", "-o", str(asset)])
    assert result.exit_code == 0, result.output
    return asset


def test_clean_with_a_prepared_asset_reuses_its_model(shot, tmp_path):
    from mocapclean.reduce.model import ReducedModel

    path, points = shot
    asset = _prepare(path, tmp_path / "mesh.npz")
    # The reduced solver's relative-step criterion does not reach the default 1e-8 on every frame of
    # this 20-vertex mesh (the demo uses 1e-5 for the same reason).
    config = tmp_path / "tolerance.toml"
    config.write_text("solver_tol = 1e-6\n")
    output = tmp_path / "clean.usda"
    result = _invoke(
        path,
        "-o",
        output,
        "--asset",
        asset,
        "--config",
        config,
        "--steps",
        "3",
        "--restore",
        "0.3",
        "--rigid",
        "keep",
        "--sublayer-source",
        "--quiet",
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(output.with_suffix(".report.json").read_text())["meshes"][0]["summary"]
    mesh = io.read_info(path).mesh("/World/mesh")
    topology = MeshTopology.from_polygons(mesh.face_vertex_counts, mesh.face_vertex_indices, mesh.n_vertices)
    model = ReducedModel.load_asset(asset, topology)
    assert summary["parameters"]["asset"] == str(asset.resolve())
    assert summary["subspace_size"] == model.subspace.dim + 1 and summary["n_ghost_vertices"] == model.ghost.n_vertices
    cleaned = io.read_points(output, "/World/mesh")
    diagonal = summary["bbox_diagonal"]
    assert jitter(cleaned, diagonal) < 0.8 * jitter(points, diagonal)


@pytest.mark.parametrize("made_by", ["prepare", "from_curve"])
def test_asset_keeps_every_frame_exactly_representable(shot, tmp_path, made_by):
    from mocapclean.flow import rigid
    from mocapclean.reduce.model import ReducedModel

    path, points = shot
    mesh = io.read_info(path).mesh("/World/mesh")
    topology = MeshTopology.from_polygons(mesh.face_vertex_counts, mesh.face_vertex_indices, mesh.n_vertices)
    if made_by == "prepare":
        asset = _prepare(path, tmp_path / "mesh.npz")
    else:
        asset = tmp_path / "curve.npz"
        ReducedModel.from_curve(io.read_points(path, "/World/mesh"), topology).save_asset(asset)
    model = build_model(None, topology, CleanConfig(), asset=asset)
    if made_by == "prepare":
        # Registered onto the capture's first frame, as without an asset; the basis is of registered shapes.
        np.testing.assert_array_equal(model.reference, io.read_points(path, "/World/mesh")[0])
    else:
        # Registered onto the asset's reference shape, the frame its basis was built in.
        np.testing.assert_array_equal(model.reference, model.subspace.reference)
        # The flow runs on registered shapes: no basis direction translates or rotates the reference.
        centred = model.reference - model.reference.mean(axis=0)
        for axis in np.eye(3):
            for motion in (np.broadcast_to(axis, centred.shape), np.cross(axis, centred)):
                assert np.abs(model.subspace.basis.T @ motion.reshape(-1)).max() < 1e-9 * np.linalg.norm(motion)
    shapes = rigid.split_rigid(points, masses=model.masses, reference=model.reference).shapes
    solver = model.window_solver(shapes)
    np.testing.assert_allclose(solver.decode(solver.encode(shapes)), shapes, rtol=0, atol=1e-12)


@pytest.mark.parametrize("case", ["another mesh", "full solver"])
def test_unusable_asset_is_refused_and_nothing_is_written(shot, tmp_path, case):
    path, _ = shot
    if case == "another mesh":
        rest, faces = grid_mesh(5, 3, quads=False)
        other = make_usd_cache(tmp_path, wave_motion(rest, 6), faces, name="other.usda")
        asset, args, message = _prepare(other, tmp_path / "other.npz"), [], "the asset was prepared for another mesh"
    else:
        asset, args, message = (
            _prepare(path, tmp_path / "mesh.npz"),
            ["--solver", "full"],
            "cannot be used with the full solver",
        )
    output = tmp_path / "out.usda"
    result = CliRunner().invoke(cli, ["clean", str(path), "-o", str(output), "--asset", str(asset), "--quiet", *args])
    assert result.exit_code == 1, result.output
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"mocapclean: error: {path}: /World/mesh: {asset}: ") and message in line
    assert not output.exists() and not output.with_suffix(".report.json").exists()
