"""SIGINT and SIGTERM cancel a run alike, at any moment, leaving nothing behind; workers die with their parent.

Real signals sent to a real ``mocapclean`` process at moments read from the process itself: while
pxr's libraries are being mapped (its import), once the flow has started (the progress log), and
once the worker processes of ``--jobs 2`` exist.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean.io import atomic

EXE = str(Path(sys.executable).with_name("mocapclean"))
#: Five windows of about two seconds each: long enough to be interrupted in the middle.
SLOW = ["--solver", "full", "--steps", "3", "--restore", "0.3", "--window", "20", "--overlap", "10"]


@pytest.fixture
def capture(tmp_path):
    rest, faces = grid_mesh(12, 12, quads=False)
    return make_usd_cache(tmp_path, wave_motion(rest, 60, seed=3), faces)


def _start(*args):
    process = subprocess.Popen([EXE, *map(str, args)], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    # A run that ignored its signal would hang the test: a watchdog ends it.
    threading.Timer(120, lambda: process.poll() is None and process.kill()).start()
    return process


def _wait_until(condition, what, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.01)


def _maps(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return ""


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _wait_for_log(process, text: str) -> None:
    for line in process.stderr:
        if text in line:
            return
    pytest.fail(f"the run ended before logging {text!r}")


def _left(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith(("out", ".")))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_during_pxr_import_cancels_the_run(capture, signum):
    output = capture.parent / "out.usda"
    process = _start("clean", capture, "-o", output, *SLOW, "--quiet")
    _wait_until(lambda: "/pxr/" in _maps(process.pid) or process.poll() is not None, "pxr's libraries")
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 128 + signum, stderr
    assert stderr.strip().splitlines()[-1].startswith("mocapclean: cancelled"), stderr
    assert "Traceback" not in stderr and _left(capture.parent) == []


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_during_the_flow_cancels_the_run(capture, signum):
    output = capture.parent / "out.usda"
    process = _start("clean", capture, "-o", output, *SLOW)
    _wait_for_log(process, "window 1/5")
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 128 + signum, stderr
    assert "Traceback" not in stderr and _left(capture.parent) == []


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_workers_die_with_their_parent(capture, signum):
    output = capture.parent / "out.usda"
    process = _start("clean", capture, "-o", output, *SLOW, "--jobs", "2", "--quiet")
    _wait_until(lambda: len(_children(process.pid)) >= 2 or process.poll() is not None, "two workers")
    workers = _children(process.pid)
    assert len(workers) >= 2
    process.send_signal(signum)
    process.communicate(timeout=60)
    assert process.returncode == (128 + signum if signum != signal.SIGKILL else -signal.SIGKILL)
    _wait_until(lambda: not any(_running(pid) for pid in workers), "the workers to die", timeout=10)
    if signum != signal.SIGKILL:
        assert _left(capture.parent) == []


def test_the_next_run_removes_temporary_files_of_dead_runs(capture):
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = capture.parent / f".out{atomic.TEMP_MARK}{dead.pid}-abcd.tmp.usda"
    alive = capture.parent / f".out{atomic.TEMP_MARK}{os.getpid()}-abcd.tmp.usda"
    stale.write_text("left by a killed run")
    alive.write_text("a run still going")
    run = subprocess.run(
        [
            EXE,
            "clean",
            str(capture),
            "-o",
            str(capture.parent / "out.usda"),
            "--solver",
            "full",
            "--steps",
            "1",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode in (0, 3), run.stderr
    assert not stale.exists() and alive.exists()
