"""``./dev demo``: clean the bundled sample capture through the ``mocapclean clean`` code path.

Generates the deterministic sample capture (:func:`mocapclean.demo_data.sample_capture`, the cow
with capture-like noise), writes it as a USD cache into ``demo_output/`` through the io layer, runs
the clean command on it (:func:`mocapclean.cli.clean.run`, what the CLI runs) and prints where the
cleaned layer and the report are, and a summary: frames, jitter before and after (RMS of the second
temporal difference of the vertex positions relative to the bounding-box diagonal), RMS error to
the clean animation before and after, time taken. With matplotlib it also writes the QA plots.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "DEMO_FRAMES", "DEMO_OVERRIDES"]

#: Frames of the demo capture (1.3 seconds at 24 fps).
DEMO_FRAMES = 32
#: Parameters of the demo run on top of sample_configs/mocap_denoise.toml: a smaller ghost mesh
#: keeps the demo short, and the solver settings are pinned so that it stays so if the config changes.
DEMO_OVERRIDES = {"ghost_vertices": 400, "solver_tol": 1e-5, "solver_max_iter": 100, "sublayer_source": True}


def main(argv=None, *, directory=Path("demo_output"), stream=None, n_frames: int = DEMO_FRAMES) -> int:
    """Run the demo; return the exit code of the clean run (0, or 3 on QA warnings).

    Parameters
    ----------
    argv : list of str, optional
        ``--quiet`` silences the progress lines.
    directory : pathlib.Path
        Where the sample capture, the cleaned layer, the report and the plots go.
    stream : text stream, optional
        Where the summary is printed (stdout).
    n_frames : int
        Frames of the sample capture (at least 4, for its two interior spike frames; fewer than the
        default make a quick check).
    """
    import json

    from mocapclean import io
    from mocapclean.clean import jitter
    from mocapclean.cli.clean import CleanCommand, run
    from mocapclean.config import CleanConfig, load_config, resolve_config
    from mocapclean.demo_data import sample_capture
    from mocapclean.errors import MissingExtraError, MocapCleanError, QualityWarning

    argv = list(sys.argv[1:] if argv is None else argv)
    out = sys.stdout if stream is None else stream
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    capture = sample_capture(n_frames)
    source = directory / "sample_capture.usdc"
    prim = "/World/cow"
    times = np.arange(1001, 1001 + n_frames, dtype=np.float64)
    faces = capture.faces
    io.adapter_for(source).write_animation(
        source,
        capture.noisy,
        np.full(len(faces), 3, dtype=np.int32),
        faces.reshape(-1).astype(np.int32),
        fps=capture.fps,
        times=times,
        provenance={"demo_data.sample_capture": {"n_frames": n_frames, "seed": 0}},
        prim=prim,
    )
    config_path = Path(__file__).resolve().parent.parent / "sample_configs" / "mocap_denoise.toml"
    toml = load_config(config_path) if config_path.is_file() else {}
    config = resolve_config(CleanConfig(), toml, DEMO_OVERRIDES, config_path=config_path)
    output = directory / "sample_capture.cleaned.usda"
    job = CleanCommand(
        input=source,
        output=output,
        config=config,
        quiet="--quiet" in argv,
        command_line=("mocapclean", "clean", str(source), "-o", str(output), "--config", str(config_path)),
    )
    code = 0
    try:
        run(job)
    except QualityWarning as warning:
        print(f"mocapclean: warning: {warning}", file=out)
        code = 3
    except MocapCleanError as error:
        print(f"mocapclean: error: {error}", file=out)
        return error.exit_code
    elapsed = time.perf_counter() - started
    report = json.loads(job.report_path.read_text())
    before = io.read_points(source, prim)
    after = _composed_points(output, prim)
    diagonal = capture.bbox_diagonal

    def error_to_clean(points):
        return float(np.sqrt(np.mean(np.sum((points - capture.clean) ** 2, axis=2))) / diagonal)

    print(f"cleaned layer: {output}", file=out)
    print(f"report:        {job.report_path}", file=out)
    try:
        from mocapclean.report.plots import write_qa_plots

        for path in write_qa_plots(report, directory, stem=output.stem):
            print(f"QA plot:       {path}", file=out)
    except MissingExtraError as error:
        print(f"(no QA plots: {error})", file=out)
    summary = report["meshes"][0]["summary"]
    # Frames that did not converge kept their input: the jitter line below includes them as they are.
    unconverged = summary["not_converged_times"]
    print(
        f"frames: {n_frames} ({times[0]:g}..{times[-1]:g}), {capture.noisy.shape[1]} vertices, "
        f"{n_frames - len(unconverged)} converged"
        + (f" (kept their input: times {', '.join(f'{t:g}' for t in unconverged)})" if unconverged else ""),
        file=out,
    )
    print(
        f"jitter: {jitter(before, diagonal):.5f} -> {jitter(after, diagonal):.5f} of the bbox diagonal "
        f"(clean animation {jitter(capture.clean, diagonal):.5f}); RMS error to the clean animation "
        f"{error_to_clean(before):.5f} -> {error_to_clean(after):.5f}",
        file=out,
    )
    print(f"time: {elapsed:.1f}s", file=out)
    return code


def _composed_points(layer: Path, prim: str) -> np.ndarray:
    """Points of ``prim`` in the cleaned layer composed over its source (as a pipeline sees them)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(layer))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath(prim)).GetPointsAttr()
    return np.stack([np.asarray(attr.Get(t), dtype=np.float64) for t in attr.GetTimeSamples()])


if __name__ == "__main__":
    sys.exit(main())
