"""The mesh's units and its unreferenced vertices do not change what cleaning does.

The solvers measure positions in the reference's bounding-box diagonal, so the same capture in
millimetres, metres or kilometres converges alike and gives the same output up to the scale.
Vertices of no face carry no energy: every solver and the ``clean`` pipeline leave them as read.
"""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean import io
from mocapclean.clean import clean_curve
from mocapclean.cli import cli
from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology
from mocapclean.flow.averaging import FullOrderSolver
from mocapclean.flow.flow import smoothing_flow
from mocapclean.reduce.model import ReducedModel

#: Relative to the diagonal: the outputs at all scales agree to rounding (measured about 1e-15).
SCALE_TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def grid():
    rest, faces = grid_mesh(8, 8, quads=False)
    return wave_motion(rest, 8, seed=3), MeshTopology.from_triangles(faces, len(rest))


@pytest.mark.parametrize("solver", ["full", "reduced"])
def test_cleaning_is_the_same_in_any_units(grid, solver):
    points, topology = grid
    diagonal = np.linalg.norm(np.ptp(points[0], axis=0))
    outputs = {}
    # Before the solvers had a unit, the full solver converged on no frame at 1e6.
    for scale in (1e-3, 1.0, 1e3, 1e6):
        # A given strength, so that the flow runs whatever the noise (auto would leave this motion be).
        result = clean_curve(
            points * scale, topology, CleanConfig(restore=0.05, rigid_strength=2.0), solver=solver, jobs=1
        )
        assert result.converged.all(), (scale, np.flatnonzero(~result.converged))
        outputs[scale] = result.points / scale
    # The flow did clean (the comparison is not of untouched inputs).
    assert np.abs(outputs[1.0] - points).max() > 5e-3 * diagonal
    for scale in (1e-3, 1e3, 1e6):
        assert np.abs(outputs[scale] - outputs[1.0]).max() <= SCALE_TOLERANCE * diagonal, scale


def _with_loose_vertices(points, seed=5):
    """The frames with three vertices of no face appended, jittering from frame to frame."""
    rng = np.random.default_rng(seed)
    loose = np.array([[20.0, 3.0, -4.0], [-6.0, 0.0, 9.0], [4.0, 4.0, 4.0]])
    loose = loose[None] + rng.normal(scale=0.5, size=(len(points), 3, 3))
    return np.concatenate([points, loose], axis=1)


def test_the_solvers_leave_unreferenced_vertices_where_they_are(grid):
    points, topology = grid
    moving = _with_loose_vertices(points)
    loose_topology = MeshTopology.from_triangles(topology.faces, moving.shape[1])
    loose = loose_topology.unreferenced
    assert np.array_equal(loose, np.arange(points.shape[1], moving.shape[1]))
    model = ReducedModel.from_curve(moving, loose_topology, energy="ghost")
    # A unit that is a power of two converts exactly, so "where they are" is to the bit.
    for solver in (FullOrderSolver(loose_topology, unit=8.0), model.solver_for(moving)):
        flowed = smoothing_flow(moving, topology=loose_topology, steps=3, solver=solver, free_ends=True).points
        assert np.abs(flowed[:, : points.shape[1]] - moving[:, : points.shape[1]]).max() > 1e-3
        np.testing.assert_array_equal(flowed[:, loose], moving[:, loose])


@pytest.mark.parametrize("solver", ["full", "reduced"])
def test_clean_leaves_unreferenced_vertices_where_they_are(grid, tmp_path, solver):
    points, topology = grid
    moving = _with_loose_vertices(points)
    path = make_usd_cache(tmp_path, moving, topology.faces)
    output = tmp_path / "clean.usda"
    result = CliRunner().invoke(
        cli,
        ["clean", str(path), "-o", str(output), "--solver", solver, "--sublayer-source", "--quiet"],
        catch_exceptions=False,
    )
    assert result.exit_code == 0, result.output
    source = io.read_points(path, "/World/mesh")
    cleaned = io.read_points(output, "/World/mesh")
    n = points.shape[1]
    assert np.abs(cleaned[:, :n] - source[:, :n]).max() > 1e-3
    # Read back from the same float32 samples: exactly as written.
    np.testing.assert_array_equal(cleaned[:, n:], source[:, n:])
