"""JSON report: schema validity, null handling, atomic writing, QA summary."""

import copy
import json
from datetime import UTC, datetime

import numpy as np
import pytest

from mocapclean.config import CleanConfig
from mocapclean.report.json import (
    SCHEMA_PATH,
    build_mesh_report,
    build_report,
    read_report,
    summarize_quality,
    validate_report,
    write_report,
)

jsonschema = pytest.importorskip("jsonschema")


def _mesh(n_frames=6, **overrides):
    rng = np.random.default_rng(0)
    args = dict(
        times=1001.0 + np.arange(n_frames),
        energy_in=rng.uniform(1.0, 2.0, n_frames - 1),
        energy_out=rng.uniform(0.1, 0.5, n_frames - 1),
        gradient_norm_in=np.r_[np.nan, rng.uniform(1.0, 2.0, n_frames - 2), np.nan],
        gradient_norm_out=np.r_[np.nan, rng.uniform(0.0, 0.1, n_frames - 2), np.nan],
        jitter_in=np.r_[np.nan, np.full(n_frames - 2, 0.02), np.nan],
        jitter_out=np.r_[np.nan, np.full(n_frames - 2, 0.01), np.nan],
        region_jitter_in=np.r_[np.nan, np.full(n_frames - 2, 0.02), np.nan][:, None] * [1.0, 1.0],
        region_jitter_out=np.r_[np.nan, np.full(n_frames - 2, 0.01), np.nan][:, None] * [0.5, 1.5],
        regions=[("cluster 1", 1500), ("cluster 2", 1404)],
        displacement_rms=rng.uniform(0.001, 0.002, n_frames),
        displacement_max=rng.uniform(0.003, 0.005, n_frames),
        converged=np.ones(n_frames, dtype=bool),
        bbox_diagonal=2.0,
        frame_diagonals=np.full(n_frames, 2.0),
        curve_length_in=12.0,
        curve_length_out=3.0,
        n_vertices=2904,
        n_ghost_vertices=1250,
        subspace_size=20,
        qa="all",
        thresholds=CleanConfig().qa_thresholds(),
        parameters=CleanConfig().to_dict(),
        timings={"read_s": 0.1, "prepare_s": 0.5, "flow_s": 2.0, "write_s": 0.2},
    )
    args.update(overrides)
    return build_mesh_report("/World/cow", **args)


def _report(*meshes):
    return build_report(
        meshes=meshes or [_mesh()],
        command_line=["mocapclean", "clean", "in put.usd", "-o", "out.usda"],
        input_path="in put.usd",
        input_fingerprint="sha256:abc",
        output_path="out.usda",
        parameters=CleanConfig().to_dict(),
        frames_per_second=24.0,
        created=datetime(2026, 12, 13, 10, 0, tzinfo=UTC),
    )


def test_schema_is_a_valid_draft_2020_12_schema():
    schema = json.loads(SCHEMA_PATH.read_text())
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)


def test_built_report_validates_and_has_the_documented_content():
    report = _report()
    validate_report(report)
    assert report["schema_version"] == "2.1"
    assert report["command_line"] == "mocapclean clean 'in put.usd' -o out.usda"
    mesh = report["meshes"][0]
    assert [f["time"] for f in mesh["frames"]] == [1001.0 + i for i in range(6)]
    first = mesh["frames"][0]
    assert first["displacement_max_rel"] == pytest.approx(first["displacement_max"] / 2.0)
    summary = mesh["summary"]
    assert summary["frame_range"] == [1001.0, 1006.0]
    assert summary["n_not_converged"] == 0 and summary["subspace_size"] == 20
    assert summary["displacement_max"] == max(f["displacement_max"] for f in mesh["frames"])
    assert set(summary["timings"]) == {"read_s", "prepare_s", "flow_s", "write_s"}


def test_undefined_values_are_null_with_a_reason():
    frames = _report()["meshes"][0]["frames"]
    last = frames[-1]
    assert last["energy_in"] is None and last["energy_out"] is None
    assert "no segment to a next frame" in last["notes"]["energy_in"]
    assert frames[0]["gradient_norm_in"] is None and "NaN" in frames[0]["notes"]["gradient_norm_in"]
    assert frames[1]["notes"] == {}


def test_diverged_values_never_reach_the_json(tmp_path):
    mesh = _mesh(displacement_max=np.r_[0.001, np.inf, 0.001, 0.001, 0.001, 0.001], curve_length_out=np.nan)
    frame = mesh["frames"][1]
    assert frame["displacement_max"] is None and "diverged" in frame["notes"]["displacement_max"]
    assert mesh["summary"]["displacement_max"] is None and "not finite" in mesh["summary"]["notes"]["displacement_max"]
    assert mesh["summary"]["curve_length_out"] is None
    path = tmp_path / "report.json"
    write_report(path, _report(mesh))
    constants = []
    validate_report(json.loads(path.read_text(), parse_constant=constants.append))
    assert constants == []


def test_segment_energies_may_be_given_per_frame():
    mesh = _mesh(energy_in=np.r_[1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert mesh["frames"][-1]["energy_in"] == 1.0 and mesh["frames"][-1]["energy_out"] is None


@pytest.mark.parametrize(
    "breakage",
    [
        lambda r: r.pop("schema_version"),
        lambda r: r.update(schema_version="1.0"),
        lambda r: r["meshes"][0]["frames"][0].update(converged="yes"),
        lambda r: r["meshes"][0]["frames"][0].update(energy_in=-1.0),
        lambda r: r["meshes"][0]["frames"][0].update(jitter=0.1),
        lambda r: r["meshes"][0]["frames"][1].update(flags=["worse"]),
        lambda r: r["meshes"][0]["summary"]["thresholds"].pop("max_jitter_ratio"),
        lambda r: r["meshes"][0].pop("verdict"),
        lambda r: r["meshes"][0]["summary"]["timings"].pop("flow_s"),
        lambda r: r["meshes"][0]["summary"].update(frame_range=[1001.0]),
        lambda r: r["meshes"][0].update(frames=[]),
    ],
)
def test_broken_reports_fail_validation(breakage, tmp_path):
    report = copy.deepcopy(_report())
    breakage(report)
    with pytest.raises(ValueError, match="does not follow schema"):
        validate_report(report)
    path = tmp_path / "report.json"
    with pytest.raises(ValueError):
        write_report(path, report)
    assert not path.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("old", "new"), [("full", "all"), ("fast", "sampled"), ("none", "none")])
def test_a_schema_2_0_report_reads_with_its_qa_level_renamed(old, new, tmp_path):
    report = copy.deepcopy(_report())
    report["schema_version"] = "2.0"
    report["meshes"][0]["summary"]["qa"] = old
    path = tmp_path / "old.report.json"
    path.write_text(json.dumps(report))
    read = read_report(path)
    assert read["schema_version"] == "2.1" and read["meshes"][0]["summary"]["qa"] == new
    validate_report(read)


def test_write_is_atomic_and_keeps_the_old_file_on_failure(tmp_path):
    path = tmp_path / "report.json"
    write_report(path, _report())
    before = path.read_text()
    assert json.loads(before)["meshes"][0]["prim"] == "/World/cow"
    broken = _report()
    broken["meshes"][0]["summary"]["n_frames"] = 0
    with pytest.raises(ValueError):
        write_report(path, broken)
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


@pytest.mark.parametrize(
    "call",
    [
        lambda: _mesh(times=[]),
        lambda: _mesh(displacement_rms=np.zeros(3)),
        lambda: _mesh(converged=np.ones(6)),
        lambda: _mesh(bbox_diagonal=0.0),
        lambda: _mesh(timings={"read_s": 1.0}),
    ],
)
def test_bad_arrays_are_rejected(call):
    with pytest.raises(ValueError):
        call()


def test_summarize_quality_reports_unconverged_frames_and_large_displacements():
    thresholds = CleanConfig().qa_thresholds()
    assert summarize_quality(_report(), thresholds) == []
    converged = np.ones(6, dtype=bool)
    converged[[2, 4]] = False
    moved = np.r_[0.001, 0.3, 0.001, 0.25, 0.001, 0.001]
    violations = summarize_quality(_report(_mesh(converged=converged, displacement_max=moved)), thresholds)
    assert len(violations) == 2
    assert "/World/cow: 2 frames did not converge" in violations[0] and "1003, 1005" in violations[0]
    assert "2 frames move a vertex by more than 5.00%" in violations[1] and "worst 15.00% at time 1002" in violations[1]
    assert summarize_quality(_report(_mesh(converged=converged)), {**thresholds, "max_unconverged": 2}) == []


def test_summarize_quality_flags_non_finite_displacements():
    violations = summarize_quality(
        _report(_mesh(displacement_max=np.r_[np.nan, np.zeros(5)])), CleanConfig().qa_thresholds()
    )
    assert violations == ["/World/cow: displacement is not finite at times 1001"]


def test_jitter_regions_normalised_energies_and_per_frame_boxes():
    diagonals = np.array([1.0, 2.0, 4.0, 4.0, 2.0, 1.0])
    mesh = _mesh(frame_diagonals=diagonals, displacement_max=np.full(6, 0.04))
    frames, summary = mesh["frames"], mesh["summary"]
    # Per-frame relative values divide by the frame's own box; the summary's by the shot's.
    assert [f["displacement_max_rel"] for f in frames] == pytest.approx(0.04 / diagonals)
    assert frames[2]["jitter_in"] == pytest.approx(0.02 / 4.0) and frames[2]["bbox_diagonal"] == 4.0
    assert frames[0]["jitter_in"] is None and "jitter_in" in frames[0]["notes"]
    assert frames[1]["region_jitter_out"] == pytest.approx([0.005 / 2.0, 0.015 / 2.0])
    assert summary["jitter_ratio"] == pytest.approx(0.5) and summary["jitter_in"] == pytest.approx(0.02 / 2.0)
    assert [r["jitter_ratio"] for r in summary["regions"]] == pytest.approx([0.25, 0.75])
    # Normalised energies: the input's mean segment energy is 1.
    assert np.mean([f["energy_in_norm"] for f in frames[:-1]]) == pytest.approx(1.0)
    assert frames[0]["energy_out_norm"] == pytest.approx(frames[0]["energy_out"] / summary["energy_scale"])
    assert summary["frame_bbox_diagonal_range"] == [1.0, 4.0]
    assert summary["thresholds"] == CleanConfig().qa_thresholds()
    assert mesh["verdict"]["passed"] and mesh["verdict"]["line"].startswith("PASS /World/cow: jitter x0.50")


def test_a_rise_in_jitter_fails_the_verdict_and_flags_its_frames():
    rising = np.r_[np.nan, 0.02, 0.03, 0.02, 0.02, np.nan]
    mesh = _mesh(jitter_out=rising, gradient_norm_out=np.r_[np.nan, 5.0, 0.0, 0.0, 0.0, np.nan])
    assert mesh["frames"][2]["flags"] == ["jitter_rose"] and mesh["frames"][1]["flags"] == ["gradient_norm_rose"]
    assert mesh["frames"][3]["flags"] == []
    assert mesh["summary"]["flagged_times"] == {"jitter_rose": [1003.0], "gradient_norm_rose": [1002.0]}
    verdict = mesh["verdict"]
    assert (
        not verdict["passed"]
        and "jitter rose: output/input 1.15 (allowed 1.00), rising on 1 frames: times 1003" in verdict["line"]
    )
    assert summarize_quality(_report(mesh), CleanConfig().qa_thresholds()) == [f"/World/cow: {verdict['reasons'][0]}"]
    assert summarize_quality(_report(mesh), {**CleanConfig().qa_thresholds(), "max_jitter_ratio": 1.2}) == []


def test_unmeasured_jitter_passes_with_a_note():
    nan = np.full(6, np.nan)
    mesh = _mesh(
        jitter_in=nan,
        jitter_out=nan,
        region_jitter_in=nan[:, None] * [1, 1],
        region_jitter_out=nan[:, None] * [1, 1],
        energy_in=nan[:5],
        energy_out=nan[:5],
        qa="none",
    )
    validate_report(_report(mesh))
    assert mesh["summary"]["jitter_ratio"] is None and "not measured" in mesh["summary"]["notes"]["jitter_ratio"]
    assert mesh["summary"]["energy_scale"] is None and mesh["verdict"]["passed"]
    assert "jitter not measured" in mesh["verdict"]["line"]
