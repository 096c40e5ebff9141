"""``./dev demo`` (:func:`mocapclean.demo.main`) on a short capture: outputs, printed summary, exit code."""

from __future__ import annotations

import io as text_io
import json
import re
from pathlib import Path

import numpy as np

from mocapclean import io
from mocapclean.clean import jitter
from mocapclean.config import CleanConfig, load_config, resolve_config
from mocapclean.demo import DEMO_OVERRIDES, main
from mocapclean.demo_data import sample_capture
from mocapclean.report.json import summarize_quality, validate_report

CONFIG = Path(__file__).resolve().parent.parent / "sample_configs" / "mocap_denoise.toml"
NUMBER = r"(\d+\.\d+)"


def test_demo_prints_its_outputs_and_an_honest_summary(tmp_path):
    from pxr import Usd, UsdGeom

    stream = text_io.StringIO()
    code = main(["--quiet"], directory=tmp_path, stream=stream, n_frames=6)
    lines = stream.getvalue().splitlines()
    layer, report_path = tmp_path / "sample_capture.cleaned.usda", tmp_path / "sample_capture.cleaned.report.json"
    assert f"cleaned layer: {layer}" in lines and f"report:        {report_path}" in lines
    assert f"QA plot:       {tmp_path / 'sample_capture.cleaned.qa.png'}" in lines
    assert (tmp_path / "sample_capture.cleaned.qa.png").stat().st_size > 0
    report = json.loads(report_path.read_text())
    validate_report(report)
    summary = report["meshes"][0]["summary"]

    # The exit code is 3 exactly when the report fails the run's QA thresholds, and then says why.
    config = resolve_config(CleanConfig(), load_config(CONFIG), DEMO_OVERRIDES, config_path=CONFIG)
    violations = summarize_quality(report, config.qa_thresholds())
    assert code == (3 if violations else 0)
    assert [line for line in lines if line.startswith("mocapclean: warning:")] == (
        [f"mocapclean: warning: outputs written ({layer}, {report_path}), but: " + "; ".join(violations)]
        if violations
        else []
    )

    frames, jitters, elapsed = lines[-3:]
    converged = re.fullmatch(
        r"frames: 6 \(1001\.\.1006\), 2904 vertices, (\d) converged(?: \(kept their input: times (.*)\))?", frames
    )
    assert converged, frames
    assert int(converged.group(1)) == 6 - summary["n_not_converged"]
    assert converged.group(2) == (", ".join(f"{t:g}" for t in summary["not_converged_times"]) or None)
    measured = re.fullmatch(
        rf"jitter: {NUMBER} -> {NUMBER} of the bbox diagonal \(clean animation {NUMBER}\); "
        rf"RMS error to the clean animation {NUMBER} -> {NUMBER}",
        jitters,
    )
    assert measured, jitters
    assert re.fullmatch(rf"time: {NUMBER}s", elapsed)

    # The printed numbers are those of the cache and of the composed layer, as a pipeline sees them.
    capture = sample_capture(6)
    stage = Usd.Stage.Open(str(layer))
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/World/cow")).GetPointsAttr()
    after = np.stack([np.asarray(points.Get(t), dtype=np.float64) for t in range(1001, 1007)])
    before = io.read_points(tmp_path / "sample_capture.usdc", "/World/cow")
    diagonal = capture.bbox_diagonal

    def error(frames):
        return np.sqrt(np.mean(np.sum((frames - capture.clean) ** 2, axis=2))) / diagonal

    printed = [float(value) for value in measured.groups()]
    expected = [
        jitter(before, diagonal),
        jitter(after, diagonal),
        jitter(capture.clean, diagonal),
        error(before),
        error(after),
    ]
    np.testing.assert_allclose(printed, expected, rtol=0, atol=6e-6)
    assert not np.allclose(after, before)
