"""mocapclean geodesic from two OBJ poses to a new animated USD mesh."""

import numpy as np
from click.testing import CliRunner

from mocapclean import io
from mocapclean.cli import cli
from tests.shapes import bend, box_mesh


def _write_obj(path, X, F):
    path.write_text(
        "".join(f"v {a} {b} {c}\n" for a, b, c in X) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    )


def _write_poses(tmp_path, segments):
    """Two poses of a bent box as a.obj and b.obj; returns the rest vertices and the poses."""
    V, F = box_mesh(segments=segments, size=(1.0, 1.0, 3.0))
    poses = bend(V, [np.pi / 4, 0.0], direction=0)
    _write_obj(tmp_path / "a.obj", poses[0], F)
    _write_obj(tmp_path / "b.obj", poses[1], F)
    return V, poses


def test_geodesic_from_two_mesh_files(tmp_path):
    V, poses = _write_poses(tmp_path, (2, 2, 6))
    out = tmp_path / "g.usda"
    result = CliRunner().invoke(
        cli,
        ["geodesic", str(tmp_path / "a.obj"), "--to-file", str(tmp_path / "b.obj"), "--shapes", "5", "-o", str(out)],
    )
    assert result.exit_code == 0, result.output
    (mesh,) = io.read_info(out).meshes
    assert mesh.n_vertices == len(V) and mesh.times.size == 5
    points = io.read_points(out, mesh.prim)
    assert np.allclose(points[[0, -1]], poses, atol=1e-6)
    # The in-betweens are placed rigidly so that what the poses share, the box's base, stays put.
    base = V[:, 2] == V[:, 2].min()
    assert np.linalg.norm(points[:, base] - poses[0][base], axis=-1).max() < 5e-3


def test_geodesic_needs_a_second_pose(tmp_path):
    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 3.0))
    _write_obj(tmp_path / "a.obj", V, F)
    result = CliRunner().invoke(
        cli, ["geodesic", str(tmp_path / "a.obj"), "--shapes", "5", "-o", str(tmp_path / "g.usda")]
    )
    assert result.exit_code == 1 and "second pose" in result.output


def test_geodesic_on_a_ghost_mesh(tmp_path):
    from pxr import Sdf

    V, poses = _write_poses(tmp_path, (4, 4, 12))
    out = tmp_path / "g.usda"
    result = CliRunner().invoke(
        cli,
        [
            "geodesic",
            str(tmp_path / "a.obj"),
            "--to-file",
            str(tmp_path / "b.obj"),
            "--shapes",
            "5",
            "--energy",
            "ghost",
            "--ghost-vertices",
            "100",
            "-o",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    parameters = Sdf.Layer.FindOrOpen(str(out)).customLayerData["mocapclean"]["parameters"]
    assert parameters["energy_elements"] == "ghost" and parameters["converged"]
    points = io.read_points(out, io.read_info(out).meshes[0].prim)
    assert points.shape == (5, len(V), 3) and np.allclose(points[[0, -1]], poses, atol=1e-6)


def test_bezier_through_four_frames_of_a_cache(tmp_path):
    # A real USD cache of four poses; the curve is written as a new animated mesh, its ends the
    # end controls, its shapes placed so that the base the controls share moves little.
    from mocapclean.io.usd import write_animation

    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 3.0))
    directions = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    controls = bend(V, [0.0, np.pi / 3, np.pi / 3, 0.0], direction=directions)
    cache = tmp_path / "poses.usda"
    write_animation(
        cache,
        controls,
        np.full(len(F), 3),
        F.ravel(),
        fps=24.0,
        times=np.array([1.0, 2.0, 3.0, 4.0]),
        provenance={"test": True},
    )
    out = tmp_path / "curve.usda"
    args = [
        "bezier",
        str(cache),
        "--control",
        "1,2,3,4",
        "--shapes",
        "8",
        "--auxiliary-shapes",
        "4",
        "--basis-size",
        "12",
        "-o",
        str(out),
    ]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    points = io.read_points(out, io.read_info(out).meshes[0].prim)
    assert points.shape == (8, len(V), 3) and np.allclose(points[[0, -1]], controls[[0, -1]], atol=1e-6)
    base = V[:, 2] == V[:, 2].min()
    # Measured 0.048 (0.094 as solved).
    assert np.linalg.norm(points[:, base] - V[base], axis=-1).max() < 0.07
    before = cache.read_bytes()
    refused = CliRunner().invoke(cli, args[:-1] + [str(cache)])  # onto its input
    assert refused.exit_code != 0 and cache.read_bytes() == before


def test_a_layer_over_a_range_plays_the_source_outside_it(tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    from conftest import grid_mesh, make_usd_cache, wave_motion

    rest, faces = grid_mesh(4, 3, quads=False)
    points = wave_motion(rest, 30, seed=6)
    cache = make_usd_cache(tmp_path, points, faces)
    out = tmp_path / "g.usda"
    result = CliRunner().invoke(
        cli, ["geodesic", str(cache), "--from", "10", "--to", "20", "--shapes", "4", "--layer", "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    shot = Sdf.Layer.CreateAnonymous(".usda")
    shot.subLayerPaths = [str(out), str(cache)]
    stages = Usd.Stage.Open(shot), Usd.Stage.Open(str(cache))
    composed, source = (UsdGeom.Mesh(stage.GetPrimAtPath("/World/mesh")).GetPointsAttr() for stage in stages)
    for t in [*range(1, 10), *range(21, 31)]:
        np.testing.assert_array_equal(np.asarray(composed.Get(t)), np.asarray(source.Get(t)), err_msg=f"frame {t}")
    # Inside the range the in-betweens alone play (at their own times, not the source's frames).
    inside = [t for t in Sdf.Layer.FindOrOpen(str(out)).ListTimeSamplesForPath("/World/mesh.points") if 10 <= t <= 20]
    np.testing.assert_allclose(inside, np.linspace(10, 20, 4))
    assert np.abs(np.asarray(composed.Get(15)) - np.asarray(source.Get(15))).max() > 1e-3
