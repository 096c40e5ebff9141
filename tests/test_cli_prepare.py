"""``mocapclean prepare`` through the CLI: asset file written and reusable, bad inputs refused."""

from __future__ import annotations

import numpy as np
from click.testing import CliRunner

from conftest import make_usd_cache
from mocapclean.cli import cli
from mocapclean.reduce.model import ReducedModel
from shapes import bending_block, twisting_block


def prepare(*args):
    return CliRunner().invoke(cli, ["prepare", *map(str, args)])


def test_prepare_from_two_captures(tmp_path):
    points, topology = bending_block(30)
    first = make_usd_cache(tmp_path, points[:15], topology.faces, name="a.usda")
    second = make_usd_cache(tmp_path, points[15:], topology.faces, name="b.usda")
    asset = tmp_path / "block.npz"
    result = prepare(first, second, "--prim", "/World/mesh", "-o", asset, "--basis-size", "12")
    assert result.exit_code == 0, result.output
    assert f"30 frames of {topology.n_vertices} vertices; basis" in result.stdout
    model = ReducedModel.load_asset(asset, topology)
    # At most the size asked for: the block's motion has 10 directions above the rounding of the
    # Gram matrix's eigenvalues, which are all the basis keeps; they hold every frame to float32.
    assert 10 <= model.subspace.dim <= 12 and model.parameters["frames"] == 30
    stored = points.astype(np.float32).astype(np.float64)
    U = model.subspace.basis
    D = (stored - model.subspace.reference).reshape(len(stored), -1)
    assert np.abs(D - (D @ U) @ U.T).max() < 1e-6 * np.linalg.norm(np.ptp(stored[0], axis=0))
    # Frames of a capture are exactly representable with the asset's basis and their augmentation.
    solver = model.solver_for(stored[:15])
    assert np.abs(solver.decode(solver.encode(stored[:15])) - stored[:15]).max() < 1e-9


def test_prepare_refuses_captures_of_different_meshes(tmp_path):
    block, topology = bending_block(10)
    other, other_topology = twisting_block(6)
    first = make_usd_cache(tmp_path, block, topology.faces, name="a.usda")
    second = make_usd_cache(tmp_path, other, other_topology.faces[::-1], name="b.usda")
    result = prepare(first, second, "--prim", "/World/mesh", "-o", tmp_path / "x.npz")
    assert result.exit_code == 1
    assert "is another mesh than in" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.npz").exists()


def test_prepare_refuses_bad_output_and_prim(tmp_path):
    points, topology = bending_block(10)
    cache = make_usd_cache(tmp_path, points, topology.faces, name="a.usda")
    result = prepare(cache, "--prim", "/World/mesh", "-o", tmp_path / "asset.txt")
    assert result.exit_code == 1 and ".npz" in result.stderr
    result = prepare(cache, "--prim", "/World/nothing", "-o", tmp_path / "asset.npz")
    assert result.exit_code == 1 and "no animated mesh at prim /World/nothing" in result.stderr
