"""A full disk is one line and exit 1 for every command and format, and leaves nothing behind.

The outputs go to a real tmpfs filled to the last byte (mounting needs root; skipped otherwise).
Alembic's writer aborts the process on a full disk, so free space is checked before it starts.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import grid_mesh, make_abc_cache, make_usd_cache, wave_motion

EXE = str(Path(sys.executable).with_name("mocapclean"))
FAST = ["--solver", "full", "--steps", "1", "--quiet"]


@pytest.fixture
def full_disk(tmp_path):
    """A 1 MiB tmpfs holding one file that fills it."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    directory = tmp_path / "full"
    directory.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(directory)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        with open(directory / "filler", "wb") as filler:
            while True:
                filler.write(b"\0" * 4096)
                filler.flush()
    except OSError as error:
        assert error.errno == errno.ENOSPC
    yield directory
    subprocess.run(["umount", str(directory)], check=True)


@pytest.fixture
def caches(tmp_path):
    rest, faces = grid_mesh(6, 6, quads=True)
    points = wave_motion(rest, 12, seed=5)
    return {"usd": make_usd_cache(tmp_path, points, faces), "abc": make_abc_cache(tmp_path, points, faces)}


@pytest.mark.parametrize(
    "command",
    [
        ["clean", "{usd}", "-o", "{out}/clean.usda", *FAST],
        ["clean", "{usd}", "-o", "{out}/clean.usdc", *FAST],
        ["clean", "{abc}", "-o", "{out}/clean.abc", *FAST],
        ["inspect", "{usd}", "-o", "{out}/info.json"],
        [
            "prepare",
            "{usd}",
            "--prim",
            "/World/mesh",
            "--ghost-vertices",
            "20",
            "--energy",
            "ghost",
            "-o",
            "{out}/asset.npz",
        ],
        ["geodesic", "{usd}", "--from", "1", "--to", "12", "--shapes", "3", "--full-order", "-o", "{out}/geo.usda"],
    ],
    ids=["clean-usda", "clean-usdc", "clean-abc", "inspect", "prepare", "geodesic"],
)
def test_a_full_disk_is_one_line_and_exit_1(full_disk, caches, command):
    args = [arg.format(out=full_disk, **caches) for arg in command]
    run = subprocess.run([EXE, *args], capture_output=True, text=True, timeout=180)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 1, run.stderr
    assert len(lines) == 1 and lines[0].startswith("mocapclean: error: ") and "no space left" in lines[0], run.stderr
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler"]
