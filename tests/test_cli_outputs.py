"""Outputs never lose data: no command writes over a file it reads, and clean's outputs are one transaction.

Real processes of the installed ``mocapclean`` entry point over real USD stages whose layers are
sublayered, referenced or paid in; every refusal is checked to come before any computing (the
files read are left byte for byte as they were, and nothing new appears).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean.errors import OutputError
from mocapclean.io import atomic

EXE = str(Path(sys.executable).with_name("mocapclean"))
FAST = ["--solver", "full", "--steps", "2", "--restore", "0.5", "--quiet"]


def _run(*args, timeout=120):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def _one_line_error(run, *words):
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 1, run.stderr
    assert len(lines) == 1 and lines[0].startswith("mocapclean: error: "), run.stderr
    for word in words:
        assert word in lines[0], run.stderr


def _snapshot(directory: Path) -> dict:
    return {path.name: path.read_bytes() for path in directory.iterdir() if path.is_file()}


@pytest.fixture
def layered(tmp_path):
    """``cache.usda`` (the animated mesh) and three stages that compose it: by sublayer, reference and payload."""
    from pxr import Sdf

    rest, faces = grid_mesh(3, 2, quads=False)
    make_usd_cache(tmp_path, wave_motion(rest, 5, seed=7), faces)
    for name, how in (("top.usda", "sublayer"), ("ref.usda", "reference"), ("payload.usda", "payload")):
        layer = Sdf.Layer.CreateNew(str(tmp_path / name))
        if how == "sublayer":
            layer.subLayerPaths.append("cache.usda")
        else:
            spec = Sdf.CreatePrimInLayer(layer, "/World")
            spec.specifier = Sdf.SpecifierDef
            items = spec.referenceList if how == "reference" else spec.payloadList
            items.Prepend(Sdf.Reference("cache.usda") if how == "reference" else Sdf.Payload("cache.usda"))
        layer.Save()
    (tmp_path / "clean.toml").write_text("steps = 2\n")
    (tmp_path / "asset.npz").write_bytes(b"not read: the output check comes first")
    return tmp_path


@pytest.mark.parametrize(
    "args, victim",
    [
        (["clean", "top.usda", "-o", "out.usda", "--report", "cache.usda"], "cache.usda"),
        (["clean", "ref.usda", "-o", "out.usda", "--report", "cache.usda"], "cache.usda"),
        (["clean", "payload.usda", "-o", "out.usda", "--report", "cache.usda"], "cache.usda"),
        (["clean", "top.usda", "-o", "cache.usda"], "cache.usda"),
        (["clean", "top.usda", "-o", "out.usda", "--config", "clean.toml", "--report", "clean.toml"], "clean.toml"),
        (["clean", "top.usda", "-o", "out.usda", "--asset", "asset.npz", "--report", "asset.npz"], "asset.npz"),
        (["clean", "top.usda", "-o", "out.usda", "--report", "out.usda"], "out.usda"),
        (["inspect", "top.usda", "-o", "cache.usda"], "cache.usda"),
        (["inspect", "ref.usda", "-o", "./ref.usda"], "ref.usda"),
        (["geodesic", "top.usda", "--from", "1", "--to", "5", "--shapes", "3", "-o", "cache.usda"], "cache.usda"),
        (["bezier", "payload.usda", "--control", "1,3,5", "--shapes", "3", "-o", "cache.usda"], "cache.usda"),
    ],
    ids=[
        "report-sublayer",
        "report-reference",
        "report-payload",
        "output-sublayer",
        "report-config",
        "report-asset",
        "report-output",
        "inspect-sublayer",
        "inspect-root",
        "geodesic-sublayer",
        "bezier-payload",
    ],
)
def test_no_command_writes_over_a_file_it_reads(layered, args, victim):
    before = _snapshot(layered)
    run = subprocess.run(
        [EXE, *args, *(["--quiet"] if args[0] == "clean" else [])],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=layered,
    )
    _one_line_error(run, victim)
    assert _snapshot(layered) == before


def test_prepare_refuses_an_asset_path_that_is_a_layer_it_reads(layered):
    from pxr import Sdf

    # A layer may have any name a USD file format accepts; here the referenced layer is named like an asset.
    os.rename(layered / "cache.usda", layered / "cache.npz.usda")
    layer = Sdf.Layer.FindOrOpen(str(layered / "ref.usda"))
    layer.GetPrimAtPath("/World").referenceList.ClearEdits()
    layer.GetPrimAtPath("/World").referenceList.Prepend(Sdf.Reference("cache.npz.usda"))
    layer.Save()
    os.symlink(layered / "cache.npz.usda", layered / "link.npz")
    before = _snapshot(layered)
    run = _run("prepare", layered / "ref.usda", "--prim", "/World/mesh", "-o", layered / "link.npz")
    _one_line_error(run, "cache.npz.usda")
    assert _snapshot(layered) == before


def test_outputs_are_checked_before_computing(layered):
    missing = layered / "no" / "such" / "dir" / "r.json"
    run = _run(
        "clean",
        layered / "top.usda",
        "-o",
        layered / "out.usda",
        "--report",
        missing,
        "--steps",
        "10000",
        "--quiet",
        timeout=30,
    )
    _one_line_error(run, "does not exist")
    assert not (layered / "out.usda").exists()
    wrong = _run("clean", layered / "top.usda", "-o", layered / "out.abc", "--steps", "10000", "--quiet", timeout=30)
    _one_line_error(wrong, "must be one of .usda, .usdc, .usd")


def _mount_tmpfs(directory: Path, options: str) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    directory.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(directory)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")


@pytest.fixture
def read_only_dir(tmp_path):
    # A read-only mount refuses writes to root too (file modes would not).
    directory = tmp_path / "ro"
    _mount_tmpfs(directory, "ro,size=64k")
    yield directory
    subprocess.run(["umount", str(directory)], check=True)


def test_a_report_into_a_read_only_directory_leaves_no_layer(layered, read_only_dir):
    run = _run("clean", layered / "top.usda", "-o", layered / "out.usda", "--report", read_only_dir / "r.json", *FAST)
    _one_line_error(run, "not writable")
    assert not (layered / "out.usda").exists()
    assert not [p for p in layered.iterdir() if atomic.TEMP_MARK in p.name]


def test_a_failed_rename_rolls_back_the_renames_before_it(tmp_path):
    first, second = tmp_path / "layer.usda", tmp_path / "report.json"
    first.write_text("the previous layer\n")
    with pytest.raises(OutputError, match="report.json"):
        with atomic.transaction():
            with atomic.atomic_output(first) as tmp:
                tmp.write_text("the new layer\n")
            with atomic.atomic_output(second) as tmp:
                tmp.write_text("{}\n")
            # A directory (not empty) appears where the report goes: its rename fails after the layer's.
            second.mkdir()
            (second / "keep").write_text("")
    assert first.read_text() == "the previous layer\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["layer.usda", "report.json"]


def test_a_signal_while_the_outputs_are_renamed_leaves_none(tmp_path):
    # SIGINT is held back (as a transaction does) and pending when the renames run: they are rolled
    # back, and once it is let through the CLI's handler exits 130.
    script = f"""
import os, signal
from pathlib import Path
from mocapclean.cli import _cancel
from mocapclean.errors import OutputError
from mocapclean.io import atomic
signal.signal(signal.SIGINT, _cancel)
directory = Path({str(tmp_path)!r})
(directory / "b.json").write_text("old")
signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT])
os.kill(os.getpid(), signal.SIGINT)
try:
    with atomic.transaction():
        for name in ("a.usda", "b.json"):
            with atomic.atomic_output(directory / name) as tmp:
                tmp.write_text("new")
except OutputError as error:
    print(error)
print(sorted(os.listdir(directory)), (directory / "b.json").read_text(), flush=True)
signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
print("not reached")
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert run.returncode == 130 and "cancelled (SIGINT)" in run.stderr, run.stderr
    assert run.stdout.splitlines()[1:] == ["['b.json'] old"], run.stdout
    assert "nothing was written" in run.stdout.splitlines()[0]


def test_clean_writes_layer_and_report_together(layered):
    run = _run("clean", layered / "top.usda", "-o", layered / "out.usda", *FAST)
    assert run.returncode in (0, 3), run.stderr
    assert (layered / "out.usda").exists() and (layered / "out.report.json").exists()
    assert not [p for p in layered.iterdir() if atomic.TEMP_MARK in p.name]
