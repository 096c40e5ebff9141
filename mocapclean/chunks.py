"""Cleaning part of a shot: frame ranges with context (handles), seamless ends, and chunk plans.

Arrays in, arrays out; no file is touched here. A range ``A..B`` of a capture is cleaned by
flowing the frames ``A - before .. B + after`` (the *read* range, its handles clipped to what
may be read) and keeping ``A..B``. Two rules make a range's result fit its surroundings:

- **Handles.** The flow of a read range treats its ends as ends of a capture; their influence
  decays over :func:`reach` frames, so ``reach`` handle frames on a side make the kept frames
  match the cleaning of the whole capture there (to ``WINDOW_TOLERANCE``, as the windows of
  :mod:`mocapclean.flow.windows`). Chunks of a shot cleaned this way assemble without seams.
- **Blend into the source.** Where a read range ends inside the capture, the composed stage
  plays the source on the other side; the cleaned frames are cross-faded into the source over
  the last ``reach`` frames of that end (:func:`blend_into_source`), so nothing jumps there.
  With ``reach`` handles the cross-fade lies in the handles, which are not kept.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mocapclean.clean import FRAME_LISTS, SAMPLED_STRIDE, WINDOW_TOLERANCE, CleanResult, FrameMetrics, curve_metrics
from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology
from mocapclean.flow import rigid, windows
from mocapclean.flow.denoise import RIGID_CANDIDATES

#: The per-frame arrays of :class:`~mocapclean.clean.FrameMetrics`, in its field order.
_FRAME_METRICS = tuple(f.name for f in dataclasses.fields(FrameMetrics))

__all__ = ["ReadRange", "blend_into_source", "blend_weights", "crop", "plan_chunks", "reach", "read_range"]


def reach(config: CleanConfig) -> int:
    """Frames over which the ends of a cleaned range influence its result.

    The larger of the flow's :func:`~mocapclean.flow.windows.influence_radius` (at the windows'
    tolerance, so the margin of a window) and the half-width of the rigid trajectory's
    smoothing kernel (``rigid='smooth'``).

    Parameters
    ----------
    config : CleanConfig

    Returns
    -------
    int
        >= 1.
    """
    # Strengths chosen from the data may reach as far as the widest choice.
    restore = 0.0 if config.restore == "auto" else config.restore
    strength = max(RIGID_CANDIDATES) if config.rigid_strength == "auto" else config.rigid_strength
    flow = windows.influence_radius(steps=config.steps, tau=config.tau, restore=restore, tol=WINDOW_TOLERANCE)
    smoothing = math.ceil(rigid._TRUNCATE * strength) if config.rigid == "smooth" else 0
    return max(flow, smoothing)


@dataclasses.dataclass(frozen=True)
class ReadRange:
    """Which samples of a capture a range reads and keeps (indices into its sample times).

    Attributes
    ----------
    read : tuple of int
        Half-open range of samples flowed.
    keep : tuple of int
        Half-open range of samples kept (inside ``read``).
    blend_start, blend_end : bool
        Whether the read range's first (last) sample lies inside the capture, so that the result
        is cross-faded into the source there.
    """

    read: tuple[int, int]
    keep: tuple[int, int]
    blend_start: bool
    blend_end: bool


def read_range(
    n_samples: int, keep: tuple[int, int], handles: tuple[int, int], *, limit: tuple[int, int] | None = None
) -> ReadRange:
    """The read range of samples ``keep`` with ``handles`` (before, after), clipped to ``limit``.

    Parameters
    ----------
    n_samples : int
        Samples of the capture.
    keep : tuple of int
        Half-open range of kept samples, non-empty.
    handles : tuple of int
        Extra samples read before and after (>= 0).
    limit : tuple of int, optional
        Half-open range the read range may not leave (the shot's range); default the capture.

    Returns
    -------
    ReadRange
    """
    lo, hi = limit if limit is not None else (0, n_samples)
    if not 0 <= lo <= keep[0] < keep[1] <= hi <= n_samples or min(handles) < 0:
        raise ValueError(
            f"need 0 <= {lo} <= {keep[0]} < {keep[1]} <= {hi} <= {n_samples} and handles >= 0, got {handles}"
        )
    start, stop = max(lo, keep[0] - handles[0]), min(hi, keep[1] + handles[1])
    return ReadRange((start, stop), tuple(keep), start > 0, stop < n_samples)


def blend_weights(n_frames: int, width: int, *, at_start: bool, at_end: bool) -> np.ndarray:
    """Weight of the cleaned frames against the source: 0 at a blended end, rising to 1 over ``width`` frames.

    A raised cosine of the distance to the end (``d`` frames away: ``0.5 - 0.5 cos(pi d / width)``),
    so the seam frame is the source's and the velocity has no corner.

    Returns
    -------
    (n_frames,) float64
    """
    frames = np.arange(n_frames, dtype=np.float64)
    distance = np.full(n_frames, np.inf)
    if at_start:
        distance = np.minimum(distance, frames)
    if at_end:
        distance = np.minimum(distance, n_frames - 1 - frames)
    u = np.clip(distance / max(int(width), 1), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * u)


def blend_into_source(result: CleanResult, read, topology: MeshTopology, weights: np.ndarray) -> CleanResult:
    """``source + weights * (result - source)`` per frame, with the output metrics of the changed frames redone.

    Parameters
    ----------
    result : CleanResult
        Of ``T`` frames.
    read : callable
        ``read(start, stop)`` returns the input frames ``start .. stop - 1`` (as for
        :func:`mocapclean.clean.clean_frames`); only frames with a weight below 1 are read.
    topology : MeshTopology
    weights : (T,) float array
        From :func:`blend_weights`.

    Returns
    -------
    CleanResult
    """
    changed = np.flatnonzero(weights < 1.0)
    if changed.size == 0:
        return result
    T = len(weights)
    points = result.points.copy()
    rms, peak = result.displacement_rms.copy(), result.displacement_max.copy()
    for a, b in _runs(changed):
        source = np.asarray(read(a, b), dtype=np.float64)
        w = weights[a:b, None, None]
        points[a:b] = (source + w * (result.points[a:b] - source)).astype(points.dtype)
        delta = np.linalg.norm(points[a:b] - source, axis=2)
        rms[a:b], peak[a:b] = np.sqrt(np.mean(delta**2, axis=1)), delta.max(axis=1)
    out = [getattr(result.metrics_out, name).copy() for name in _FRAME_METRICS]
    if result.qa != "none":
        stride = SAMPLED_STRIDE if result.qa == "sampled" else 1
        # Segments and gradients touching a changed frame: the frame and its two neighbours.
        touched = np.unique(np.clip(np.concatenate([changed - 1, changed, changed + 1]), 0, T - 1))
        for a, b in _runs(touched):
            lo, hi = max(a - 1, 0), min(b + 1, T)
            metrics = curve_metrics(
                points[lo:hi], topology, first=a, stop=b, n_frames=T, regions=result.regions, stride=stride
            )
            for array, name in zip(out, _FRAME_METRICS):
                array[a:b] = getattr(metrics, name)
    return dataclasses.replace(
        result, points=points, displacement_rms=rms, displacement_max=peak, metrics_out=FrameMetrics(*out)
    )


def _runs(indices: np.ndarray) -> list[tuple[int, int]]:
    """Sorted indices as half-open ranges of consecutive ones."""
    runs = np.split(indices, np.flatnonzero(np.diff(indices) > 1) + 1)
    return [(int(run[0]), int(run[-1]) + 1) for run in runs]


def crop(result: CleanResult, start: int, stop: int) -> CleanResult:
    """The frames ``start .. stop - 1`` of a result.

    Its per-frame arrays are sliced and its frame lists renumbered; the model and the bounding box
    are kept.
    """
    part = slice(start, stop)

    def metrics(m: FrameMetrics) -> FrameMetrics:
        return FrameMetrics(*(getattr(m, name)[part] for name in _FRAME_METRICS))

    lists = {name: [k - start for k in result.choices.get(name, []) if start <= k < stop] for name in FRAME_LISTS}
    return dataclasses.replace(
        result,
        points=result.points[part],
        converged=result.converged[part],
        metrics_in=metrics(result.metrics_in),
        metrics_out=metrics(result.metrics_out),
        displacement_rms=result.displacement_rms[part],
        displacement_max=result.displacement_max[part],
        frame_diagonals=result.frame_diagonals[part],
        choices={**result.choices, **lists},
    )


def plan_chunks(n_samples: int, chunk: int, *, limit: tuple[int, int] | None = None) -> list[tuple[int, int]]:
    """Cut samples ``limit`` (default all) into the fewest consecutive half-open chunks of at most ``chunk`` samples.

    The chunks have equal sizes within one sample (their handles give the flow the context that
    short ones lack).

    Returns
    -------
    list of tuple of int
    """
    lo, hi = limit if limit is not None else (0, n_samples)
    if chunk < 3 or not 0 <= lo < hi <= n_samples:
        raise ValueError(f"need chunk >= 3 and 0 <= {lo} < {hi} <= {n_samples}")
    count = -(-(hi - lo) // chunk)
    edges = np.linspace(lo, hi, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
