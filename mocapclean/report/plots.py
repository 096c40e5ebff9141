"""QA plots of a clean report: per-frame gradient norm (the paper's Figure 7), energy, jitter,
displacement and curve length, and the preview of a per-vertex heat map.

matplotlib is imported only when a plot is drawn (the ``plot`` extra); the report module and the
CLI do not need it. Figures are rendered to PNG bytes (the HTML page embeds them) and written
through :func:`mocapclean.io.atomic_output`.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from mocapclean.errors import MissingExtraError
from mocapclean.io.atomic import atomic_output

__all__ = ["qa_figure_png", "heatmap_png", "write_png", "write_qa_plots"]

_IN, _OUT = "tab:red", "tab:blue"


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise MissingExtraError("QA plots", "plot", "matplotlib") from None
    return plt


def _png(figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    _pyplot().close(figure)
    return buffer.getvalue()


def qa_figure_png(mesh: dict) -> bytes:
    """The QA figure of one mesh of a report, as PNG bytes.

    Five panels over the time codes, input in red and output in blue: the gradient norm of (4) on a
    log axis (Figure 7), the normalised segment energy, the jitter (RMS second difference over the
    frame's bounding-box diagonal), the displacement (maximum and RMS over the diagonal), and the
    curve length (4) accumulated over the segments.

    Parameters
    ----------
    mesh : dict
        One entry of a report's ``meshes`` (:func:`mocapclean.report.json.build_mesh_report`).

    Raises
    ------
    MissingExtraError
        When matplotlib is not installed.
    """
    plt = _pyplot()
    frames = mesh["frames"]
    times = np.array([f["time"] for f in frames])

    def series(name):
        return np.array([np.nan if f[name] is None else f[name] for f in frames], dtype=np.float64)

    figure, axes = plt.subplots(5, 1, figsize=(9, 12), sharex=True, constrained_layout=True)
    for axis, name, label in (
        (axes[0], "gradient_norm", "|gradient of (4)| (eq. 3)"),
        (axes[1], "energy", "E(x_i, x_i+1) / input mean"),
        (axes[2], "jitter", "jitter / bbox diagonal"),
    ):
        suffix, drawn = ("_norm" if name == "energy" else ""), False
        for side, color, text in (("in", _IN, "input"), ("out", _OUT, "cleaned")):
            values = series(f"{name}_{side}{suffix}")
            # A log axis cannot show zeros or unmeasured frames: they are left out, the measured ones joined.
            shown = np.isfinite(values) & (values > 0)
            axis.semilogy(
                times[shown], values[shown], color=color, label=text, marker="." if shown.sum() < 60 else None
            )
            drawn |= bool(shown.any())
        if not drawn:
            _not_measured(axis, mesh)
        axis.set_ylabel(label)
        axis.legend(loc="upper right")
    axes[0].set_title(f"{mesh['prim']}: gradient norm per frame (Figure 7)")
    axes[1].set_title("deformation energy per segment, normalised by the input's mean")
    axes[2].set_title("positional jitter (RMS second difference) per frame")
    flagged = [f["time"] for f in frames if "jitter_rose" in f["flags"]]
    if flagged:
        axes[2].scatter(
            flagged, series("jitter_out")[np.isin(times, flagged)], color="black", zorder=3, s=12, label="jitter rose"
        )
        axes[2].legend(loc="upper right")
    axes[3].plot(times, series("displacement_max_rel"), color="tab:purple", label="max")
    axes[3].plot(times, series("displacement_rms_rel"), color="tab:green", label="RMS")
    threshold = mesh["summary"]["thresholds"]["max_displacement"]
    axes[3].axhline(threshold, color="black", linestyle="--", linewidth=0.8, label=f"threshold {threshold:.1%}")
    not_converged = mesh["summary"]["not_converged_times"]
    for t in not_converged:
        axes[3].axvline(t, color="tab:orange", alpha=0.6, linewidth=1.5)
    axes[3].set_ylabel("displacement / bbox diagonal")
    axes[3].set_title("displacement per frame" + (" (orange: did not converge)" if not_converged else ""))
    axes[3].legend(loc="upper right")
    for side, color, text in (("in", _IN, "input"), ("out", _OUT, "cleaned")):
        segments = series(f"energy_{side}")[:-1]
        # A running sum over unmeasured segments would understate the length: not drawn.
        if np.isfinite(segments).all():
            axes[4].plot(times[1:], np.cumsum(segments), color=color, label=text)
        else:
            _not_measured(axes[4], mesh)
    axes[4].set_ylabel("E(x_i, x_i+1) summed")
    lengths = [mesh["summary"][f"curve_length_{side}"] for side in ("in", "out")]
    axes[4].set_title(
        "curve length (4): input "
        + ", cleaned ".join("n/a" if v is None else f"{v:.4g}" for v in lengths)
        + " (E(x_i, x_i+1) accumulated)"
    )
    axes[4].set_xlabel("time code")
    if axes[4].lines:
        axes[4].legend(loc="upper left")
    return _png(figure)


def _not_measured(axis, mesh: dict) -> None:
    axis.text(
        0.5,
        0.5,
        f"not measured on every frame (--qa-level {mesh['summary']['qa']})",
        transform=axis.transAxes,
        ha="center",
        va="center",
        color="gray",
    )


def heatmap_png(values: np.ndarray, times: np.ndarray, *, title: str, label: str) -> bytes:
    """Preview of a heat map ``(T, n)`` (rows frames, columns vertices) with a colour bar, as PNG bytes.

    Raises
    ------
    MissingExtraError
        When matplotlib is not installed.
    """
    plt = _pyplot()
    times = np.asarray(times, dtype=np.float64)
    figure, axis = plt.subplots(figsize=(9, 4), constrained_layout=True)
    image = axis.imshow(
        np.asarray(values, dtype=np.float32),
        aspect="auto",
        interpolation="nearest",
        cmap="inferno",
        extent=(-0.5, values.shape[1] - 0.5, times[-1] + 0.5, times[0] - 0.5),
    )
    figure.colorbar(image, ax=axis, label=label)
    axis.set_xlabel("vertex (order of the mesh's points)")
    axis.set_ylabel("time code")
    axis.set_title(title)
    return _png(figure)


def write_png(path, data: bytes) -> Path:
    """Write PNG bytes atomically; return the path."""
    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return path


def write_qa_plots(report: dict, directory, *, stem: str) -> list[Path]:
    """Write the QA figure (:func:`qa_figure_png`) of every mesh of ``report`` as a PNG.

    Parameters
    ----------
    report : dict
        A report of :func:`mocapclean.report.json.build_report`.
    directory : str or os.PathLike
        Existing directory for the PNGs.
    stem : str
        File name prefix; files are ``{stem}.qa.png`` (one mesh) or ``{stem}.qa.{k}.png``.

    Returns
    -------
    list of pathlib.Path
        The files written.

    Raises
    ------
    MissingExtraError
        When matplotlib is not installed.
    """
    meshes = report["meshes"]
    directory = Path(directory)
    return [
        write_png(directory / (f"{stem}.qa.png" if len(meshes) == 1 else f"{stem}.qa.{k}.png"), qa_figure_png(mesh))
        for k, mesh in enumerate(meshes)
    ]
