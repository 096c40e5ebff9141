"""Options bounded by the capture: pinned frame ranges stay ranges, and the window overlap matters
only between windows."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import grid_mesh, make_usd_cache, wave_motion

EXE = str(Path(sys.executable).with_name("mocapclean"))


def test_a_huge_pin_range_is_clipped_to_the_capture(tmp_path):
    from pxr import Sdf

    rest, faces = grid_mesh(4, 3)
    points = wave_motion(rest, 20, seed=9)
    path = make_usd_cache(tmp_path, points, faces)
    output = tmp_path / "out.usda"
    clock = time.perf_counter()
    run = subprocess.run(
        [
            EXE,
            "clean",
            str(path),
            "-o",
            str(output),
            "--pin-frames",
            "5-10000000",
            "--solver",
            "full",
            "--steps",
            "3",
            "--restore",
            "0.3",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode in (0, 3), run.stderr
    # The run took 105 s and wrote a 358 MB report; a plain run of this size takes a few seconds.
    assert time.perf_counter() - clock < 60
    report = output.with_suffix(".report.json")
    assert report.stat().st_size < 200_000
    assert json.loads(report.read_text())["parameters"]["pin_frames"] == [[5, 10000000]]
    layer = Sdf.Layer.FindOrOpen(str(output))
    cleaned = np.array([layer.QueryTimeSample("/World/mesh.points", float(t)) for t in range(1, 21)])
    # Frames 5..20 are pinned with pin_restore 1: kept as they were; frames 2..4 move.
    np.testing.assert_allclose(cleaned[4:], points[4:], atol=1e-5)
    assert np.abs(cleaned[1:4] - points[1:4]).max() > 1e-4


def test_the_overlap_matters_only_when_there_are_several_windows(tmp_path):
    rest, faces = grid_mesh(4, 3)
    path = make_usd_cache(tmp_path, wave_motion(rest, 12, seed=3), faces)
    fast = ["--solver", "full", "--steps", "2", "--restore", "0.5", "--quiet"]
    one = subprocess.run(
        [EXE, "clean", str(path), "-o", str(tmp_path / "one.usda"), "--window", "1000", "--overlap", "0", *fast],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert one.returncode in (0, 3), one.stderr
    assert (
        json.loads((tmp_path / "one.report.json").read_text())["meshes"][0]["summary"]["parameters"]["n_windows"] == 1
    )
    several = subprocess.run(
        [EXE, "clean", str(path), "-o", str(tmp_path / "two.usda"), "--window", "6", "--overlap", "0", *fast],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = several.stderr.strip().splitlines()
    assert several.returncode == 1 and len(lines) == 1 and "overlap = 0 frames is too short" in lines[0], several.stderr
    assert not (tmp_path / "two.usda").exists()


@pytest.mark.parametrize(
    ("module", "name", "aliases", "help_record"),
    [
        ("clean", "qa_level", {"full": "all", "fast": "sampled"}, "--qa-level [all|sampled|none]"),
        ("geodesic", "energy", {"full": "fine"}, "--energy [auto|fine|ghost|cubature]"),
        ("bezier", "energy", {"full": "fine"}, "--energy [auto|fine|ghost|cubature]"),
    ],
)
def test_earlier_names_of_qa_levels_and_energies_are_accepted_and_not_offered(module, name, aliases, help_record):
    import importlib

    import click

    command = importlib.import_module(f"mocapclean.cli.{module}").command
    (option,) = [param for param in command.params if param.name == name]
    for old, new in aliases.items():
        assert old not in option.type.choices and option.type.convert(old, option, None) == new
    assert option.get_help_record(click.Context(command))[0] == help_record


def test_the_library_takes_the_earlier_names_of_qa_levels_and_energies():
    from mocapclean.config import QA_LEVEL_ALIASES, QA_LEVELS, canonical_choice
    from mocapclean.errors import InputError
    from mocapclean.geodesic.geodesic import resolved_energy

    assert [canonical_choice("qa", old, QA_LEVELS, QA_LEVEL_ALIASES) for old in ("full", "fast")] == ["all", "sampled"]
    assert resolved_energy("full", 100) == resolved_energy("fine", 100) == resolved_energy("auto", 100) == "fine"
    with pytest.raises(InputError, match="qa must be one of all, sampled, none"):
        canonical_choice("qa", "most", QA_LEVELS, QA_LEVEL_ALIASES)


def test_solver_full_is_the_earlier_name_of_full_order_and_not_offered():
    import click

    from mocapclean.cli.clean import command

    (option,) = [param for param in command.params if param.name == "solver"]
    assert list(option.type.choices) == ["reduced", "full-order"]
    assert option.type.convert("full", option, None) == "full-order"
    assert option.get_help_record(click.Context(command))[0] == "--solver [reduced|full-order]"
