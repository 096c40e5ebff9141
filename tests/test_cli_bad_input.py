"""Bad and degenerate input through the real entry point: one stderr line naming what is wrong, exit 1, no traceback.

Degenerate but valid meshes and motions are cleaned as a no-op or refused with a reason, and
``inspect`` says the same as ``clean``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import grid_mesh, make_usd_cache, wave_motion

EXE = str(Path(sys.executable).with_name("mocapclean"))


def _run(*args):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, timeout=120)


def _refused(run, *words):
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 1, run.stderr
    assert len(lines) == 1 and lines[0].startswith("mocapclean: error: ") and "Traceback" not in run.stderr, run.stderr
    for word in words:
        assert word in lines[0], run.stderr


TRIANGLE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
BOWTIE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
GRID, QUADS = grid_mesh(8, 5)

DEGENERATE = {
    "one-triangle": (
        np.stack([TRIANGLE, TRIANGLE + 0.1, TRIANGLE * 1.1]),
        np.array([[0, 1, 2]]),
        "no edge is shared by exactly two triangles",
    ),
    "triangles-joined-at-a-vertex": (
        np.stack([BOWTIE, BOWTIE * 1.05, BOWTIE * 0.95]),
        np.array([[0, 1, 2], [0, 3, 4]]),
        "no edge is shared by exactly two triangles",
    ),
    "two-frames": (wave_motion(GRID, 2), QUADS, "only 2 time samples"),
    "points-coincide": (np.zeros((4, len(GRID), 3)), QUADS, "all points coincide"),
}


@pytest.mark.parametrize("name", list(DEGENERATE))
def test_inspect_and_clean_refuse_a_degenerate_mesh_alike(tmp_path, name):
    points, faces, reason = DEGENERATE[name]
    path = make_usd_cache(tmp_path, points, faces)
    inspected = _run("inspect", path)
    assert inspected.returncode == 1 and "not cleanable: " in inspected.stdout and reason in inspected.stdout
    _refused(_run("clean", path, "-o", tmp_path / "out.usda", "--quiet"), str(path), reason)
    assert not (tmp_path / "out.usda").exists()


def _static(rest):
    return np.repeat(rest[None], 5, axis=0)


def _tiny_far(rest):
    # A 8 mm mesh 10 km from the origin: float32 points are quantized to about a thousandth of it.
    return wave_motion(rest, 6) * 1e-3 + 1e4


def _large_shifted(rest):
    # The 8 x 5 grid 1,000 units wide, frames 1-4 equal and frame 5 one unit off.
    frames = _static(rest * 125.0)
    frames[4, :, 1] += 1.0
    return frames


@pytest.mark.parametrize("motion", [_static, _tiny_far, _large_shifted], ids=["static", "tiny-far", "large-shifted"])
def test_inspect_and_clean_agree_on_a_degenerate_motion(tmp_path, motion):
    points = motion(GRID)
    path = make_usd_cache(tmp_path, points, QUADS)
    assert "\n  cleanable" in _run("inspect", path).stdout
    run = _run("clean", path, "-o", tmp_path / "out.usda", "--quiet")
    assert run.returncode in (0, 3) and "Traceback" not in run.stderr, run.stderr
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "out.usda"))
    cleaned = [np.asarray(layer.QueryTimeSample("/World/mesh.points", t)) for t in range(1, len(points) + 1)]
    assert np.isfinite(cleaned).all()
    if motion is _static:
        # Nothing moves: the clean is a no-op (up to the rounding of the rigid split and recombination).
        np.testing.assert_allclose(cleaned, points, rtol=0, atol=1e-6)


def test_a_single_quad_is_cleaned(tmp_path):
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    path = make_usd_cache(tmp_path, np.stack([quad, quad + [0, 0, 0.1], quad * 1.1, quad]), np.array([[0, 1, 2, 3]]))
    run = _run("clean", path, "-o", tmp_path / "out.usda", "--quiet")
    assert run.returncode in (0, 3) and "Traceback" not in run.stderr, run.stderr


@pytest.fixture
def shot(tmp_path):
    return make_usd_cache(tmp_path, wave_motion(GRID, 6), QUADS, name="in.usda")


def test_bad_files_are_one_line(shot, tmp_path):
    garbage = tmp_path / "garbage.usda"
    garbage.write_bytes(b"#usda 1.0\n(\n)\n\xff\xfe\x00\x81 not text\x00\x01")
    for command in ("inspect", "clean"):
        _refused(
            _run(command, garbage, *(["-o", tmp_path / "o.usda"] if command == "clean" else [])),
            str(garbage),
            "not a readable USD file",
        )
    loop = tmp_path / "loop.usda"
    os.symlink(loop, loop)
    _refused(_run("inspect", loop), "symlink loop")
    _refused(_run("clean", shot, "-o", loop, "--quiet"), "symlink loop")
    _refused(_run("clean", tmp_path, "-o", tmp_path / "o.usda", "--quiet"), str(tmp_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["garbage.usda", "in.usda", "loop.usda"]


def _as_a_user():
    """The command prefix that runs the CLI as a user whom file modes bind (root reads everything)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: file modes cannot make input unreadable")
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]


@pytest.fixture
def open_dir():
    # A directory the unprivileged user can reach (pytest's tmp_path is private to root).
    directory = Path(tempfile.mkdtemp(prefix="mocapclean-modes-"))
    directory.chmod(0o755)
    yield directory
    for path in directory.rglob("*"):
        if path.is_dir():
            path.chmod(0o755)
    shutil.rmtree(directory)


def test_unreadable_input_unsearchable_directory_and_read_only_output_exit_1(open_dir):
    user = _as_a_user()

    def run(*args):
        return subprocess.run([*user, EXE, *map(str, args)], capture_output=True, text=True, timeout=120)

    shot = make_usd_cache(open_dir, wave_motion(GRID, 6), QUADS, name="in.usda")
    shot.chmod(0o600 if user else 0)
    _refused(run("inspect", shot), str(shot), "cannot be read")
    shot.chmod(0o644)
    hidden = open_dir / "hidden"
    hidden.mkdir()
    os.rename(shot, hidden / "in.usda")
    hidden.chmod(0o700 if user else 0o600)
    _refused(run("inspect", hidden / "in.usda"), "cannot be read")
    hidden.chmod(0o755)
    locked = open_dir / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    _refused(run("clean", hidden / "in.usda", "-o", locked / "out.usda", "--quiet"), "not writable")
    assert list(locked.iterdir()) == []


@pytest.mark.parametrize(
    "content, words",
    [
        (b"steps = 3\n\xff\xfe\n", ["not UTF-8"]),
        (b"steps = 10000000000000000000\n", ["steps", "out of range"]),
        (b"rigid_strength = 1e9\n", ["rigid_strength", "out of range"]),
    ],
    ids=["latin-1", "huge-steps", "huge-rigid-strength"],
)
def test_bad_configs_are_one_line(shot, tmp_path, content, words):
    config = tmp_path / "c.toml"
    config.write_bytes(content)
    _refused(_run("clean", shot, "-o", tmp_path / "o.usda", "--config", config, "--quiet"), "c.toml", *words)


def test_a_config_with_a_byte_order_mark_is_read(shot, tmp_path):
    config = tmp_path / "c.toml"
    config.write_bytes("\ufeffsteps = 0\n".encode())
    run = _run("clean", shot, "-o", tmp_path / "o.usda", "--config", config, "--quiet")
    assert run.returncode == 0, run.stderr
    import json

    assert json.loads((tmp_path / "o.report.json").read_text())["parameters"]["steps"] == 0


def test_bad_assets_and_poses_are_one_line(shot, tmp_path):
    asset = tmp_path / "a.npz"
    with zipfile.ZipFile(asset, "w") as archive:
        archive.writestr("meta.npy", b"x" * 4096)
    asset.write_bytes(asset.read_bytes()[:2000])
    _refused(
        _run("clean", shot, "-o", tmp_path / "o.usda", "--asset", asset, "--quiet"),
        "a.npz",
        "not a readable mocapclean asset file",
    )
    _refused(
        _run("clean", shot, "-o", tmp_path / "o.usda", "--asset", shot, "--quiet"),
        "in.usda",
        "not a readable mocapclean asset file",
    )
    _refused(
        _run("geodesic", shot, "--from", "5", "--to", "5", "--shapes", "3", "-o", tmp_path / "g.usda"),
        "--from and --to",
    )
