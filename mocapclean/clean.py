"""Cleaning a mesh animation: rigid channel, windowed restoring-force flow, stitching and QA.

Arrays in, arrays out; no file is touched here (the CLI hands in a reader of frame ranges).
A capture of ``T`` frames is cleaned in two passes over its frames, window by window, so memory is
bounded by the window (plus the output buffer, which the writer needs whole):

1. **Rigid pass.** Every frame is split into its mass-weighted best-fit rigid transform onto one
   reference shape (the first frame, or an asset file's reference shape) and the registered shape
   (:mod:`mocapclean.flow.rigid`). The whole rigid trajectory (``T x 12`` numbers) is smoothed at
   once with ``rigid_strength`` (``rigid='smooth'``) or kept (``rigid='keep'``); frames held
   exactly by a restoring force of 1 keep their rigid placement too. The reduced model (a PCA
   subspace of the registered shapes and a ghost mesh, :mod:`mocapclean.reduce`) is built once
   from an even sample of the frames, or read from the asset file of ``mocapclean prepare``, so
   all windows share it.
2. **Flow pass.** Each window's registered shapes run through the restoring-force flow
   (:func:`mocapclean.flow.flow.smoothing_flow`), are recombined with the rigid trajectory and
   cross-faded into the output (:mod:`mocapclean.flow.windows`). A frame whose averaging problem did
   not converge in a window that contributes to it keeps its input value.

The capture's first and last frames are *free* (averaged with their one neighbour, so they are
denoised like the others) when their restoring force is positive, and fixed at their input
otherwise (a free flow with free ends would contract the curve). Window borders inside the capture
are held at the input (the border rule of :mod:`mocapclean.flow.windows`) and their margins are
discarded: the margin is the :func:`~mocapclean.flow.windows.influence_radius` of the flow.

Per-frame QA metrics are computed at full resolution, batched by window: the segment energy
``E(x_i, x_i+1)``, the norm of the left-hand side of eq. (3) (the paper's Figure 7), the
displacement of the output from the input, and the convergence flag.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mocapclean.config import CleanConfig
from mocapclean.energy import MeshTopology, shells_energy
from mocapclean.energy.geometry import vertex_masses
from mocapclean.errors import InputError
from mocapclean.flow import curve, rigid, windows
from mocapclean.flow.flow import smoothing_flow
from mocapclean.parallel import die_with_parent

__all__ = [
    "SOLVERS",
    "CleanModel",
    "CleanResult",
    "FrameMetrics",
    "build_model",
    "clean_curve",
    "clean_frames",
    "curve_metrics",
    "jitter",
    "restore_per_frame",
]

#: ``--solver`` choices: the reduced-order solver of section 6 (default) or full order.
SOLVERS = ("reduced", "full")
#: Frames of the capture sampled (evenly) to build the shared PCA subspace: enough for the
#: principal motions of a shot while bounding the Gram matrix and the sample's memory.
SUBSPACE_SAMPLES = 256
#: Border discrepancy the discarded window margins must absorb (relative, linearised flow): keeps
#: windowed results within far less than 1e-3 of the diagonal of the whole-sequence result.
WINDOW_TOLERANCE = 1e-4
#: Registered shapes within this fraction of the diagonal of the first one (or the float32 rounding
#: of the coordinates) do not deform: the flow is skipped.
STATIC_TOLERANCE = 1e-7


@dataclass(frozen=True, eq=False)
class CleanModel:
    """What every window of one mesh shares: rigid reference, masses and the reduced model.

    Attributes
    ----------
    topology : MeshTopology
        The fine mesh.
    masses : (n,) float64
        Lumped vertex masses of the reference (weights of the rigid split).
    reference : (n, 3) float64
        The rigid reference shape (first frame).
    solver : {'reduced', 'full'}
    reduced : mocapclean.reduce.model.ReducedModel or None
        Shared PCA basis of the registered shapes and evaluation (ghost) mesh of the reduced
        solver, built from the capture or read from an asset file; None at full order.
    tolerance : float
        Solver convergence tolerance (relative step, ``CleanConfig.solver_tol``).
    max_iterations : int
    """

    topology: MeshTopology
    masses: np.ndarray
    reference: np.ndarray
    solver: str
    reduced: object = None
    tolerance: float = 1e-8
    max_iterations: int = 100

    @property
    def subspace(self):
        """The shared basis (:class:`mocapclean.reduce.subspace.Subspace`), or None at full order."""
        return None if self.reduced is None else self.reduced.subspace

    @property
    def ghost(self):
        """The evaluation mesh (:class:`mocapclean.reduce.ghost.GhostMesh`), or None at full order."""
        return None if self.reduced is None else self.reduced.ghost

    @property
    def n_ghost_vertices(self) -> int | None:
        """Vertices of the evaluation mesh, or None at full order."""
        return None if self.ghost is None else int(self.ghost.n_vertices)

    @property
    def n_cubature_elements(self) -> int | None:
        """Cubature elements the reduced energy is evaluated on, or None (whole ghost, full order)."""
        if self.reduced is None or self.reduced.cubature is None:
            return None
        elements, _ = self.reduced.evaluation
        return int(len(elements.edges) + len(elements.faces) + len(elements.hinges))

    @property
    def subspace_size(self) -> int | None:
        """Dimension of the shared basis (plus one per-frame augmentation vector), or None."""
        return None if self.subspace is None else int(self.subspace.dim) + 1

    def window_solver(self, shapes: np.ndarray):
        """The averaging solver of one window of registered shapes ``(T_w, n, 3)``."""
        if self.solver == "full":
            from mocapclean.flow.averaging import FullOrderSolver
            from mocapclean.flow.solver import unit_length

            return FullOrderSolver(self.topology, tolerance=self.tolerance, max_iterations=self.max_iterations,
                                   unit=unit_length(self.reference))
        # Augmentation vectors are per frame (each frame's own residual outside the shared
        # basis), so a window's solver equals the rows of a whole-capture solver.
        return self.reduced.solver_for(shapes, tolerance=self.tolerance, max_iterations=self.max_iterations)


@dataclass(frozen=True, eq=False)
class FrameMetrics:
    """Per-frame QA metrics of one curve at full resolution.

    Attributes
    ----------
    energy : (T,) float64
        ``E(x_i, x_i+1)``; NaN on the last frame (no next frame).
    energy_back : (T,) float64
        ``E(x_i+1, x_i)``; NaN on the last frame.
    gradient_norm : (T,) float64
        Norm of the left-hand side of eq. (3); NaN at the capture's first and last frames.
    """

    energy: np.ndarray
    energy_back: np.ndarray
    gradient_norm: np.ndarray

    @property
    def curve_length(self) -> float:
        """The geodesic energy (4): the sum of both segment energies over all segments."""
        return float(np.nansum(self.energy) + np.nansum(self.energy_back))


@dataclass(frozen=True, eq=False)
class CleanResult:
    """Result of cleaning one mesh animation.

    Attributes
    ----------
    points : (T, n, 3) array (float64, or the ``out_dtype`` asked for)
        The cleaned frames; frames that did not converge hold their input.
    converged : (T,) bool
    metrics_in, metrics_out : FrameMetrics
    displacement_rms, displacement_max : (T,) float64
        RMS and maximum over vertices of ``|output - input|``.
    bbox_diagonal : float
        Bounding-box diagonal of the input over all frames.
    model : CleanModel
    n_windows : int
    timings : dict of str to float
        Seconds: ``read_s`` (reading frames, both passes), ``prepare_s`` (rigid pass, model),
        ``flow_s`` (flow and stitching, wall clock), ``qa_s`` (metrics).
    """

    points: np.ndarray
    converged: np.ndarray
    metrics_in: FrameMetrics
    metrics_out: FrameMetrics
    displacement_rms: np.ndarray
    displacement_max: np.ndarray
    bbox_diagonal: float
    model: CleanModel
    n_windows: int
    timings: dict = field(default_factory=dict)


def restore_per_frame(times: np.ndarray, config: CleanConfig) -> np.ndarray:
    """Restoring force of every frame: ``config.restore``, or ``pin_restore`` on pinned frames.

    Parameters
    ----------
    times : (T,) float64
        Time codes; a frame is pinned when its time code is a frame number in one of the ranges
        ``config.pin_frames`` (looked up per frame, so a range far longer than the capture costs nothing).
    config : CleanConfig

    Returns
    -------
    (T,) float64
    """
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1:
        raise ValueError(f"times must be 1-d, got shape {times.shape}")
    ranges = np.asarray(config.pin_frames, dtype=np.float64).reshape(-1, 2)
    if len(ranges) == 0:
        return np.full(times.shape, config.restore)
    # The ranges are sorted and disjoint: only the last one starting at or before a frame can hold it.
    k = np.searchsorted(ranges[:, 0], times, side="right") - 1
    pinned = (k >= 0) & (times == np.round(times)) & (times <= ranges[np.maximum(k, 0), 1])
    return np.where(pinned, config.pin_restore, config.restore)


def jitter(points: np.ndarray, bbox_diagonal: float) -> float:
    """RMS of the second temporal difference of the vertex positions, relative to ``bbox_diagonal``.

    Parameters
    ----------
    points : (T, n, 3) float array, T >= 3
    bbox_diagonal : float > 0

    Returns
    -------
    float
        ``sqrt(mean_t,i |x_t+1,i - 2 x_t,i + x_t-1,i|^2) / bbox_diagonal``.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[0] < 3 or points.shape[2] != 3:
        raise ValueError(f"points must have shape (T >= 3, n, 3), got {points.shape}")
    if not bbox_diagonal > 0:
        raise ValueError(f"bbox_diagonal must be positive, got {bbox_diagonal}")
    second = points[2:] - 2.0 * points[1:-1] + points[:-2]
    return float(np.sqrt(np.mean(np.sum(second**2, axis=2))) / bbox_diagonal)


def curve_metrics(points: np.ndarray, topology: MeshTopology, *, first: int, stop: int, n_frames: int) -> FrameMetrics:
    """Per-frame metrics of frames ``first .. stop - 1`` of a curve, from a chunk with context.

    Parameters
    ----------
    points : (K, n, 3) float array
        Frames ``first - 1 .. stop`` of the curve, clipped to ``0 .. n_frames - 1`` (the
        neighbours the gradient and the last segment need).
    topology : MeshTopology
    first, stop : int
        The frames measured (``0 <= first < stop <= n_frames``).
    n_frames : int
        Frames of the whole curve: its ends get NaN gradients, its last frame NaN energies.

    Returns
    -------
    FrameMetrics
        Arrays of ``stop - first`` values.
    """
    points = np.asarray(points, dtype=np.float64)
    lo, hi = max(first - 1, 0), min(stop + 1, n_frames)
    if not 0 <= first < stop <= n_frames or points.shape[:1] != (hi - lo,):
        raise ValueError(f"need frames {lo}..{hi - 1} ({hi - lo}) for frames {first}..{stop - 1}, got {points.shape[0]}")
    elements = topology.elements
    count = stop - first
    offset = first - lo
    energy = np.full(count, np.nan)
    energy_back = np.full(count, np.nan)
    gradient = np.full(count, np.nan)
    if points.shape[0] >= 2:
        a, b = points[:-1], points[1:]
        forward = shells_energy(a, b, elements)
        backward = shells_energy(b, a, elements)
        # Segment j of the chunk starts at chunk frame j; keep those starting at measured frames.
        segments = np.arange(offset, offset + count)
        has_next = segments < forward.size
        energy[has_next] = forward[segments[has_next]]
        energy_back[has_next] = backward[segments[has_next]]
        norms = curve.gradient_norms(points, elements)
        # The chunk's own end frames are ends of the capture or context frames; only interior
        # frames of the capture have a gradient.
        frames = np.arange(first, stop)
        interior = (frames > 0) & (frames < n_frames - 1)
        gradient[interior] = norms[frames[interior] - lo]
    return FrameMetrics(energy, energy_back, gradient)


def build_model(sample_shapes: np.ndarray | None, topology: MeshTopology, config: CleanConfig, *,
                reference: np.ndarray | None = None, masses: np.ndarray | None = None, solver: str = "reduced",
                asset=None, label: str = "") -> CleanModel:
    """The model all windows share: from registered shapes sampled over the capture, or an asset file.

    Parameters
    ----------
    sample_shapes : (S, n, 3) float array or None
        Registered (rigidly aligned) shapes of an even sample of the capture's frames (reduced
        solver without ``asset``; unused otherwise).
    topology : MeshTopology
    config : CleanConfig
        ``subspace_variance``, ``subspace_min/max``, ``ghost_vertices``, ``solver_tol``, ``solver_max_iter``.
    reference : (n, 3) float array, optional
        Rigid reference shape (required without ``asset``).
    masses : (n,) float array, optional
        Lumped vertex masses of ``reference`` (required without ``asset``).
    solver : {'reduced', 'full'}
    asset : path-like, optional
        An asset file written by ``mocapclean prepare`` for this mesh: its subspace and ghost mesh
        are reused (the sample and the config's subspace and ghost sizes are not). Its reference
        shape becomes the rigid reference, so that the capture is registered into the frame its
        basis was built in; per-frame augmentation keeps every frame exactly representable.
    label : str
        Prefix of messages (the prim).

    Returns
    -------
    CleanModel

    Raises
    ------
    InputError
        An unknown solver; an asset with the full-order solver, unreadable, prepared for another
        mesh (topology fingerprint) or without per-frame augmentation.
    """
    if solver not in SOLVERS:
        raise InputError(f"solver must be one of {', '.join(SOLVERS)}, not {solver!r}")
    prefix = f"{label}: " if label else ""
    if asset is not None and solver != "reduced":
        raise InputError(f"{prefix}{asset}: an asset file holds a reduced model; it cannot be used with the {solver} solver")
    if asset is None and (reference is None or masses is None):
        raise ValueError("reference and masses are required without an asset")
    common = dict(topology=topology, solver=solver, tolerance=config.solver_tol, max_iterations=config.solver_max_iter)
    if solver == "full":
        return CleanModel(**common, masses=masses, reference=reference)
    from mocapclean.reduce.model import ReducedModel

    if asset is not None:
        try:
            reduced = ReducedModel.load_asset(asset, topology)
        except InputError as error:
            raise InputError(f"{prefix}{error}") from None
        if not reduced.augment:
            raise InputError(f"{prefix}{asset}: prepared without per-frame augmentation, which cleaning needs so that "
                             "every frame stays exactly representable")
        reference = reduced.subspace.reference
        masses = vertex_masses(reference, topology.faces)
        reduced = dataclasses.replace(reduced, subspace=_without_rigid_modes(reduced.subspace, masses))
        return CleanModel(**common, masses=masses, reference=reference, reduced=reduced)
    from mocapclean.reduce.ghost import ghost_mesh
    from mocapclean.reduce.subspace import pca_subspace

    subspace = pca_subspace(
        sample_shapes, variance=config.subspace_variance, size_range=(config.subspace_min, config.subspace_max)
    )
    ghost = ghost_mesh(subspace.reference, topology, target_vertices=config.ghost_vertices)
    parameters = dict(ghost_vertices=config.ghost_vertices, variance=config.subspace_variance, energy="ghost", augment=True,
                      frames=int(len(sample_shapes)))
    reduced = ReducedModel(topology, subspace, ghost, None, augment=True, parameters=parameters)
    if config.reduced_energy == "cubature":
        reduced = reduced.with_cubature(sample_shapes)
    return CleanModel(**common, masses=masses, reference=reference, reduced=reduced)


def _without_rigid_modes(subspace, masses: np.ndarray):
    """The subspace with the infinitesimal rigid motions of its reference projected out of the basis.

    The flow runs on registered shapes, and the energy is blind to rigid motion: basis directions
    that move the reference rigidly (an asset prepared from unregistered captures, or the flow
    tangents of a coarse curve, has them) are null directions of every reduced Hessian, in which
    the Newton steps do not shrink. Per-frame augmentation keeps every frame exactly representable.
    """
    from mocapclean.reduce.subspace import Subspace

    centred = subspace.reference - masses @ subspace.reference / masses.sum()
    axes = np.eye(3)
    rigid_modes = np.concatenate([np.broadcast_to(axes[:, None, :], (3, *centred.shape)),
                                  np.cross(axes[:, None, :], centred[None])]).reshape(6, -1).T
    modes, _ = np.linalg.qr(rigid_modes)
    U = subspace.basis - modes @ (modes.T @ subspace.basis)
    Q, strength, W = np.linalg.svd(U, full_matrices=False)
    keep = strength > 1e-6
    # Each new column carries a mix of the old ones: its singular value is their RMS in that mix.
    sigma = np.sqrt((subspace.singular_values[:, None] ** 2 * W[keep].T ** 2).sum(axis=0))
    return Subspace(subspace.reference, Q[:, keep], sigma, subspace.explained)


@dataclass(frozen=True, eq=False)
class _WindowTask:
    """Inputs of one window's flow (picklable, for worker processes)."""

    index: int
    shapes: np.ndarray
    restore: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray


def _flow_window(task: _WindowTask, model: CleanModel, config: CleanConfig):
    """Flow one window's registered shapes and recombine them with the rigid trajectory.

    Returns the window's output points ``(T_w, n, 3)`` float64 and converged flags ``(T_w,)``.
    """
    shapes = task.shapes
    converged = np.ones(len(shapes), dtype=bool)
    if config.steps > 0 and np.any(task.restore < 1.0):
        result = smoothing_flow(
            shapes,
            topology=model.topology,
            steps=config.steps,
            solver=model.window_solver(shapes),
            tau=config.tau,
            restore=task.restore,
            averaging=config.averaging,
            weights=config.weights,
            free_ends=True,
        )
        # The elastic energy is blind to rigid motion, so an average may drift rigidly within its
        # null space: registering the flowed shapes again leaves rigid motion to the rigid channel.
        shapes = rigid.split_rigid(result.points, masses=model.masses, reference=model.reference).shapes
        converged = result.converged
    return rigid.combine_rigid(shapes, task.rotations, task.translations), converged


_WORKER: dict = {}


def _init_worker(model: CleanModel, config: CleanConfig, parent_pid: int) -> None:
    # The model (basis, ghost mesh) is sent once per worker, not once per window.
    _WORKER["model"], _WORKER["config"] = model, config
    die_with_parent(parent_pid)


def _worker_flow(task: _WindowTask):
    return _flow_window(task, _WORKER["model"], _WORKER["config"])


def _plan(n_frames: int, config: CleanConfig):
    # A discarded border frame on each side at least, so windows overlap by 3 frames or more.
    radius = max(1, windows.influence_radius(steps=config.steps, tau=config.tau, restore=config.restore, tol=WINDOW_TOLERANCE))
    if n_frames > config.window and config.overlap <= 2 * radius:
        raise InputError(
            f"overlap = {config.overlap} frames is too short for steps = {config.steps}, tau = {config.tau:g}, "
            f"restore = {config.restore:g}: the flow reaches {radius} frames from a window border, so windows "
            f"need overlap > {2 * radius} (or a larger window)"
        )
    return windows.plan_windows(n_frames, window=config.window, overlap=config.overlap, margin=radius)


def clean_frames(
    read: Callable[[int, int], np.ndarray],
    times: np.ndarray,
    topology: MeshTopology,
    config: CleanConfig,
    *,
    solver: str = "reduced",
    jobs: int | None = None,
    out_dtype=np.float64,
    progress=None,
    label: str = "",
    asset=None,
) -> CleanResult:
    """Clean an animation whose frames are read by ranges, window by window.

    Parameters
    ----------
    read : callable
        ``read(start, stop)`` returns frames ``start .. stop - 1`` as a float array ``(stop - start, n, 3)``
        (a slice of an array, or a read from a cache).
    times : (T,) float64
        Time codes of the frames (for pinned frames), strictly ascending, ``T >= 3``.
    topology : MeshTopology
    config : CleanConfig
    solver : {'reduced', 'full'}
    jobs : int, optional
        Worker processes for the windows; default ``config.jobs``. Results equal the serial run.
    out_dtype : numpy dtype
        Of the output buffer (float32 halves the memory of a long capture's output).
    progress : object, optional
        With ``advance(amount, message, seconds=None)`` and ``log(message)`` (e.g.
        :class:`mocapclean.cli.progress.Progress` over the frames of all meshes).
    label : str
        Prefix of progress and error messages (the prim).
    asset : path-like, optional
        Asset file of the mesh (``mocapclean prepare``): the reduced model and rigid reference are
        read from it (:func:`build_model`), before any frame is read, instead of derived from the capture.

    Returns
    -------
    CleanResult
    """
    times = np.asarray(times, dtype=np.float64)
    T, n = times.size, topology.n_vertices
    if times.ndim != 1 or T < 3:
        raise InputError(f"{label or 'mesh'}: cleaning needs at least 3 frames, got {T}")
    if solver not in SOLVERS:
        raise InputError(f"solver must be one of {', '.join(SOLVERS)}, not {solver!r}")
    jobs = config.jobs if jobs is None else int(jobs)
    plan = _plan(T, config)
    prefix = f"{label} " if label else ""
    timings = dict(read_s=0.0, prepare_s=0.0, flow_s=0.0, qa_s=0.0)

    def timed_read(start, stop):
        clock = time.perf_counter()
        frames = np.asarray(read(start, stop), dtype=np.float64)
        if frames.shape != (stop - start, n, 3):
            raise InputError(f"{prefix}frames {start}..{stop - 1}: expected shape {(stop - start, n, 3)}, got {frames.shape}")
        timings["read_s"] += time.perf_counter() - clock
        return frames

    # An asset is checked against the mesh before the capture is read, and fixes the reference.
    clock = time.perf_counter()
    model = None if asset is None else build_model(None, topology, config, solver=solver, asset=asset, label=label)
    timings["prepare_s"] += time.perf_counter() - clock

    # Pass 1: rigid trajectory and subspace sample over the whole capture, window by window.
    restore = restore_per_frame(times, config)
    restore[[0, -1]] = np.where(restore[[0, -1]] > 0.0, restore[[0, -1]], 1.0)
    sample = np.unique(np.linspace(0, T - 1, min(T, SUBSPACE_SAMPLES)).round().astype(np.int64))
    rotations, translations = np.empty((T, 3, 3)), np.empty((T, 3))
    sample_shapes = np.empty((sample.size, n, 3)) if solver == "reduced" and model is None else None
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    deformation, magnitude, first_shape = 0.0, 0.0, None
    kept = None
    reference, masses = (None, None) if model is None else (model.reference, model.masses)
    for w in plan:
        frames = timed_read(*w.read)
        clock = time.perf_counter()
        if reference is None:
            reference = frames[0]
            # Checked before the masses, which coincident points make infinite.
            if not np.ptp(reference, axis=0).any():
                raise InputError(f"{prefix}the mesh has no extent (all points coincide) at its first frame")
            masses = vertex_masses(reference, topology.faces)
        split = rigid.split_rigid(frames, masses=masses, reference=reference)
        first_shape = split.shapes[0] if first_shape is None else first_shape
        deformation = max(deformation, float(np.abs(split.shapes - first_shape).max()))
        magnitude = max(magnitude, float(np.abs(frames).max()))
        rotations[w.read_slice], translations[w.read_slice] = split.rotations, split.translations
        if sample_shapes is not None:
            inside = (sample >= w.read[0]) & (sample < w.read[1])
            sample_shapes[inside] = split.shapes[sample[inside] - w.read[0]]
        low, high = np.minimum(low, frames.min(axis=(0, 1))), np.maximum(high, frames.max(axis=(0, 1)))
        # A capture that fits one window is read once.
        kept = frames if len(plan) == 1 else None
        timings["prepare_s"] += time.perf_counter() - clock
    clock = time.perf_counter()
    diagonal = float(np.linalg.norm(high - low))
    if config.rigid == "smooth":
        smooth_r, smooth_t = rigid.smooth_rigid(rotations, translations, strength=config.rigid_strength)
    else:
        smooth_r, smooth_t = rotations.copy(), translations.copy()
    # Frames held exactly (restoring force 1: pinned keys) keep their rigid placement too.
    held = restore >= 1.0
    held[[0, -1]] = restore_per_frame(times[[0, -1]], config) >= 1.0
    smooth_r[held], smooth_t[held] = rotations[held], translations[held]
    if deformation <= max(STATIC_TOLERANCE * diagonal, 8 * np.finfo(np.float32).eps * magnitude):
        # The shapes differ by rounding of the cache's float32 points only: there is no deformation
        # to smooth (and no subspace to build); the rigid channel is still smoothed.
        config, solver = dataclasses.replace(config, steps=0), "full"
        if progress is not None:
            progress.log(f"{prefix}the shapes do not deform beyond rounding: only the rigid motion is cleaned")
    if model is None:
        model = build_model(sample_shapes, topology, config, reference=reference, masses=masses, solver=solver)
    timings["prepare_s"] += time.perf_counter() - clock
    if progress is not None:
        progress.log(f"{prefix}{T} frames, {len(plan)} window{'s' if len(plan) != 1 else ''}, {solver} solver"
                     + (f" ({model.n_ghost_vertices} ghost vertices, "
                        + (f"{model.n_cubature_elements} cubature elements, " if model.n_cubature_elements else "")
                        + f"subspace {model.subspace_size})" if model.ghost else ""))

    # Pass 2: flow per window; stitch the final (emitted) frames as soon as they are complete.
    out = np.empty((T, n, 3), dtype=out_dtype)
    converged = np.ones(T, dtype=bool)
    disp_rms, disp_max = np.empty(T), np.empty(T)
    energy_in, back_in, grad_in = np.empty(T), np.empty(T), np.empty(T)
    pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # window index -> (input, output)
    loose = topology.unreferenced

    def task_for(w, frames):
        s = w.read_slice
        shapes = (frames - translations[s][:, None, :]) @ rotations[s]
        fixed = restore[s].copy()
        # Interior window borders are held at the input (border rule of flow.windows).
        if w.read[0] > 0:
            fixed[0] = 1.0
        if w.read[1] < T:
            fixed[-1] = 1.0
        return _WindowTask(w.index, shapes, fixed, smooth_r[s], smooth_t[s])

    def finish(w, frames, result):
        points, ok = result
        pending[w.index] = (frames, points)
        contributes = w.weights > 0
        converged[w.read[0] : w.read[1]][contributes] &= ok[contributes]
        a, b = w.emit
        if a == b:
            return
        done = [plan[k] for k in sorted(pending)]
        stitched = windows.stitch(done, [pending[k][1] for k in sorted(pending)], frames=(a, b))
        source = frames[a - w.read[0] : b - w.read[0]]
        bad = ~converged[a:b]
        stitched[bad] = source[bad]
        # Vertices of no face carry no energy: they stay exactly as read, rigid motion included.
        stitched[:, loose] = source[:, loose]
        out[a:b] = stitched
        clock = time.perf_counter()
        delta = np.linalg.norm(out[a:b] - source, axis=2)
        disp_rms[a:b], disp_max[a:b] = np.sqrt(np.mean(delta**2, axis=1)), delta.max(axis=1)
        lo, hi = max(a - 1, 0), min(b + 1, T)
        metrics = curve_metrics(frames[lo - w.read[0] : hi - w.read[0]], topology, first=a, stop=b, n_frames=T)
        energy_in[a:b], back_in[a:b], grad_in[a:b] = metrics.energy, metrics.energy_back, metrics.gradient_norm
        timings["qa_s"] += time.perf_counter() - clock
        # Windows that no later emitted frame reads are no longer needed.
        for k in [k for k in pending if plan[k].read[1] <= b]:
            del pending[k]

    start = time.perf_counter()
    flow_clock = {"t": start}

    def report(w):
        if progress is not None:
            now = time.perf_counter()
            progress.advance(w.emit[1] - w.emit[0],
                             f"{prefix}window {w.index + 1}/{len(plan)} frames {times[w.read[0]]:g}-{times[w.read[1] - 1]:g}",
                             seconds=now - flow_clock["t"])
            flow_clock["t"] = now

    if jobs <= 1 or len(plan) == 1:
        for w in plan:
            frames = kept if kept is not None else timed_read(*w.read)
            finish(w, frames, _flow_window(task_for(w, frames), model, config))
            report(w)
    else:
        with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker,
                                                    initargs=(model, config, os.getpid())) as pool:
            inflight = []
            for w in plan:
                frames = timed_read(*w.read)
                inflight.append((w, frames, pool.submit(_worker_flow, task_for(w, frames))))
                # At most ``jobs`` windows in flight plus the one being read: bounded memory, and
                # results are taken in window order, so stitching is the same as serial.
                while len(inflight) > jobs or (w is plan[-1] and inflight):
                    done_w, done_frames, future = inflight.pop(0)
                    finish(done_w, done_frames, future.result())
                    report(done_w)
    timings["flow_s"] = time.perf_counter() - start - timings["qa_s"]

    # Output metrics need each frame's neighbours, which are final only now; batched by window.
    clock = time.perf_counter()
    energy_out, back_out, grad_out = np.empty(T), np.empty(T), np.empty(T)
    for w in plan:
        a, b = w.emit
        if a == b:
            continue
        lo, hi = max(a - 1, 0), min(b + 1, T)
        metrics = curve_metrics(out[lo:hi], topology, first=a, stop=b, n_frames=T)
        energy_out[a:b], back_out[a:b], grad_out[a:b] = metrics.energy, metrics.energy_back, metrics.gradient_norm
    timings["qa_s"] += time.perf_counter() - clock
    return CleanResult(
        points=out,
        converged=converged,
        metrics_in=FrameMetrics(energy_in, back_in, grad_in),
        metrics_out=FrameMetrics(energy_out, back_out, grad_out),
        displacement_rms=disp_rms,
        displacement_max=disp_max,
        bbox_diagonal=diagonal,
        model=model,
        n_windows=len(plan),
        timings=timings,
    )


def clean_curve(points: np.ndarray, topology: MeshTopology, config: CleanConfig, *, times: np.ndarray | None = None,
                solver: str = "reduced", jobs: int | None = None, progress=None, asset=None) -> CleanResult:
    """Clean a mesh animation held in memory (same computation as the CLI's windowed run).

    Parameters
    ----------
    points : (T, n, 3) float array, T >= 3
        The frames.
    topology : MeshTopology
    config : CleanConfig
    times : (T,) float64, optional
        Time codes (for ``pin_frames``); default ``0 .. T - 1``.
    solver : {'reduced', 'full'}
    jobs : int, optional
        Worker processes; default ``config.jobs``.
    progress : object, optional
        See :func:`clean_frames`.
    asset : path-like, optional
        See :func:`clean_frames`.

    Returns
    -------
    CleanResult
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[1] != topology.n_vertices:
        raise InputError(f"points must have shape (T, {topology.n_vertices}, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError("points contain NaN or infinite values")
    times = np.arange(points.shape[0], dtype=np.float64) if times is None else np.asarray(times, dtype=np.float64)
    if times.shape != points.shape[:1]:
        raise InputError(f"times must have shape ({points.shape[0]},), got {times.shape}")
    return clean_frames(lambda a, b: points[a:b], times, topology, config, solver=solver, jobs=jobs, progress=progress,
                        asset=asset)
