"""QA reports people look at: ``mocapclean report``, ``clean --qa/--qa-layer/--qa-level``, EXR, HTML in Chromium."""

from __future__ import annotations

import io as text_io
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import grid_mesh, make_usd_cache, wave_motion
from mocapclean import io
from mocapclean.cli import cli
from mocapclean.cli.clean import CleanCommand, run
from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology
from mocapclean.report.vertex import vertex_values

FAST = ["--solver", "full", "--steps", "3", "--restore", "0.3", "--quiet"]
TIMES = 1001.0 + np.arange(12)


def _shot(directory: Path, name="shot010", seed=4):
    rest, faces = grid_mesh(5, 4, quads=False)
    return make_usd_cache(directory, wave_motion(rest, TIMES.size, seed=seed), faces, name=f"{name}.usda", times=TIMES)


def _clean(source: Path, *options):
    output = source.with_name(source.stem + ".clean.usda")
    result = CliRunner().invoke(
        cli, ["clean", str(source), "-o", str(output), *FAST, *map(str, options)], catch_exceptions=False
    )
    return result, output, output.with_suffix(".report.json")


def _report(*args):
    return CliRunner().invoke(cli, ["report", *map(str, args)], catch_exceptions=False)


@pytest.fixture
def cleaned(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    source = _shot(tmp_path)
    result, output, report = _clean(source)
    assert result.exit_code == 0, result.output
    return source, output, report


def _expected_values(source, output, report):
    mesh = report["meshes"][0]
    prim, times = mesh["prim"], np.array([f["time"] for f in mesh["frames"]])
    info = io.read_info(source).mesh(prim)
    topology = MeshTopology.from_polygons(info.face_vertex_counts, info.face_vertex_indices, info.n_vertices)
    before, after = io.read_points(source, prim, times), io.read_cleaned_points(source, output, prim, times)
    return vertex_values(lambda a, b: before[a:b], lambda a, b: after[a:b], times.size, topology)


def test_exr_heat_map_reads_back_exactly_with_its_metadata(cleaned, tmp_path):
    import OpenEXR

    source, output, report_path = cleaned
    result = _report(report_path, "-o", tmp_path / "qa", "--quiet")
    assert result.exit_code == 0, result.output
    page = tmp_path / "qa" / "shot010.clean.html"
    assert result.output.splitlines()[0] == str(page) and result.output.splitlines()[1].startswith(
        "  PASS /World/mesh: jitter x"
    )
    report = json.loads(report_path.read_text())
    expected = _expected_values(source, output, report)
    with OpenEXR.File(
        str(tmp_path / "qa" / "shot010.clean" / "World_mesh.heatmap.exr"), separate_channels=True
    ) as image:
        channels = {name: channel.pixels.copy() for name, channel in image.channels().items()}
        # The File's header dict is emptied when the file closes.
        header = {key: image.header()[key] for key in image.header()}
    assert sorted(channels) == ["displacement", "energy_in", "energy_out"]
    for name in channels:
        assert channels[name].dtype == np.float32 and channels[name].shape == (12, 30)
        np.testing.assert_array_equal(channels[name], getattr(expected, name))
    assert header["compression"] == OpenEXR.ZIP_COMPRESSION
    assert json.loads(header["mocapclean:timeCodes"]) == TIMES.tolist()
    assert json.loads(header["mocapclean:frameRange"]) == [1001.0, 1012.0]
    assert header["mocapclean:prim"] == "/World/mesh" and "point k of /World/mesh" in header["mocapclean:vertexOrder"]
    assert header["mocapclean:inputSha256"] == report["input"]["fingerprint"]
    # The rows agree with the report's per-frame numbers: maximum displacement, and the local energies sum
    # to the segment energies.
    frames = report["meshes"][0]["frames"]
    np.testing.assert_allclose(channels["displacement"].max(axis=1), [f["displacement_max"] for f in frames], rtol=1e-5)
    np.testing.assert_allclose(
        channels["energy_in"][:-1].sum(axis=1, dtype=np.float64), [f["energy_in"] for f in frames[:-1]], rtol=1e-4
    )
    assert np.isnan(channels["energy_out"][-1]).all()


def test_report_refuses_an_input_changed_since_the_report(cleaned, tmp_path):
    source, _, report_path = cleaned
    source.write_text(source.read_text() + "\n")
    result = CliRunner().invoke(cli, ["report", str(report_path), "-o", str(tmp_path / "qa"), "--quiet"])
    assert result.exit_code == 1
    message = result.output.strip().splitlines()
    assert len(message) == 1 and message[0].startswith(
        f"mocapclean: error: {source}: its sha256 is not the one in {report_path}"
    )
    assert not (tmp_path / "qa" / "shot010.clean.html").exists()


def test_a_frame_that_did_not_converge_fails_the_verdict_and_shows_on_the_page(tmp_path, monkeypatch):
    from pxr import Sdf

    monkeypatch.chdir(tmp_path)
    config = tmp_path / "tight.toml"
    config.write_text("solver_max_iter = 1\nsolver_tol = 1e-12\n")
    result, output, report_path = _clean(_shot(tmp_path), "--config", config, "--qa", tmp_path / "qa")
    assert result.exit_code == 3 and "did not converge" in result.output
    mesh = json.loads(report_path.read_text())["meshes"][0]
    failed = mesh["summary"]["not_converged_times"]
    assert failed and not mesh["verdict"]["passed"] and mesh["verdict"]["line"].startswith("FAIL /World/mesh:")
    assert f"{len(failed)} frames did not converge" in mesh["verdict"]["line"]
    page = (tmp_path / "qa" / "shot010.clean.html").read_text()
    section = page.split("<h3>Frames that did not converge</h3>")[1].split("<h3>")[0]
    # Each failed frame is listed with its time code (HH:MM:SS:FF at the cache's 24 fps).
    for t in failed:
        frames = int(t)
        assert f"{t:g} (00:00:{frames // 24:02d}:{frames % 24:02d})" in section
    assert 'class="fail">FAIL /World/mesh' in page
    status = Sdf.Layer.FindOrOpen(str(output)).customLayerData["mocapclean"]["meshes"]["/World/mesh"]
    assert list(status["not_converged"]) == failed and status["verdict"] == "FAIL"


def test_qa_layer_adds_displacement_and_heat_map_primvars(cleaned, tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    source, output, _ = cleaned
    qa_layer = tmp_path / "shot.qa.usda"
    result, output, report_path = _clean(source, "--qa-layer", qa_layer)
    assert result.exit_code == 0, result.output
    root = Sdf.Layer.CreateAnonymous(".usda")
    root.subLayerPaths = [str(qa_layer), str(output), str(source)]
    stage = Usd.Stage.Open(root)
    mesh = stage.GetPrimAtPath("/World/mesh")
    primvars = UsdGeom.PrimvarsAPI(mesh)
    displacement, color = primvars.GetPrimvar("mocapclean:displacement"), primvars.GetPrimvar("displayColor")
    assert displacement.GetInterpolation() == color.GetInterpolation() == UsdGeom.Tokens.vertex
    assert list(displacement.GetAttr().GetTimeSamples()) == TIMES.tolist()
    before, after = io.read_points(source, "/World/mesh"), io.read_cleaned_points(source, output, "/World/mesh", TIMES)
    for t, a, b in zip(TIMES, before, after):
        np.testing.assert_allclose(np.asarray(displacement.Get(t)), np.linalg.norm(b - a, axis=1), rtol=1e-5, atol=1e-7)
        colors = np.asarray(color.Get(t))
        assert colors.shape == (30, 3) and colors.min() >= 0 and colors.max() <= 1
    # The most displaced vertex of the shot wears the top colour of the scale.
    moved = np.linalg.norm(after - before, axis=2)
    frame, vertex = np.unravel_index(np.argmax(moved), moved.shape)
    np.testing.assert_allclose(np.asarray(color.Get(TIMES[frame]))[vertex], [0.85, 0.1, 0.05], atol=1e-6)
    data = Sdf.Layer.FindOrOpen(str(qa_layer)).customLayerData["mocapclean"]
    assert (
        data["meshes"]["/World/mesh"]["verdict"] == "PASS"
        and list(data["meshes"]["/World/mesh"]["not_converged"]) == []
    )
    assert json.loads(report_path.read_text())["output"]["qa_layer"] == str(qa_layer)


def test_qa_levels_fast_and_none(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    source = _shot(tmp_path)
    result, _, report_path = _clean(source, "--qa-level", "none")
    assert result.exit_code == 0, result.output
    mesh = json.loads(report_path.read_text())["meshes"][0]
    assert mesh["summary"]["qa"] == "none" and mesh["summary"]["jitter_ratio"] is None
    assert all(f["energy_in"] is None and f["jitter_out"] is None for f in mesh["frames"])
    assert (
        all(f["displacement_max"] is not None for f in mesh["frames"])
        and "jitter not measured" in mesh["verdict"]["line"]
    )
    result, _, report_path = _clean(source, "--qa-level", "sampled")
    mesh = json.loads(report_path.read_text())["meshes"][0]
    frames = mesh["frames"]
    assert [i for i, f in enumerate(frames) if f["energy_in"] is not None] == [0, 8]
    assert all(f["jitter_in"] is not None for f in frames[1:-1])
    # A sum over the measured segments only would pass for the curve's length.
    assert (
        mesh["summary"]["curve_length_in"] is None
        and "not every segment" in mesh["summary"]["notes"]["curve_length_in"]
    )
    result, _, report_path = _clean(source, "--qa-level", "all")
    summary = json.loads(report_path.read_text())["meshes"][0]["summary"]
    frames = json.loads(report_path.read_text())["meshes"][0]["frames"]
    assert summary["curve_length_in"] > sum(f["energy_in"] for f in frames[:-1]) > 0


def test_qa_phases_follow_progress_100_with_eta_lines(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    source = _shot(tmp_path)
    stream = text_io.StringIO()
    config = CleanConfig(steps=3, restore=0.3)
    run(
        CleanCommand(
            input=source, output=tmp_path / "out.usda", config=config, solver="full", qa_directory=tmp_path / "qa"
        ),
        progress_stream=stream,
    )
    lines = stream.getvalue().splitlines()
    after = lines[lines.index("Progress: 100%") + 1 :]
    assert any("QA output metrics" in line and "ETA" in line for line in after)
    assert any("QA per-vertex values" in line and "ETA" in line for line in after)
    assert after[-1].endswith(f"QA page: {tmp_path / 'qa' / 'out.html'}")


def _chromium():
    """The Chromium binary, installing Debian's package when missing and running as root."""
    for name in ("chromium", "chromium-browser"):
        if shutil.which(name):
            return shutil.which(name)
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        pytest.skip(
            "headless Chromium is not installed and cannot be installed here (needs root and apt-get: "
            "apt-get install -y chromium)"
        )
    install = subprocess.run(
        ["apt-get", "install", "-y", "chromium"],
        capture_output=True,
        text=True,
        env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"},
    )
    if install.returncode != 0 or not shutil.which("chromium"):
        pytest.skip(f"apt-get install -y chromium failed: {install.stderr.strip().splitlines()[-1:]}")
    return shutil.which("chromium")


def _headless(chromium, *args):
    return subprocess.run(
        [
            chromium,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
            *map(str, args),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


# Appended to a copy of a page: after load, the title says how many images decoded.
_PROBE = """<script>
window.addEventListener('load', () => {
  const images = Array.from(document.images);
  document.title = 'images ' + images.filter(i => i.complete && i.naturalWidth > 0).length + '/' + images.length;
});
</script>"""


def test_pages_render_in_headless_chromium_with_every_image(tmp_path, monkeypatch):
    from matplotlib.image import imread

    chromium = _chromium()
    monkeypatch.chdir(tmp_path)
    reports = []
    for name, seed in (("shot010", 1), ("shot020", 2)):
        result, _, report = _clean(
            _shot(tmp_path, name, seed), *(("--config", "tight.toml") if name == "shot020" else ())
        )
        reports.append(report)
        if name == "shot010":
            (tmp_path / "tight.toml").write_text("solver_max_iter = 1\nsolver_tol = 1e-12\n")
    result = _report(*reports, "-o", tmp_path / "qa", "--quiet")
    assert result.exit_code == 0, result.output
    page = tmp_path / "qa" / "shot010.clean.html"
    probe = page.with_name("probe.html")
    probe.write_text(page.read_text().replace("</body>", _PROBE + "</body>"))
    dom = _headless(chromium, "--dump-dom", probe.as_uri())
    assert dom.returncode == 0, dom.stderr
    assert re.search(r"<title>images 2/2</title>", dom.stdout), dom.stdout[:300]
    # Console errors (a script error, an image that failed to load) are logged as CONSOLE or ERROR lines.
    assert not [line for line in dom.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line], dom.stderr
    shot = tmp_path / "shot.png"
    capture = _headless(chromium, f"--screenshot={shot}", "--window-size=1200,2400", page.as_uri())
    assert capture.returncode == 0 and shot.exists(), capture.stderr
    pixels = imread(shot)[..., :3]
    # Not blank: text, tables and plots cover a good part of the page in more than a few colours.
    assert (pixels.min(axis=2) < 0.9).mean() > 0.05 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 100
    # The index lists the failing shot first, and sorts when a column is clicked.
    index = (tmp_path / "qa" / "index.html").read_text()
    assert index.index("shot020.clean.html") < index.index("shot010.clean.html")
    sorted_probe = index.replace("</body>", "<script>sortBy(0); sortBy(0);</script></body>")
    (tmp_path / "qa" / "sorted.html").write_text(sorted_probe)
    dom = _headless(chromium, "--dump-dom", (tmp_path / "qa" / "sorted.html").as_uri())
    body = dom.stdout.split("<tbody")[1]
    assert body.index("shot010.clean.html") < body.index("shot020.clean.html"), body[:500]


def test_an_alembic_shot_renders_its_pages_and_refuses_a_qa_layer(tmp_path, monkeypatch):
    import OpenEXR

    from conftest import make_abc_cache

    pytest.importorskip("alembic3d")
    monkeypatch.chdir(tmp_path)
    rest, faces = grid_mesh(4, 3, quads=True)
    source = make_abc_cache(tmp_path, wave_motion(rest, 8, seed=2), faces, name="shot030.abc")
    output = tmp_path / "shot030.clean.abc"
    result = CliRunner().invoke(
        cli, ["clean", str(source), "-o", str(output), *FAST, "--qa", "qa"], catch_exceptions=False
    )
    assert result.exit_code == 0, result.output
    # clean --qa (cleaned points in memory) and a later mocapclean report (read from the archive) agree.
    assert _report("shot030.clean.report.json", "-o", "later", "--quiet").exit_code == 0
    channels = []
    for directory in ("qa", "later"):
        with OpenEXR.File(
            str(tmp_path / directory / "shot030.clean" / "body_bodyShape.heatmap.exr"), separate_channels=True
        ) as image:
            channels.append({name: channel.pixels.copy() for name, channel in image.channels().items()})
    for name in channels[0]:
        np.testing.assert_array_equal(channels[0][name], channels[1][name])
    before, after = io.read_points(source, "/body/bodyShape"), io.read_points(output, "/body/bodyShape")
    np.testing.assert_array_equal(
        channels[0]["displacement"], np.linalg.norm(after - before, axis=2).astype(np.float32)
    )
    assert (tmp_path / "qa" / "shot030.clean.html").exists()
    result = CliRunner().invoke(
        cli, ["clean", str(source), "-o", str(tmp_path / "again.abc"), *FAST, "--qa-layer", "qa.usda"]
    )
    assert result.exit_code == 1 and "a QA layer composes over a USD source only" in result.output
    assert not (tmp_path / "again.abc").exists()


def test_the_jitter_threshold_of_the_config_fails_the_verdict_with_exit_3(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = tmp_path / "strict.toml"
    # Cleaning halves the jitter of this shot; a ratio of at most 0.01 asks for more.
    config.write_text("qa_max_jitter_ratio = 0.01\n")
    result, output, report_path = _clean(_shot(tmp_path), "--config", config)
    assert (
        result.exit_code == 3
        and "jitter fell too little: output/input" in result.output
        and "(allowed 0.01)" in result.output
    )
    mesh = json.loads(report_path.read_text())["meshes"][0]
    assert mesh["summary"]["thresholds"]["max_jitter_ratio"] == 0.01 and not mesh["verdict"]["passed"]
    assert output.exists()


def test_index_lists_failed_shots_first_then_by_jitter_ratio():
    from mocapclean.report.html import index_page, timecode

    rows = [
        {
            "shot": name,
            "page": f"{name}.html",
            "passed": passed,
            "meshes": 1,
            "frames": 10,
            "jitter_ratio": ratio,
            "displacement_max_rel": 0.01,
            "not_converged": 0,
            "reasons": [] if passed else [f"FAIL {name}"],
        }
        for name, passed, ratio in (
            ("calm", True, 0.4),
            ("rough", True, 0.9),
            ("broken", False, 1.3),
            ("unmeasured", True, None),
        )
    ]
    page = index_page(rows)
    assert [page.index(f'href="{name}.html"') for name in ("broken", "rough", "calm", "unmeasured")] == sorted(
        page.index(f'href="{name}.html"') for name in ("broken", "rough", "calm", "unmeasured")
    )
    assert timecode(1001.0, 24.0) == "1001 (00:00:41:17)" and timecode(12.5, None) == "12.5"
