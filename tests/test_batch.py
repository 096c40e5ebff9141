"""``mocapclean batch`` on a real ``distributed.LocalCluster`` of 2 worker processes.

Three shots of two assets (tiny meshes, few frames, a 12-vertex ghost), so that a batch takes
seconds: the batch's layers against ``clean`` of each shot alone, a corrupt shot, a killed worker,
``--resume``, and the manifest's one-line errors.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean import io
from mocapclean.cli import cli
from test_chunks import _diagonal, composed

distributed = pytest.importorskip("distributed")

PARAMETERS = "{ steps = 3, restore = 0.3, solver_tol = 1e-6 }"


@pytest.fixture(scope="module")
def client():
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster,
        distributed.Client(cluster) as client,
    ):
        yield client


@pytest.fixture(scope="module")
def reference(tmp_path_factory, client):
    """The directory of a batch of shots 0, 1, 2 run without incident."""
    directory = tmp_path_factory.mktemp("reference")
    result = _batch(_write_batch(directory), client)
    assert result.exit_code == 0, result.output
    return directory


def _write_batch(directory, *, shots=(0, 1, 2), corrupt=False, restore=0.3):
    """Captures, shots and a manifest: shots 0 and 1 of asset 'grid' (shot 1 a frame range), shot 2 of asset 'quads'."""
    tri, tri_faces = grid_mesh(4, 3, quads=False)
    quad, quad_faces = grid_mesh(3, 3, quads=True)
    if not (directory / "grid_rom.usda").exists():
        make_usd_cache(directory, wave_motion(tri, 16, seed=7), tri_faces, name="grid_rom.usda")
        make_usd_cache(directory, wave_motion(quad, 16, seed=8), quad_faces, name="quads_rom.usda")
        make_usd_cache(directory, wave_motion(tri, 30, seed=0), tri_faces, name="sh010.usda")
        make_usd_cache(directory, wave_motion(tri, 30, seed=1), tri_faces, name="sh020.usda")
        make_usd_cache(directory, wave_motion(quad, 24, seed=2), quad_faces, name="sh030.usda")
        bad = wave_motion(tri, 30, seed=3)
        bad[20, 3, 1] = np.nan
        make_usd_cache(directory, bad, tri_faces, name="sh040.usda")
    entries = {
        0: 'input = "sh010.usda"\nasset = "grid"\noutput = "out/sh010.usdc"',
        1: (
            f'input = "sh020.usda"\nasset = "grid"\noutput = "out/sh020.usdc"\nframes = "5:25"\n'
            f"parameters = {{ restore = {restore} }}"
        ),
        2: 'input = "sh030.usda"\nasset = "quads"\noutput = "out/sh030.usdc"',
        3: 'input = "sh040.usda"\nasset = "grid"\noutput = "out/sh040.usdc"',
    }
    chosen = (*shots, *((3,) if corrupt else ()))
    assets = {"grid": "grid_rom.usda", "quads": "quads_rom.usda"}
    # Only the assets the shots use: each is one more preparation.
    used = sorted({"quads" if k == 2 else "grid" for k in chosen})
    text = (
        f"[batch]\nchunk_frames = 10\n\n[defaults]\nparameters = {PARAMETERS}\n"
        + "".join(
            f'\n[assets.{name}]\ncaptures = ["{assets[name]}"]\nprim = "/World/mesh"\nghost_vertices = 12\n'
            for name in used
        )
        + "".join(f"\n[[shots]]\n{entries[k]}\n" for k in chosen)
    )
    manifest = directory / "batch.toml"
    manifest.write_text(text)
    return manifest


def _batch(manifest, client, *args):
    return CliRunner().invoke(cli, ["batch", str(manifest), "--scheduler", client.scheduler.address, *args])


def _summary(directory):
    return json.loads((directory / "work" / "summary.json").read_text())


def _points(directory, shot):
    source = directory / f"{shot}.usda"
    n = {"sh010": 30, "sh020": 30, "sh030": 24}[shot]
    return composed(directory / "out" / f"{shot}.usdc", source, np.arange(1, n + 1))


def test_a_batch_gives_the_layers_of_clean_on_each_shot_alone(reference, tmp_path):
    summary = _summary(reference)
    assert {name: s["status"] for name, s in summary["shots"].items()} == {"sh010": "ok", "sh020": "ok", "sh030": "ok"}
    assert {name: a["status"] for name, a in summary["assets"].items()} == {"grid": "prepared", "quads": "prepared"}
    assert summary["frames_cleaned"] == 30 + 21 + 24 and summary["workers"] == 2
    for shot, asset, frames in (("sh010", "grid", None), ("sh020", "grid", "5:25"), ("sh030", "quads", None)):
        alone = tmp_path / f"{shot}_alone.usdc"
        args = [
            "clean",
            str(reference / f"{shot}.usda"),
            "-o",
            str(alone),
            "--asset",
            str(reference / "work" / "assets" / f"{asset}.npz"),
            "--steps",
            "3",
            "--restore",
            "0.3",
            "--quiet",
            *(["--frames", frames] if frames else []),
        ]
        config = tmp_path / "tolerance.toml"
        config.write_text("solver_tol = 1e-6\n")
        assert CliRunner().invoke(cli, [*args, "--config", str(config)]).exit_code == 0
        batch = _points(reference, shot)
        single = composed(alone, reference / f"{shot}.usda", np.arange(1, len(batch) + 1))
        # Chunks see their neighbours through handles of the flow's reach: within 1e-3 of the diagonal
        # (0 was measured: the reach covers the flow and the rigid smoothing kernel), and cleaned.
        assert np.abs(batch - single).max() < 1e-3 * _diagonal(single)
        assert np.abs(batch - io.read_points(reference / f"{shot}.usda", "/World/mesh")).max() > 1e-3 * _diagonal(
            single
        )
        report = json.loads((reference / "out" / f"{shot}.report.json").read_text())
        assert report["meshes"][0]["summary"]["n_frames"] == summary["shots"][shot]["frames"]
    # Each worker process read each asset file once: every later chunk found it cached.
    loads = [
        (load["pid"], summary["shots"][shot]["asset"])
        for shot in ("sh010", "sh020", "sh030")
        for load in summary["shots"][shot]["asset_loads"]
        if not load["cached"]
    ]
    assert len(loads) == len(set(loads))


def test_a_corrupt_shot_fails_alone(tmp_path, client):
    manifest = _write_batch(tmp_path, shots=(0, 2), corrupt=True)
    result = _batch(manifest, client)
    assert result.exit_code == 1
    assert (
        "1 of 3 shots failed" in result.output and "sh040.usda: /World/mesh: time 21: 1 points are NaN" in result.output
    )
    assert len(result.output.strip().splitlines()[-1:]) == 1
    summary = _summary(tmp_path)
    assert summary["shots"]["sh040"]["status"] == "failed" and "time 21" in summary["shots"]["sh040"]["error"]
    assert summary["shots"]["sh010"]["status"] == "ok" and summary["shots"]["sh030"]["status"] == "ok"
    assert not (tmp_path / "out" / "sh040.usdc").exists()


def test_a_worker_killed_mid_batch_is_retried_and_the_results_are_the_same(reference, tmp_path, client):
    killed = tmp_path
    manifest = _write_batch(killed)
    pids = client.run(os.getpid)
    victims = []

    def kill_a_busy_worker():
        deadline = time.monotonic() + 60
        while not victims and time.monotonic() < deadline:
            for address, keys in client.processing().items():
                if any(str(key).startswith("clean-") for key in keys) and address in pids:
                    os.kill(pids[address], signal.SIGKILL)
                    victims.append(address)
                    break
            time.sleep(0.005)

    killer = threading.Thread(target=kill_a_busy_worker)
    killer.start()
    result = _batch(manifest, client)
    killer.join()
    assert victims, "no worker was running a Clean task to kill"
    assert result.exit_code == 0, result.output
    assert all(s["status"] == "ok" for s in _summary(killed)["shots"].values())
    for shot in ("sh010", "sh020", "sh030"):
        assert np.array_equal(_points(killed, shot), _points(reference, shot))


def test_resume_after_an_interrupted_batch_redoes_only_what_is_missing(tmp_path, client):
    from mocapclean.cli import batch

    manifest = _write_batch(tmp_path)
    # A long shot (24 chunks), still being cleaned when a short one is done however fast the machine.
    rest, faces = grid_mesh(4, 3, quads=False)
    make_usd_cache(tmp_path, wave_motion(rest, 240, seed=5), faces, name="sh050.usda")
    long_shot = '\n[[shots]]\ninput = "sh050.usda"\nasset = "grid"\noutput = "out/sh050.usdc"\n'
    manifest.write_text(manifest.read_text() + long_shot)
    lines = []

    def interrupt_after_the_first_shot(line):
        # Ctrl-C as soon as one shot is done: the default local cluster is shut down, its tasks killed.
        lines.append(line)
        if line.endswith(".usdc") and ": ok in " in line:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        batch.run(manifest, workers=2, log=interrupt_after_the_first_shot)
    assert lines[0].startswith("local cluster of 2 workers")
    outputs = {shot: tmp_path / "out" / f"{shot}.usdc" for shot in ("sh010", "sh020", "sh030", "sh050")}
    done = {shot: path.stat().st_mtime_ns for shot, path in outputs.items() if path.exists()}
    assert 1 <= len(done) < len(outputs) and "sh050" not in done
    result = _batch(manifest, client, "--resume")
    assert result.exit_code == 0, result.output
    summary = _summary(tmp_path)
    assert {n: s["status"] for n, s in summary["shots"].items()} == {
        shot: "skipped" if shot in done else "ok" for shot in outputs
    }
    assert all(outputs[shot].stat().st_mtime_ns == mtime for shot, mtime in done.items())
    # An asset whose shot was done was prepared in full; another may have been cut off mid-way.
    used = {"sh010": "grid", "sh020": "grid", "sh030": "quads", "sh050": "grid"}
    assert all(summary["assets"][used[shot]]["status"] == "kept" for shot in done)
    assert {a["status"] for a in summary["assets"].values()} <= {"kept", "prepared"}
    # Another parameter for sh020 changes its fingerprint: only it is redone.
    result = _batch(_write_batch(tmp_path, restore=0.4), client, "--resume")
    assert result.exit_code == 0, result.output
    assert {n: s["status"] for n, s in _summary(tmp_path)["shots"].items()} == {
        "sh010": "skipped",
        "sh020": "ok",
        "sh030": "skipped",
    }


BAD_MANIFESTS = {
    "unknown key": (
        '[[shots]]\ninput = "a.usda"\noutput = "o.usdc"\nsolver = "full"\nframe = "1:5"\n',
        "shots[0]: unknown key 'frame'; did you mean 'frames'?",
    ),
    "unknown asset": (
        '[[shots]]\ninput = "a.usda"\noutput = "o.usdc"\nasset = "hero"\n',
        "shots[0]: asset 'hero' is not in [assets] (none)",
    ),
    "reduced without asset": (
        '[[shots]]\ninput = "a.usda"\noutput = "o.usdc"\n',
        "shots[0]: the reduced solver needs an asset",
    ),
    "bad parameter": (
        '[[shots]]\ninput = "a.usda"\noutput = "o.usdc"\nsolver = "full"\nparameters = { tau = 2 }\n',
        "tau = 2 ",
    ),
    "output over input": (
        '[[shots]]\ninput = "a.usda"\noutput = "a.usda"\nsolver = "full"\n',
        "the output of shot a would overwrite the input of shot a",
    ),
    "no shots": ("[batch]\nchunk_frames = 10\n", "needs at least one [[shots]] table"),
    "bad name": (
        '[[shots]]\nname = "sh 010"\ninput = "a.usda"\noutput = "o.usdc"\nsolver = "full"\n',
        "name 'sh 010' must be 1-48 letters",
    ),
    "chunk too short": (
        '[batch]\nchunk_frames = 2\n[[shots]]\ninput = "a.usda"\noutput = "o.usdc"\nsolver = "full"\n',
        "chunk_frames = 2 must be an integer >= 3",
    ),
}


@pytest.mark.parametrize("case", list(BAD_MANIFESTS))
def test_a_bad_manifest_is_refused_in_one_line(tmp_path, case):
    text, message = BAD_MANIFESTS[case]
    manifest = tmp_path / "bad.toml"
    manifest.write_text(text)
    result = CliRunner().invoke(cli, ["batch", str(manifest)])
    assert result.exit_code == 1 and message in result.output, result.output
    assert str(manifest) in result.output and len(result.output.strip().splitlines()) == 1


def test_the_sample_manifest_is_valid():
    from mocapclean.batch.manifest import load_manifest

    manifest = load_manifest(Path(__file__).resolve().parents[1] / "sample_configs" / "batch_manifest.toml")
    assert sorted(manifest.assets) == ["creature", "hero"] and len(manifest.shots) == 3
    shots = {shot.name: shot for shot in manifest.shots}
    assert (
        shots["sq010_sh010"].config.frames == (1001.0, 1240.0)
        and shots["sq010_sh010"].config.qa_max_displacement == 0.08
    )
    assert (
        shots["sq020_sh010"].config.pin_frames == ((1001, 1001), (1120, 1120))
        and shots["sq020_sh010"].config.restore == 0.1
    )
    assert shots["sq010_sh020"].config.steps != shots["sq010_sh010"].config.steps


def test_workers_with_a_scheduler_is_a_usage_error(tmp_path):
    manifest = _write_batch(tmp_path, shots=(2,))
    result = CliRunner().invoke(cli, ["batch", str(manifest), "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"])
    assert result.exit_code == 2 and "--workers sizes the local cluster" in result.output


def test_an_assets_fingerprint_follows_the_config_its_noise_model_is_derived_for(tmp_path):
    from mocapclean.batch.manifest import load_manifest
    from mocapclean.batch.plan import plan_asset

    manifest = _write_batch(tmp_path, shots=(2,))
    config = tmp_path / "clean.toml"
    text = manifest.read_text().replace("[defaults]\n", '[defaults]\nconfig = "clean.toml"\n')
    manifest.write_text(text)
    prints = []
    for steps in (8, 8, 9):
        config.write_text(f"steps = {steps}\n")
        asset = load_manifest(manifest).assets["quads"]
        assert asset.prepare.config_path == config and "--config" in asset.prepare_args()
        prints.append(plan_asset(asset).fingerprint)
    # The same config file's content gives the same asset; another is another asset, to prepare again.
    assert prints[0] == prints[1] != prints[2]
