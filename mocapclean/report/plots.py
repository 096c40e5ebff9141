"""QA plots of a clean report: gradient norm per frame in and out (the paper's Figure 7), and energy.

matplotlib is imported only when a plot is drawn (the ``plot`` extra); the report module and the
CLI do not need it. PNGs are written through :func:`mocapclean.io.atomic_output`.
"""

from __future__ import annotations

from pathlib import Path

from mocapclean.errors import MissingExtraError
from mocapclean.io.atomic import atomic_output

__all__ = ["write_qa_plots"]


def write_qa_plots(report: dict, directory, *, stem: str) -> list[Path]:
    """Write one PNG per mesh of ``report``: gradient norm and segment energy per frame, in and out.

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
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise MissingExtraError("QA plots", "plot", "matplotlib") from None
    directory = Path(directory)
    meshes = report["meshes"]
    written = []
    for k, mesh in enumerate(meshes):
        frames = mesh["frames"]
        times = [f["time"] for f in frames]

        def series(name):
            return [float("nan") if f[name] is None else f[name] for f in frames]

        figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, constrained_layout=True)
        top.semilogy(times, series("gradient_norm_in"), color="tab:red", label="input")
        top.semilogy(times, series("gradient_norm_out"), color="tab:blue", label="cleaned")
        top.set_ylabel("|gradient of (4)| (eq. 3)")
        top.set_title(f"{mesh['prim']}: gradient norm per frame")
        top.legend()
        bottom.semilogy(times, series("energy_in"), color="tab:red", label="input")
        bottom.semilogy(times, series("energy_out"), color="tab:blue", label="cleaned")
        bottom.set_ylabel("E(x_i, x_i+1)")
        bottom.set_xlabel("time code")
        bottom.set_title("deformation energy per frame")
        bottom.legend()
        path = directory / (f"{stem}.qa.png" if len(meshes) == 1 else f"{stem}.qa.{k}.png")
        with atomic_output(path) as tmp:
            figure.savefig(tmp, dpi=100)
        plt.close(figure)
        written.append(path)
    return written
