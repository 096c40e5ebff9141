"""``mocapclean prepare`` through the CLI: asset file written and reusable, bad inputs refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner

from conftest import make_usd_cache
from mocapclean.cli import cli
from mocapclean.energy.geometry import vertex_masses
from mocapclean.flow.rigid import split_rigid
from mocapclean.reduce.model import ReducedModel
from shapes import bending_block, coarse_sample_mesh, twisting_block

CONFIGS = Path(__file__).resolve().parent.parent / "sample_configs"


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
    stored = points.astype(np.float32).astype(np.float64)
    # Registered onto the first capture's first frame, as a clean of one capture registers.
    assert np.array_equal(model.derived["reference"], stored[0]) and model.derived["choices"]["denoise_rank"] is None
    # At most the size asked for; the block's bend has 8 directions beyond rigid motion above the
    # rounding of the Gram matrix's eigenvalues, all the basis keeps; they hold every registered
    # frame to float32.
    assert 8 <= model.subspace.dim <= 12 and model.parameters["frames"] == 30
    shapes = split_rigid(stored, masses=vertex_masses(stored[0], topology.faces), reference=stored[0]).shapes
    U = model.subspace.basis
    D = (shapes - model.subspace.reference).reshape(len(stored), -1)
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


def test_a_shot_cleaned_with_the_asset_prepared_from_it_is_cleaned_as_without_one(tmp_path):
    from mocapclean import demo_data, io

    rest, faces, diagonal = coarse_sample_mesh(400)
    clean = demo_data._animate(rest, np.arange(40) / 24.0, diagonal)
    cache = make_usd_cache(tmp_path, demo_data.corrupt(clean, faces, "white", 0.003, seed=3), faces, name="shot.usda")
    config = CONFIGS / "mocap_denoise.toml"
    asset = tmp_path / "shot.npz"
    result = prepare(cache, "--prim", "/World/mesh", "-o", asset, "--config", config, "--ghost-vertices", "200")
    assert result.exit_code == 0, result.output
    outputs = []
    for name, extra in (("alone", []), ("asset", ["--asset", asset])):
        output = tmp_path / f"{name}.usda"
        args = [
            "clean",
            cache,
            "-o",
            output,
            "--config",
            config,
            "--ghost-vertices",
            "200",
            "--sublayer-source",
            "--quiet",
            *extra,
        ]
        result = CliRunner().invoke(cli, list(map(str, args)))
        assert result.exit_code == 0, result.output
        outputs.append(io.read_points(output, "/World/mesh"))
    # The same computation on the same numbers, written as float32 points.
    np.testing.assert_array_equal(outputs[0], outputs[1])


def test_clean_says_where_its_noise_model_comes_from(tmp_path):
    from mocapclean import demo_data

    rest, faces, diagonal = coarse_sample_mesh(400)
    clean = demo_data._animate(rest, np.arange(24) / 24.0, diagonal)
    cache = make_usd_cache(tmp_path, demo_data.corrupt(clean, faces, "white", 0.003, seed=4), faces, name="shot.usda")
    asset = tmp_path / "shot.npz"
    assert prepare(cache, "--prim", "/World/mesh", "-o", asset, "--ghost-vertices", "200").exit_code == 0
    lines = {}
    for config in ("mocap_denoise.toml", None):
        options = [] if config is None else ["--config", CONFIGS / config, "--steps", "3"]
        args = ["clean", cache, "-o", tmp_path / f"{config}.usda", "--asset", asset, *options]
        result = CliRunner().invoke(cli, list(map(str, args)))
        assert result.exit_code == 0, result.output
        lines[config] = result.stderr
    # Prepared with the built-in defaults: a clean with them takes the asset's noise model, one
    # with other steps its own, and says which of the model's keys differ.
    assert "noise model, restoring force and rigid smoothing from the asset file" in lines[None]
    assert (
        "the asset's noise model was derived for another steps: derived from this shot" in lines["mocap_denoise.toml"]
    )


def test_a_frame_range_without_an_asset_takes_the_whole_sources_model(tmp_path):
    from mocapclean import chunks, demo_data, io
    from mocapclean.config import CleanConfig, load_config

    rest, faces, diagonal = coarse_sample_mesh(400)
    clean = demo_data._animate(rest, np.arange(48) / 24.0, diagonal)
    times = 1001.0 + np.arange(48)
    noisy = demo_data.corrupt(clean, faces, "white", 0.003, seed=5)
    cache = make_usd_cache(tmp_path, noisy, faces, name="shot.usda", times=times)
    config = CONFIGS / "mocap_denoise.toml"
    outputs, lines = {}, {}
    runs = (
        ("whole", []),
        ("range", ["--frames", "1001:1040"]),
        ("chunk", ["--frames", "1020:1030", "--handles", "default"]),
    )
    for name, extra in runs:
        output = tmp_path / f"{name}.usda"
        args = ["clean", cache, "-o", output, "--config", config, "--ghost-vertices", "200", "--sublayer-source"]
        args += extra
        result = CliRunner().invoke(cli, list(map(str, args)))
        assert result.exit_code == 0, result.output
        kept = times[19:30] if name == "chunk" else None
        outputs[name], lines[name] = io.read_points(output, "/World/mesh", kept), result.stderr
    assert "rigid smoothing from the whole source capture" in lines["range"]
    # A farm chunk (its handles as context) without an asset: the whole shot's frames.
    np.testing.assert_allclose(outputs["chunk"], outputs["whole"][19:30], rtol=0, atol=1e-5 * diagonal)
    # The range's end inside the capture fades into the source over the reach; before that, the
    # same model and the same windows give the whole shot's frames.
    reach = chunks.reach(CleanConfig(**load_config(config)))
    inside = slice(0, 40 - reach)
    assert inside.stop >= 8
    # Tolerance: the solver's (1e-5 of the diagonal), as the two flows batch different frames.
    np.testing.assert_allclose(outputs["range"][inside], outputs["whole"][inside], rtol=0, atol=1e-5 * diagonal)
    assert np.abs(outputs["whole"][inside] - noisy[inside]).max() > 1e-3 * diagonal
    # Outside the range the source shows through (float32 points).
    assert np.abs(outputs["range"][40:] - noisy[40:]).max() < 1e-6 * diagonal
