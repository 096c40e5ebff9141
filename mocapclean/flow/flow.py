r"""The smoothing flow of curves in shape space, with the restoring force.

Every step replaces each frame by an elastic weighted average of itself and its neighbours
(Brandt et al. 2016, eq. (2)),

.. math::

    x_i^{k+1} = A(\tfrac{\tau}{2}, x_{i-1}^k,\; 1 - \tau, x_i^k,\; \tfrac{\tau}{2}, x_{i+1}^k),

or, with the restoring force of section 7 and a per-frame strength :math:`\rho_i \in [0, 1]`,

.. math::

    y_i^{k+1} = A((1-\rho_i)\tfrac{\tau}{2}, y_{i-1}^k,\; (1-\rho_i)(1-\tau), y_i^k,\;
                  (1-\rho_i)\tfrac{\tau}{2}, y_{i+1}^k,\; \rho_i, x_i).

With ``weights='length'`` the neighbour weights are :math:`\tau l_i / (l_{i-1} + l_i)` for
:math:`x_{i-1}` and :math:`\tau l_{i-1} / (l_{i-1} + l_i)` for :math:`x_{i+1}`, :math:`l_i =
\sqrt{E(x_i, x_{i+1})}` (section 4) read as the curve's local speed over :data:`SPEED_SEGMENTS`
segments (:func:`local_speeds`; on a capture one segment's length is mostly noise, and weights that
follow it make the flow add jitter). They keep the proportions of the energy between frames instead
of equalizing them. (Paired the other way round, as a literal reading of section 4 suggests, they
would re-time an unevenly spaced straight curve even faster than uniform weights.) Open curves keep
their end frames fixed (or, with ``free_ends``, average them with their one neighbour); closed
curves read indices modulo the number of frames. For small enough :math:`\tau` every step decreases
the geodesic energy (4) (Lemma 2), and the limits are discrete geodesics.

All averages of a step are independent (each uses the previous iterate), so a solver
(:mod:`mocapclean.reduce.problem`) solves them together.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse

from mocapclean.energy import ElasticTargets, MeshTopology, combine_targets, features_energy, rest_targets
from mocapclean.reduce.problem import AveragingSolver, SymmetricTerms

__all__ = ["FlowResult", "smoothing_flow", "flow_weights", "fused_weights", "local_speeds"]

#: Segments over which the length weights average the segment lengths.
SPEED_SEGMENTS = 5


@dataclass(frozen=True)
class FlowResult:
    """Result of :func:`smoothing_flow`.

    Attributes
    ----------
    points : (T, n, 3) float64 array
        The flowed curve at full resolution.
    states : array
        The solver's final states.
    converged : (T,) bool array
        Whether every averaging problem of the frame converged in every step (fixed ends: True).
    rescued : (T,) bool array
        Whether the fallback solver solved an averaging problem of the frame that the solver left.
    history : dict of str to array
        Per solve (a step, or ``fused`` steps): ``geodesic_energy`` (energy (4) on the solver's
        evaluation mesh in its unit, before each solve and after the last, ``solves + 1`` values)
        and ``iterations`` (``(solves, T)`` solver iterations per frame, the fallback's included).
    """

    points: np.ndarray
    states: np.ndarray
    converged: np.ndarray
    rescued: np.ndarray
    history: dict = field(default_factory=dict)


def flow_weights(
    segment_lengths: np.ndarray | None,
    n_frames: int,
    *,
    tau: float,
    restore: np.ndarray,
    closed: bool,
    free_ends: bool,
    length_weights: bool,
):
    """Weights of one step's averages: previous, self, next, original; and the frames updated.

    Parameters
    ----------
    segment_lengths : (T-1,) or (T,) float64 array or None
        ``l_i``, as :func:`smoothing_flow` takes them the :func:`local_speeds` of
        ``sqrt(E(x_i, x_{i+1}))`` (needed for ``length_weights``; ``(T,)`` when closed).
    n_frames : int
    tau : float
    restore : (T,) float64 array
    closed, free_ends, length_weights : bool

    Returns
    -------
    neighbours : (B, 3) int64 array
        Frame indices ``(i - 1, i, i + 1)`` of each updated frame ``i`` (ends of a free open curve
        use themselves in place of the missing neighbour, with weight zero).
    weights : (B, 4) float64 array
        Weights of ``(previous, self, next, original)``.
    frames : (B,) int64 array
        Frames updated by the step: not the fixed ends of an open curve, nor frames pinned by a
        restoring force of 1 (whose average is exactly their original).
    """
    T = n_frames
    frames = np.arange(T) if closed or free_ends else np.arange(1, T - 1)
    frames = frames[restore[frames] < 1.0]
    prev = (frames - 1) % T
    nxt = (frames + 1) % T
    if length_weights:
        lengths = np.asarray(segment_lengths, dtype=np.float64)
        if not closed:
            # Missing segments of the ends of an open curve have zero length.
            lengths = np.concatenate([lengths, [0.0]])
        before = lengths[prev]
        after = lengths[frames]
        total = before + after
        even = total <= 0
        # Each neighbour is weighted by the length of the segment on the *other* side, so that (as
        # for points on a line) an unevenly timed curve is not re-timed: the section 4 weights
        # tau l_{i-1} / (l_{i-1} + l_i) and tau l_i / (l_{i-1} + l_i), paired to keep proportions.
        w_prev = np.where(even, 0.5, after / np.where(even, 1.0, total))
        w_next = 1.0 - w_prev
    else:
        w_prev = np.full(frames.size, 0.5)
        w_next = np.full(frames.size, 0.5)
    if not closed:
        first, last = frames == 0, frames == T - 1
        # A free end has a single neighbour: it takes the whole neighbour weight tau/2.
        w_prev = np.where(first, 0.0, np.where(last, 0.5, w_prev))
        w_next = np.where(last, 0.0, np.where(first, 0.5, w_next))
        prev = np.where(first, frames, prev)
        nxt = np.where(last, frames, nxt)
    w_self = 1.0 - tau * (w_prev + w_next)
    keep = 1.0 - restore[frames]
    weights = np.stack([keep * tau * w_prev, keep * w_self, keep * tau * w_next, restore[frames]], axis=1)
    return np.stack([prev, frames, nxt], axis=1), weights, frames


def fused_weights(
    neighbours: np.ndarray, weights: np.ndarray, frames: np.ndarray, n_frames: int, *, fused: int, closed: bool
):
    """Weights of ``fused`` consecutive steps of :func:`flow_weights` composed into one average per frame.

    A step is linear in the weights: ``y <- A y + R x`` with ``A`` the ``(T, T)`` matrix of the
    current frames' weights (identity rows for the frames not updated) and ``R`` the diagonal of the
    restoring forces on the original frames ``x``. Its ``fused``-th power ``y <- A^m y + (sum_j A^j R) x``
    is the composed step; row ``i`` reaches the frames ``i - m .. i + m``, which are the examples of
    frame ``i``'s one elastic average.

    Parameters
    ----------
    neighbours, weights, frames
        One step's :func:`flow_weights`: ``(B, 3)`` int64, ``(B, 4)`` float64, ``(B,)`` int64.
    n_frames : int
    fused : int
        Steps composed (>= 1).
    closed : bool

    Returns
    -------
    examples : (B, K) int64 array
        Frames each updated frame averages (``K = 2 fused + 1``, fewer on a short closed curve).
    current, original : (B, K) float64 arrays
        Weights of the current and of the original ``examples`` (non-negative for ``tau <= 0.5``;
        together they sum to one).
    """
    T = n_frames
    kept = np.setdiff1d(np.arange(T), frames)
    step = scipy.sparse.csr_matrix(
        (
            np.concatenate([weights[:, :3].ravel(), np.ones(kept.size)]),
            (np.concatenate([np.repeat(frames, 3), kept]), np.concatenate([neighbours.ravel(), kept])),
        ),
        shape=(T, T),
    )
    restoring = scipy.sparse.csr_matrix((weights[:, 3], (frames, frames)), shape=(T, T))
    power, sources = step, restoring
    for _ in range(fused - 1):
        power, sources = step @ power, step @ sources + restoring
    if closed and 2 * fused + 1 > T:
        examples = np.broadcast_to(np.arange(T), (frames.size, T))
        inside = np.ones(examples.shape, dtype=bool)
    else:
        examples = frames[:, None] + np.arange(-fused, fused + 1)
        inside = (examples >= 0) & (examples < T)
        examples = examples % T if closed else np.where(inside, examples, frames[:, None])
        inside |= closed
    rows = np.broadcast_to(frames[:, None], examples.shape)

    def entries(matrix):
        if examples.size == 0:  # every frame held: no problem to weigh
            return np.zeros(examples.shape)
        picked = np.asarray(matrix.tocsr()[rows.ravel(), examples.ravel()]).reshape(examples.shape)
        return np.where(inside, picked, 0.0)

    return examples, entries(power), entries(sources)


def local_speeds(lengths: np.ndarray, *, closed: bool) -> np.ndarray:
    """Segment lengths ``(S,)`` read as a speed over :data:`SPEED_SEGMENTS` consecutive segments ``(S,)``.

    Each segment's value is the least-squares line through the lengths of the segments nearest
    it, at that segment: the centred mean where it has two neighbours on each side; an open curve's
    end segments take the line through the first or last segments, so a steady change of speed
    stays as it is up to the ends. Closed curves wrap. Never negative.
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    n = lengths.size
    width = min(SPEED_SEGMENTS, n)
    offsets = np.arange(width)
    if closed:
        return lengths[(np.arange(n)[:, None] + offsets - width // 2) % n].mean(axis=1)
    start = np.clip(np.arange(n) - width // 2, 0, n - width)
    x = start[:, None] + offsets  # (S, width) segments of each fit
    y = lengths[x]
    centre = x.mean(axis=1)
    dx = x - centre[:, None]
    slope = np.einsum("ij,ij->i", dx, y) / np.maximum(np.einsum("ij,ij->i", dx, dx), 1.0)
    return np.maximum(y.mean(axis=1) + slope * (np.arange(n) - centre), 0.0)


def _validate(points, tau, restore, steps, averaging, weights, fused):
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (T, n, 3), got {points.shape}")
    if points.shape[0] < 3:
        raise ValueError(f"the flow needs at least 3 frames, got {points.shape[0]}")
    if not np.isfinite(points).all():
        raise ValueError("points contain NaN or infinite values")
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must lie in (0, 1], got {tau}")
    restore = np.broadcast_to(np.asarray(restore, dtype=np.float64), (points.shape[0],)).copy()
    if np.any((restore < 0) | (restore > 1)):
        raise ValueError("restore (rho) must lie in [0, 1] for every frame")
    if steps < 0:
        raise ValueError(f"steps must be non-negative, got {steps}")
    if fused < 1:
        raise ValueError(f"fused must be at least 1, got {fused}")
    if averaging not in ("asymmetric", "symmetric"):
        raise ValueError(f"averaging must be 'asymmetric' or 'symmetric', not {averaging!r}")
    if weights not in ("uniform", "length"):
        raise ValueError(f"weights must be 'uniform' or 'length', not {weights!r}")
    return points, restore


def smoothing_flow(
    points: np.ndarray,
    *,
    topology: MeshTopology,
    steps: int,
    solver: AveragingSolver | None = None,
    tau: float = 0.5,
    restore: float | np.ndarray = 0.0,
    averaging: str = "asymmetric",
    weights: str = "uniform",
    closed: bool = False,
    free_ends: bool = False,
    fused: int = 1,
    fallback: Callable[[], AveragingSolver | None] | None = None,
    callback: Callable[[int, np.ndarray], None] | None = None,
) -> FlowResult:
    """Run ``steps`` steps of the (restoring-force) smoothing flow on a curve of shapes.

    Parameters
    ----------
    points : (T, n, 3) float64 array
        The curve (a mesh animation); also the original frames of the restoring force.
    topology : MeshTopology
        Connectivity of the mesh.
    steps : int
    solver : AveragingSolver, optional
        Solver of the averaging problems; default the full-order
        :class:`~mocapclean.flow.averaging.FullOrderSolver`.
    tau : float in (0, 1]
        Step size of (2).
    restore : float or (T,) float64 array in [0, 1]
        Strength rho of the restoring force, per frame (1 pins a frame to its original).
    averaging : {'asymmetric', 'symmetric'}
        Elastic averaging (10) or (1).
    weights : {'uniform', 'length'}
        Neighbour weights of (2), or the length-preserving weights of section 4.
    closed : bool
        Closed curve (indices modulo T).
    free_ends : bool
        For open curves: update the end frames too (averaged with their one neighbour).
    fused : int
        Steps fused into one elastic average per frame, whose examples and weights are those of
        the ``fused`` steps composed linearly (:func:`fused_weights`): ``steps`` steps take
        ``ceil(steps / fused)`` solves, the last fusing what is left.
    fallback : callable, optional
        Makes a more exact solver of the same states (the same basis on more elements), or None;
        called once, at the first averaging problem ``solver`` leaves unconverged. Each such
        problem is solved again by it, in its step, from the same start.
    callback : callable, optional
        Called as ``callback(solve, states)`` after every solve (progress reporting).

    Returns
    -------
    FlowResult
    """
    points, restore = _validate(points, tau, restore, steps, averaging, weights, fused)
    if solver is None:
        from mocapclean.flow.averaging import FullOrderSolver

        solver = FullOrderSolver(topology)
    T = points.shape[0]
    elements, material = solver.elements, solver.material
    states = solver.encode(points)
    problems = _Averages.of(solver, states)
    # Set up at the first problem left (a more exact solver costs more to set up than most flows
    # need it), from the original states (``states`` is rebound every step).
    initial = states
    again = None if fallback is None else functools.cache(lambda: _Averages.of(fallback(), initial, like=solver))
    converged = np.ones(T, dtype=bool)
    rescued = np.zeros(T, dtype=bool)
    energies, iterations = [], []

    solves = -(-steps // fused)
    for solve in range(solves + 1):
        positions = solver.positions(states)
        current = rest_targets(positions, elements, material)
        following = np.roll(np.arange(T), -1) if closed else np.arange(1, T)
        segments = features_energy(current.take(np.arange(following.size)), current.take(following))
        backwards = features_energy(current.take(following), current.take(np.arange(following.size)))
        energies.append(float(segments.sum() + backwards.sum()))
        if solve == solves:
            break
        neighbours, w, frames = flow_weights(
            local_speeds(np.sqrt(np.maximum(segments, 0.0)), closed=closed) if weights == "length" else None,
            T,
            tau=tau,
            restore=restore,
            closed=closed,
            free_ends=free_ends,
            length_weights=weights == "length",
        )
        its = np.zeros(T, dtype=np.int64)
        if frames.size == 0:  # every frame held: nothing to solve, nothing moves
            iterations.append(its)
            if callback is not None:
                callback(solve, states)
            continue
        examples, w_current, w_original = fused_weights(
            neighbours, w, frames, T, fused=min(fused, steps - solve * fused), closed=closed
        )
        result = problems.solve(
            states, frames, examples, w_current, w_original, averaging, positions=positions, current=current
        )
        ok, solved, spent = result.converged.copy(), result.states, result.iterations.copy()
        exact = None if again is None or ok.all() else again()
        if exact is not None:
            left = np.flatnonzero(~ok)
            second = exact.solve(states, frames[left], examples[left], w_current[left], w_original[left], averaging)
            solved = solved.copy()
            solved[left], ok[left] = second.states, second.converged
            spent[left] += second.iterations
            rescued[frames[left[second.converged]]] = True
        states = states.copy()
        states[frames] = solved
        converged[frames] &= ok
        its[frames] = spent
        iterations.append(its)
        if callback is not None:
            callback(solve, states)

    history = {
        "geodesic_energy": np.asarray(energies),
        "iterations": np.asarray(iterations, dtype=np.int64).reshape(solves, T),
    }
    return FlowResult(solver.decode(states), states, converged, rescued, history)


@dataclass(frozen=True, eq=False)
class _Averages:
    """A solver's averaging problems of one flow: its targets and positions of the original frames."""

    solver: AveragingSolver
    original: ElasticTargets
    original_positions: np.ndarray

    @classmethod
    def of(cls, solver: AveragingSolver | None, states: np.ndarray, *, like: AveragingSolver | None = None):
        """Those of ``solver`` for the original ``states``, or None for no solver.

        ``like``: a solver whose states ``solver`` must share.
        """
        if solver is None:
            return None
        if like is not None and solver.dim != like.dim:
            raise ValueError(f"a fallback solver of {solver.dim} coordinates for a solver of {like.dim}")
        positions = solver.positions(states)
        return cls(solver, rest_targets(positions, solver.elements, solver.material), positions)

    def solve(
        self,
        states,
        frames,
        examples,
        current_weights,
        original_weights,
        averaging: str,
        *,
        positions=None,
        current=None,
    ):
        """The averages of ``frames`` from ``states``, of the current and original ``examples`` (:func:`fused_weights`).

        ``positions`` and ``current`` are the solver's positions and targets of ``states`` where known.
        """
        solver = self.solver
        positions = solver.positions(states) if positions is None else positions
        current = rest_targets(positions, solver.elements, solver.material) if current is None else current
        w = np.concatenate([current_weights, original_weights], axis=1)
        # Examples no problem weighs (the originals without a restoring force) cost nothing.
        used = np.flatnonzero(w.any(axis=0))
        K = examples.shape[1]
        on_current, on_original = used[used < K], used[used >= K] - K
        stacked = ElasticTargets.concatenate(
            [current.take(examples[:, on_current]), self.original.take(examples[:, on_original])], axis=1
        )
        symmetric = None
        if averaging == "symmetric":
            shapes = np.concatenate(
                [positions[examples[:, on_current]], self.original_positions[examples[:, on_original]]], axis=1
            )
            symmetric = SymmetricTerms(shapes, w[:, used])
        return solver.minimize(combine_targets(stacked, w[:, used]), states[frames], frames=frames, symmetric=symmetric)
