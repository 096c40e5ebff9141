"""Processing a long capture in overlapping windows of frames, and stitching the results.

A capture of ``n_frames`` frames is cut into windows of at most ``window`` frames, consecutive
windows sharing ``overlap`` frames, so that memory is bounded by the window, not the capture.
Each window is read, cleaned and written on its own; the stitched result should equal the
result of cleaning the whole sequence at once.

The border rule
---------------
A window's first and last frames are not ends of the capture (except where they coincide with
them). The flow runs each window as an *open curve with fixed ends*: the window's first and
last frames are held at their **input** values for all steps, exactly as the paper fixes the
ends of an open curve (section 4), and every other frame of the window is updated. Where a
window border coincides with a capture end, that end is treated as in the whole-sequence run.

Holding an interior frame at its input is wrong (the whole-sequence flow would have moved it),
and the error diffuses inward with every step. The plan therefore discards, in each overlap,
the ``margin`` frames nearest each window's interior border (weight 0) and cross-fades the
windows over the rest of the overlap with a smooth (raised-cosine) ramp whose weights sum
to 1. The margin must cover the distance the border error travels during the flow; for the
linearised flow this is :func:`influence_radius`.

Streaming
---------
Windows are ordered; once windows ``0..k`` are done, the frames ``windows[k].emit`` are final
(no later window contributes to them) and can be written. The ``emit`` ranges partition the
capture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Window", "plan_windows", "stitch", "influence_radius"]


@dataclass(frozen=True, eq=False)
class Window:
    """One window of a plan; frame ranges are half-open ``(start, stop)`` capture frame indices.

    Attributes
    ----------
    index : int
        Position of the window in the plan.
    read : tuple of int
        Frames the window reads and flows.
    contribute : tuple of int
        Frames where the window's blend weight is positive (inside ``read``).
    emit : tuple of int
        Frames that are final once this window and all before it are done.
    weights : (read[1] - read[0],) float64
        Blend weight of each read frame; for every capture frame the weights of all windows
        sum to 1.
    """

    index: int
    read: tuple[int, int]
    contribute: tuple[int, int]
    emit: tuple[int, int]
    weights: np.ndarray

    @property
    def read_slice(self) -> slice:
        """``read`` as a slice into capture-frame arrays."""
        return slice(*self.read)


def plan_windows(n_frames, *, window, overlap, margin=None):
    """Cut ``n_frames`` frames into overlapping windows with blend weights.

    Windows start every ``window - overlap`` frames; the last one is shortened to end at the
    last frame (it still has more than ``overlap`` frames). A capture of at most ``window``
    frames is one window with weight 1 everywhere.

    Parameters
    ----------
    n_frames : int
        Number of frames of the capture (>= 1).
    window : int
        Maximum number of frames per window (>= 1).
    overlap : int
        Frames shared by consecutive windows, ``0 <= overlap < window``; when there is more
        than one window it must exceed ``2 * margin``.
    margin : int, optional
        Frames next to an interior window border that get weight 0 (>= 1, the border frame
        itself is always discarded). Default ``max(1, overlap // 4)``.

    Returns
    -------
    tuple of Window
    """
    n_frames, window, overlap = int(n_frames), int(window), int(overlap)
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    if window < 1 or not 0 <= overlap < window:
        raise ValueError(f"need window >= 1 and 0 <= overlap < window, got window={window}, overlap={overlap}")
    margin = max(1, overlap // 4) if margin is None else int(margin)
    if n_frames <= window:
        return (Window(0, (0, n_frames), (0, n_frames), (0, n_frames), np.ones(n_frames)),)
    if margin < 1 or overlap <= 2 * margin:
        raise ValueError(
            f"overlap must exceed 2 * margin with margin >= 1 to leave frames to cross-fade, "
            f"got overlap={overlap}, margin={margin}"
        )
    return _plan(n_frames, window, overlap, margin)


def _plan(n_frames, window, overlap, margin):
    hop = window - overlap
    n_windows = 1 + -(-(n_frames - window) // hop)
    starts = np.arange(n_windows) * hop
    stops = np.minimum(starts + window, n_frames)
    frames = np.arange(n_frames)
    # Distance of every frame to the nearest interior border of every window (capture ends are
    # not borders); frames outside a window get -1 so their ramp is 0.
    inf = np.iinfo(np.int64).max
    left = np.where(starts[:, None] > 0, frames[None, :] - starts[:, None], inf)
    right = np.where(stops[:, None] < n_frames, stops[:, None] - 1 - frames[None, :], inf)
    inside = (frames[None, :] >= starts[:, None]) & (frames[None, :] < stops[:, None])
    distance = np.where(inside, np.minimum(left, right), -1)
    # Ramp coordinate: two windows meeting in an overlap have distances summing to overlap - 1,
    # so their coordinates sum to 1 and the raised cosines below sum to 1 as well.
    u = np.clip((distance - margin + 0.5) / (overlap - 2 * margin), 0.0, 1.0)
    ramp = 0.5 - 0.5 * np.cos(np.pi * u)
    weights = ramp / ramp.sum(axis=0, keepdims=True)
    positive = weights > 0.0
    first = np.argmax(positive, axis=1)
    last = n_frames - np.argmax(positive[:, ::-1], axis=1)
    emit_stop = np.r_[first[1:], n_frames]
    emit_start = np.r_[0, emit_stop[:-1]]
    return tuple(
        Window(
            index=k,
            read=(int(starts[k]), int(stops[k])),
            contribute=(int(first[k]), int(last[k])),
            emit=(int(emit_start[k]), int(emit_stop[k])),
            weights=weights[k, starts[k] : stops[k]].copy(),
        )
        for k in range(n_windows)
    )


def stitch(windows, results, *, frames=None):
    """Blend per-window results into output frames.

    Parameters
    ----------
    windows : sequence of Window
        Windows of one plan (any subset that covers ``frames``).
    results : sequence of (len(read), ...) array_like
        Result of each window over its ``read`` frames, all with the same trailing shape.
    frames : tuple of int, optional
        Half-open range of capture frames to produce; default the union of the windows'
        ``contribute`` ranges. Every frame in it must get its full weight from ``windows``.

    Returns
    -------
    (frames[1] - frames[0], ...) float64
        The weighted sum of the window results.
    """
    windows = tuple(windows)
    results = [np.asarray(result, dtype=np.float64) for result in results]
    if not windows or len(windows) != len(results):
        raise ValueError(f"need one result per window, got {len(windows)} windows and {len(results)} results")
    for w, result in zip(windows, results):
        if result.shape[:1] != (w.read[1] - w.read[0],) or result.shape[1:] != results[0].shape[1:]:
            raise ValueError(
                f"window {w.index} reads {w.read[1] - w.read[0]} frames, its result has shape {result.shape}"
            )
    if frames is None:
        frames = (min(w.contribute[0] for w in windows), max(w.contribute[1] for w in windows))
    start, stop = int(frames[0]), int(frames[1])
    if not 0 <= start <= stop:
        raise ValueError(f"frames must be a range start <= stop of frame indices, got {frames}")
    out = np.zeros((stop - start, *results[0].shape[1:]))
    total = np.zeros(stop - start)
    trailing = (slice(None),) + (None,) * (results[0].ndim - 1)
    for w, result in zip(windows, results):
        lo, hi = max(start, w.read[0]), min(stop, w.read[1])
        if lo >= hi:
            continue
        weights = w.weights[lo - w.read[0] : hi - w.read[0]]
        out[lo - start : hi - start] += weights[trailing] * result[lo - w.read[0] : hi - w.read[0]]
        total[lo - start : hi - start] += weights
    missing = np.flatnonzero(np.abs(total - 1.0) > 1e-9)
    if missing.size:
        raise ValueError(f"frames {start + missing[0]}.. are not fully covered by the given windows")
    return out


def influence_radius(*, steps, tau, restore, tol=1e-3):
    """How far (in frames) a window border held at its input disturbs the linearised flow.

    The flow step ``x <- (1 - rho) (tau/2 x[i-1] + (1 - tau) x[i] + tau/2 x[i+1]) + rho x0``
    is run on a unit discrepancy held at a border frame; the radius is the distance beyond
    which the discrepancy stays below ``tol`` after ``steps`` steps. Taking ``margin`` at
    least this radius makes a windowed run match the whole-sequence run to ``tol`` times
    the border discrepancy (the displacement the flow applies there) for this linear model.

    Parameters
    ----------
    steps : int
        Number of flow steps (>= 0).
    tau : float
        Step size in (0, 1].
    restore : float
        Restoring force rho in [0, 1].
    tol : float, optional
        Relative tolerance in (0, 1).

    Returns
    -------
    int
        Radius in frames, >= 1.
    """
    steps, tau, restore, tol = int(steps), float(tau), float(restore), float(tol)
    if steps < 0 or not 0.0 < tau <= 1.0 or not 0.0 <= restore <= 1.0 or not 0.0 < tol < 1.0:
        raise ValueError(
            f"need steps >= 0, 0 < tau <= 1, 0 <= restore <= 1, 0 < tol < 1; got {steps}, {tau}, {restore}, {tol}"
        )
    # The discrepancy moves at most one frame per step, so steps + 2 frames hold all of it.
    error = np.zeros(steps + 2)
    error[0] = 1.0
    for _ in range(steps):
        error[1:-1] = (1.0 - restore) * (0.5 * tau * (error[:-2] + error[2:]) + (1.0 - tau) * error[1:-1])
    return int(max(1, np.flatnonzero(error >= tol).max() + 1))
