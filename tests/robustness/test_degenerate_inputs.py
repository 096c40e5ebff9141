"""Property: whatever mesh, motion or config, ``mocapclean`` cleans it or refuses it in one line.

Hypothesis generates degenerate meshes (one triangle, needles, duplicated and isolated
vertices, non-manifold edges), motions (static, constant, 1-3 frames, quantized, huge or tiny
coordinates, far from the origin) and configs (TOML files with random knobs, some out of
range); each case runs through the real entry point in its own process (see conftest.py). A
case must end with an allowed exit code, without a traceback, within its timeout, leave its
inputs as they were and, when refused, write nothing. Seeds are fixed (derandomized) and the
examples bounded (``MOCAPCLEAN_ROBUSTNESS_EXAMPLES`` raises them), so CI runs the same cases every time.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import grid_mesh, make_usd_cache
from tests.robustness.runner import EXAMPLES, CaseRunner, assert_handled

SETTINGS = settings(
    max_examples=EXAMPLES,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@pytest.fixture(scope="module")
def cases():
    runner = CaseRunner()
    yield runner
    runner.close()


@st.composite
def meshes(draw):
    """(rest points (n, 3), faces (m, k)) of a small mesh, sound or degenerate."""
    kind = draw(
        st.sampled_from(["grid", "triangles", "one-triangle", "needle", "duplicated", "isolated", "non-manifold"])
    )
    if kind == "one-triangle":
        return np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]])
    if kind == "non-manifold":
        # Three triangles on one edge.
        points = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
        return points, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    nx, ny = draw(st.integers(1, 4)), draw(st.integers(1, 3))
    points, faces = grid_mesh(nx, ny, quads=kind != "triangles")
    if kind == "needle":
        points[:, 2] *= 1e-9
    elif kind == "duplicated":
        points[1] = points[0]
    elif kind == "isolated":
        points = np.vstack([points, [[10.0, 10.0, 10.0]]])
    return points, faces


@st.composite
def motions(draw, rest):
    """Frames (T, n, 3) over ``rest``: static, constant, noisy or waving; quantized, scaled, moved."""
    frames = draw(st.integers(1, 7))
    kind = draw(st.sampled_from(["static", "noise", "wave", "rigid"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    points = np.repeat(rest[None], frames, axis=0)
    if kind == "noise":
        points = points + draw(st.sampled_from([1e-7, 1e-3, 0.1])) * rng.standard_normal(points.shape)
    elif kind == "wave":
        points[:, :, 1] += 0.3 * np.sin(np.arange(frames)[:, None] * 0.5 + rest[None, :, 0])
    elif kind == "rigid":
        points = points + np.arange(frames)[:, None, None] * np.array([1.0, 0.0, 0.0])
    scale = 10.0 ** draw(st.sampled_from([-6, -3, 0, 3, 6]))
    offset = draw(st.sampled_from([0.0, 1e4]))
    points = points * scale + offset
    if draw(st.booleans()):
        step = scale * 0.05
        points = np.round(points / step) * step
    return points


@st.composite
def configs(draw):
    """A TOML config of random knobs (some out of range) and the command-line options to go with it."""
    knobs = {}
    if draw(st.booleans()):
        knobs["steps"] = draw(st.integers(-1, 6))
    if draw(st.booleans()):
        knobs["tau"] = draw(st.sampled_from([0.0, 0.3, 1.0, 1.5]))
    if draw(st.booleans()):
        knobs["restore"] = draw(st.sampled_from([0.0, 0.05, 1.0, -0.1]))
    if draw(st.booleans()):
        knobs["rigid"] = draw(st.sampled_from(["keep", "smooth", "wobble"]))
    if draw(st.booleans()):
        knobs["window"] = draw(st.sampled_from([4, 5, 240]))
        knobs["overlap"] = draw(st.sampled_from([0, 3, 4]))
    if draw(st.booleans()):
        knobs["ghost_vertices"] = draw(st.sampled_from([4, 10, 1250]))
    if draw(st.booleans()):
        knobs["pin_frames"] = draw(st.sampled_from(["1", "0-10000000", "2-1", [1, 3]]))
    solver = draw(st.sampled_from(["full", "reduced"]))
    # A comment with an accent, in UTF-8, UTF-8 with a byte order mark, or Latin-1 (not TOML).
    encoding = draw(st.sampled_from(["utf-8", "utf-8-sig", "latin-1"]))
    return knobs, encoding, ["--solver", solver]


def _toml(knobs: dict, encoding: str) -> bytes:
    return ("# réglages\n" + "".join(f"{key} = {json.dumps(value)}\n" for key, value in knobs.items())).encode(encoding)


def _snapshot(directory: Path) -> dict:
    return {path.name: path.read_bytes() for path in directory.iterdir()}


@SETTINGS
@given(data=st.data())
def test_clean_handles_any_mesh_motion_and_config(cases, data):
    rest, faces = data.draw(meshes())
    points = data.draw(motions(rest))
    knobs, encoding, options = data.draw(configs())
    with tempfile.TemporaryDirectory() as directory:
        directory = Path(directory)
        cache = make_usd_cache(directory, points, faces)
        config = directory / "c.toml"
        config.write_bytes(_toml(knobs, encoding))
        before = _snapshot(directory)
        output = directory / "out.usda"
        what = f"{len(rest)} vertices, {len(faces)} faces, {len(points)} frames, config {knobs} ({encoding}), {options}"
        result = cases.run("clean", cache, "-o", output, "--config", config, "--quiet", *options)
        assert_handled(result, what)
        after = _snapshot(directory)
        assert {name: after[name] for name in before} == before, f"{what}: an input changed"
        written = set(after) - set(before)
        expected = {"out.usda", "out.report.json"} if result.code in (0, 3) else set()
        assert written == expected, f"{what}: left {sorted(written)}"


@SETTINGS
@given(data=st.data())
def test_inspect_agrees_with_clean_on_any_mesh(cases, data):
    rest, faces = data.draw(meshes())
    points = data.draw(motions(rest))
    with tempfile.TemporaryDirectory() as directory:
        directory = Path(directory)
        cache = make_usd_cache(directory, points, faces)
        inspected = cases.run("inspect", cache, "--json")
        assert_handled(inspected, "inspect")
        cleaned = cases.run("clean", cache, "-o", directory / "out.usda", "--solver", "full", "--steps", "2", "--quiet")
        assert_handled(cleaned, "clean")
        # A mesh inspect calls cleanable is cleaned; one it refuses, clean refuses too.
        assert (inspected.code == 0) == (cleaned.code in (0, 3)), (
            f"inspect {inspected.code}, clean {cleaned.code}:\n{cleaned.stderr}"
        )
