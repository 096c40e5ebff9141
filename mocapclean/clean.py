"""Cleaning a mesh animation: rigid channel, windowed restoring-force flow, stitching and QA.

Arrays in, arrays out; no file is touched here (the CLI hands in a reader of frame ranges).
A capture of ``T`` frames is cleaned in two passes over its frames, window by window, so memory is
bounded by the window plus the float32 output buffer (the output metrics need every frame's
neighbours, and the report they make is recorded in the layer):

1. **Rigid pass.** Every frame is split into its mass-weighted best-fit rigid transform onto one
   reference shape (the first frame, or an asset file's reference shape) and the registered shape
   (:mod:`mocapclean.flow.rigid`). The whole rigid trajectory (``T x 12`` numbers) is smoothed at
   once with ``rigid_strength`` (``rigid='smooth'``; ``'auto'`` chooses it from the trajectory's
   noise) or kept (``rigid='keep'``); frames held exactly by a restoring force of 1 keep their
   rigid placement too. From a sample of the registered frames (all, or runs of consecutive
   frames spread over a long capture) the noise level, the low-rank denoiser of the frames the
   flow averages and, where ``'auto'``, the restoring force are found
   (:mod:`mocapclean.flow.denoise`); the reduced model (a PCA subspace of the denoised sample and
   a ghost mesh, :mod:`mocapclean.reduce`) is built once, or read from the asset file of
   ``mocapclean prepare``, so all windows share it.
2. **Flow pass.** Each window's registered shapes are denoised (pops replaced by their
   neighbours' mean, with no restoring force), run through the restoring-force flow
   (:func:`mocapclean.flow.flow.smoothing_flow`), are recombined with the rigid trajectory and
   cross-faded into the output (:mod:`mocapclean.flow.windows`). A frame whose averaging problem did
   not converge in a window that contributes to it keeps its denoised frame.

Without the denoiser the capture's first and last frames are *free* (averaged with their one
neighbour) when their restoring force is positive; with it they are held at their denoised frames
(a free end lags toward its one neighbour); an end of restoring force 0 is fixed at its input (a
free flow with free ends would contract the curve). Window borders inside the capture
are held at the input (the border rule of :mod:`mocapclean.flow.windows`) and their margins are
discarded: the margin is the :func:`~mocapclean.flow.windows.influence_radius` of the flow.

Per-frame QA metrics are computed at full resolution, batched by window: the segment energy
``E(x_i, x_i+1)``, the norm of the left-hand side of eq. (3) (the paper's Figure 7), the
positional jitter (RMS second difference) of the whole mesh and of each region, the displacement
of the output from the input, each frame's bounding-box diagonal and the convergence flag
(``qa='sampled'``: energies and gradients of every :data:`SAMPLED_STRIDE`-th frame; ``qa='none'``:
displacement, bounding boxes and convergence only).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mocapclean.config import QA_LEVEL_ALIASES, QA_LEVELS, SOLVER_ALIASES, SOLVERS, CleanConfig, canonical_choice
from mocapclean.energy import (
    MeshTopology,
)
from mocapclean.energy.geometry import vertex_masses
from mocapclean.errors import InputError
from mocapclean.flow import denoise, rigid, windows
from mocapclean.flow.flow import smoothing_flow
from mocapclean.parallel import die_with_parent
from mocapclean.report.metrics import FrameMetrics, curve_metrics, jitter, mesh_regions

__all__ = [
    "QA_LEVELS",
    "SOLVERS",
    "CleanModel",
    "CleanResult",
    "FrameMetrics",
    "build_model",
    "clean_curve",
    "clean_frames",
    "curve_metrics",
    "jitter",
    "mesh_regions",
    "restore_per_frame",
]

#: Frames apart of the frames whose energies and gradients ``qa='sampled'`` measures.
SAMPLED_STRIDE = 8
#: Frames of the capture sampled to build the shared PCA subspace: enough for the principal
#: motions of a shot while bounding the Gram matrix and the sample's memory.
SUBSPACE_SAMPLES = 256
#: A longer capture is sampled in this many runs of consecutive frames spread evenly over it
#: (the noise level and the flow's strength are measured on consecutive frames).
SAMPLE_RUNS = 8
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
        The mesh cleaned, every vertex of it.
    masses : (n,) float64
        Vertex weights of the rigid split (:func:`_registration_masses` of the reference).
    reference : (n, 3) float64
        The rigid reference shape (the first frame, or the asset's reference shape).
    solver : {'reduced', 'full-order'}
    reduced : mocapclean.reduce.model.ReducedModel or None
        Shared PCA basis of the registered shapes and evaluation (ghost) mesh of the reduced
        solver, built from the capture or read from an asset file; None at full order.
    tolerance : float
        Solver convergence tolerance (relative step, ``CleanConfig.solver_tol``).
    max_iterations : int
    denoiser : mocapclean.flow.denoise.LowRankFrames or None
        The capture's principal components above its noise, which denoise the frames the flow
        averages (None: the frames are averaged as they are).
    """

    topology: MeshTopology
    masses: np.ndarray
    reference: np.ndarray
    solver: str
    reduced: object = None
    tolerance: float = 1e-8
    max_iterations: int = 100
    denoiser: object = None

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
        if self.solver == "full-order":
            from mocapclean.flow.averaging import FullOrderSolver
            from mocapclean.reduce.problem import unit_length

            return FullOrderSolver(
                self.topology,
                tolerance=self.tolerance,
                max_iterations=self.max_iterations,
                unit=unit_length(self.reference),
            )
        # Augmentation vectors are per frame (each frame's own residual outside the shared
        # basis), so a window's solver equals the rows of a whole-capture solver.
        return self.reduced.solver_for(shapes, tolerance=self.tolerance, max_iterations=self.max_iterations)

    def fallback_solver(self, shapes: np.ndarray):
        """A more exact solver of the same window for frames the first did not solve, or None.

        The energy on the whole ghost mesh instead of its cubature elements, with
        :data:`FALLBACK_ITERATIONS` times the iterations (it solves only the problems left, a few
        of a step); there is none beyond the whole ghost mesh (full order costs as much per frame
        as the fine mesh is larger).
        """
        if self.solver == "full-order" or self.reduced.cubature is None:
            return None
        whole = dataclasses.replace(self.reduced, cubature=None)
        return whole.solver_for(
            shapes, tolerance=self.tolerance, max_iterations=FALLBACK_ITERATIONS * self.max_iterations
        )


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
    frame_diagonals : (T,) float64
        Bounding-box diagonal of each input frame.
    regions : (n,) int64
        Region of every vertex (:func:`mesh_regions`), for ``region_jitter``.
    region_names : tuple of str
    qa : {'all', 'sampled', 'none'}
        Which metrics were measured (see :data:`~mocapclean.config.QA_LEVELS`).
    model : CleanModel
    n_windows : int
    timings : dict of str to float
        Seconds: ``read_s`` (reading frames, both passes), ``prepare_s`` (rigid pass, model),
        ``flow_s`` (flow and stitching, wall clock), ``qa_s`` (metrics).
    choices : dict
        What was measured and chosen from the data: ``noise_level`` (per coordinate, relative to
        the diagonal), ``denoise_rank``, ``restore`` and ``rigid_strength`` (the values used),
        ``pops`` (frame indices replaced by their neighbours' average).
    """

    points: np.ndarray
    converged: np.ndarray
    metrics_in: FrameMetrics
    metrics_out: FrameMetrics
    displacement_rms: np.ndarray
    displacement_max: np.ndarray
    bbox_diagonal: float
    frame_diagonals: np.ndarray
    regions: np.ndarray
    region_names: tuple
    qa: str
    model: CleanModel
    n_windows: int
    timings: dict = field(default_factory=dict)
    choices: dict = field(default_factory=dict)


def restore_per_frame(times: np.ndarray, config: CleanConfig, *, restore: float | None = None) -> np.ndarray:
    """Restoring force of every frame: ``config.restore``, or ``pin_restore`` on pinned frames.

    Parameters
    ----------
    times : (T,) float64
        Time codes; a frame is pinned when its time code is a frame number in one of the ranges
        ``config.pin_frames`` (looked up per frame, so a range far longer than the capture costs nothing).
    config : CleanConfig
    restore : float, optional
        The restoring force of unpinned frames where ``config.restore`` is ``'auto'`` (the value
        chosen from the data); default ``config.restore``.

    Returns
    -------
    (T,) float64
    """
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1:
        raise ValueError(f"times must be 1-d, got shape {times.shape}")
    ranges = np.asarray(config.pin_frames, dtype=np.float64).reshape(-1, 2)
    base = config.restore if restore is None else restore
    if base == "auto":
        raise ValueError("restore is 'auto': pass the chosen value")
    if len(ranges) == 0:
        return np.full(times.shape, float(base))
    # The ranges are sorted and disjoint: only the last one starting at or before a frame can hold it.
    k = np.searchsorted(ranges[:, 0], times, side="right") - 1
    pinned = (k >= 0) & (times == np.round(times)) & (times <= ranges[np.maximum(k, 0), 1])
    return np.where(pinned, config.pin_restore, base)


def build_model(
    sample_shapes: np.ndarray | None,
    topology: MeshTopology,
    config: CleanConfig,
    *,
    reference: np.ndarray | None = None,
    masses: np.ndarray | None = None,
    solver: str = "reduced",
    asset=None,
    label: str = "",
) -> CleanModel:
    """The model all windows share: from registered shapes sampled over the capture, or an asset file.

    Parameters
    ----------
    sample_shapes : (S, n, 3) float array or None
        Registered (rigidly aligned) shapes of an even sample of the capture's frames (reduced
        solver without ``asset``; unused otherwise).
    topology : MeshTopology
    config : CleanConfig
        ``subspace_variance``, ``subspace_min/max``, ``ghost_vertices``, ``cubature_elements``, ``solver_tol``,
        ``solver_max_iter``.
    reference : (n, 3) float array, optional
        Rigid reference shape (required without ``asset``).
    masses : (n,) float array, optional
        Lumped vertex masses of ``reference`` (required without ``asset``).
    solver : {'reduced', 'full-order'}
    asset : path-like, binary file, ReducedModel, optional
        An asset file written by ``mocapclean prepare`` for this mesh (or the model
        :func:`derive_asset` returns, not yet written): its subspace and ghost mesh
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
    solver = canonical_choice("solver", solver, SOLVERS, SOLVER_ALIASES)
    prefix = f"{label}: " if label else ""
    if asset is not None and solver != "reduced":
        raise InputError(
            f"{prefix}{asset}: an asset file holds a reduced model; it cannot be used with the full solver ({solver!r})"
        )
    if asset is None and (reference is None or masses is None):
        raise ValueError("reference and masses are required without an asset")
    common = dict(topology=topology, solver=solver, tolerance=config.solver_tol, max_iterations=config.solver_max_iter)
    if solver == "full-order":
        return CleanModel(**common, masses=masses, reference=reference)
    if asset is not None:
        reduced = _asset_model(asset, topology, prefix=prefix)
        if "reference" in reduced.derived:
            # Derived from registered shapes, as without an asset (derive_asset).
            reference = reduced.derived["reference"]
            return CleanModel(
                **common, masses=_registration_masses(reference, topology), reference=reference, reduced=reduced
            )
        reference = reduced.subspace.reference
        masses = _registration_masses(reference, topology)
        reduced = dataclasses.replace(reduced, subspace=_without_rigid_modes(reduced.subspace, masses))
        return CleanModel(**common, masses=masses, reference=reference, reduced=reduced)
    return CleanModel(
        **common, masses=masses, reference=reference, reduced=_capture_model(sample_shapes, topology, config)
    )


def _asset_model(asset, topology: MeshTopology, *, prefix: str):
    """The :class:`~mocapclean.reduce.model.ReducedModel` of an asset file, checked for cleaning."""
    from mocapclean.reduce.model import ReducedModel

    if isinstance(asset, ReducedModel):
        return asset
    try:
        reduced = ReducedModel.load_asset(asset, topology)
    except InputError as error:
        raise InputError(f"{prefix}{error}") from None
    if not reduced.augment:
        raise InputError(
            f"{prefix}{asset}: prepared without per-frame augmentation, which cleaning needs so that "
            "every frame stays exactly representable"
        )
    return reduced


def _capture_model(sample_shapes: np.ndarray, topology: MeshTopology, config: CleanConfig):
    """The :class:`~mocapclean.reduce.model.ReducedModel` of registered shapes ``(S, n, 3)`` sampled from a capture."""
    from mocapclean.reduce.ghost import ghost_mesh
    from mocapclean.reduce.model import ReducedModel
    from mocapclean.reduce.subspace import pca_subspace

    subspace = pca_subspace(
        sample_shapes, variance=config.subspace_variance, size_range=(config.subspace_min, config.subspace_max)
    )
    ghost = ghost_mesh(subspace.reference, topology, target_vertices=config.ghost_vertices)
    parameters = dict(
        ghost_vertices=config.ghost_vertices,
        variance=config.subspace_variance,
        energy="ghost",
        augment=True,
        frames=int(len(sample_shapes)),
    )
    reduced = ReducedModel(topology, subspace, ghost, None, augment=True, parameters=parameters)
    if config.reduced_energy != "cubature":
        return reduced
    return reduced.with_cubature(sample_shapes, max_elements=config.cubature_elements)


def _registration_masses(reference: np.ndarray, topology: MeshTopology) -> np.ndarray:
    """Vertex weights ``(n,)`` of the rigid fit and the model: lumped areas, or uniform where the
    triangles have no area (float32 rounding of a tiny mesh far from the origin)."""
    masses = vertex_masses(reference, topology.faces)
    if np.all(np.isfinite(masses)) and masses.sum() > 0:
        return masses
    return np.ones(topology.n_vertices)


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
    rigid_modes = (
        np.concatenate(
            [np.broadcast_to(axes[:, None, :], (3, *centred.shape)), np.cross(axes[:, None, :], centred[None])]
        )
        .reshape(6, -1)
        .T
    )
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
    kept: np.ndarray


def _examples(shapes: np.ndarray, restore: np.ndarray, kept: np.ndarray, denoiser):
    """The frames a window's flow averages, their restoring forces, and the window's pops.

    Denoised by the capture's principal components, except the frames ``kept`` exactly as they
    are (pinned keys, fixed ends); a pop starts from its neighbours' mean and gets no restoring
    force, so the flow makes it their elastic average.
    """
    if denoiser is None:
        return shapes, restore, np.zeros(0, dtype=np.int64)
    pops = denoise.find_pops(shapes, denoiser.sigma)
    pops = pops[~kept[pops]]
    examples, _ = denoiser.denoise(shapes)
    examples[kept] = shapes[kept]
    examples[pops] = 0.5 * (examples[pops - 1] + examples[pops + 1])
    restore = restore.copy()
    restore[pops] = 0.0
    return examples, restore, pops


def _flow_window(task: _WindowTask, model: CleanModel, config: CleanConfig):
    """Flow one window's registered shapes and recombine them with the rigid trajectory.

    An averaging problem the reduced solve leaves unconverged is solved again, in its step, by the
    more exact :meth:`CleanModel.fallback_solver`.

    Returns the window's output points ``(T_w, n, 3)`` float64, converged flags ``(T_w,)``, pops
    and frames the fallback solved (window frame indices). A frame whose averaging did not
    converge in either keeps its denoised example (its input where nothing was denoised).
    """
    shapes, restore, pops = _examples(task.shapes, task.restore, task.kept, model.denoiser)
    converged = np.ones(len(shapes), dtype=bool)
    rescued = np.zeros(0, dtype=np.int64)
    if config.steps > 0 and np.any(restore < 1.0):
        result = smoothing_flow(
            shapes,
            topology=model.topology,
            steps=config.steps,
            solver=model.window_solver(shapes),
            fallback=functools.partial(model.fallback_solver, shapes),
            tau=config.tau,
            fused=config.fused_steps,
            restore=restore,
            averaging=config.averaging,
            weights=config.weights,
            free_ends=True,
        )
        rescued = np.flatnonzero(result.rescued)
        converged = result.converged
        flowed = np.where(converged[:, None, None], result.points, shapes)
        # The elastic energy is blind to rigid motion, so an average may drift rigidly within its
        # null space: registering the flowed shapes again leaves rigid motion to the rigid channel.
        shapes = rigid.split_rigid(flowed, masses=model.masses, reference=model.reference).shapes
    return rigid.combine_rigid(shapes, task.rotations, task.translations), converged, pops, rescued


#: How many times the solver's iterations the fallback solver may take on a problem left to it.
FALLBACK_ITERATIONS = 4

#: Entries of :attr:`CleanResult.choices` that list frames (indices; time codes in the report).
FRAME_LISTS = ("pops", "fallback_frames")

_WORKER: dict = {}


def _init_worker(model: CleanModel, config: CleanConfig, parent_pid: int) -> None:
    # The model (basis, ghost mesh) is sent once per worker, not once per window.
    _WORKER["model"], _WORKER["config"] = model, config
    die_with_parent(parent_pid)


def _worker_flow(task: _WindowTask):
    return _flow_window(task, _WORKER["model"], _WORKER["config"])


def _plan(n_frames: int, config: CleanConfig):
    # With a restoring force chosen from the data the flow may reach as far as a free one; a
    # discarded border frame on each side at least, so windows overlap by 3 frames or more.
    reach = 0.0 if config.restore == "auto" else config.restore
    radius = max(1, windows.influence_radius(steps=config.steps, tau=config.tau, restore=reach, tol=WINDOW_TOLERANCE))
    if n_frames > config.window and config.overlap <= 2 * radius:
        raise InputError(
            f"overlap = {config.overlap} frames is too short for steps = {config.steps}, tau = {config.tau:g}, "
            f"restore = {config.restore}: the flow reaches {radius} frames from a window border, so windows "
            f"need overlap > {2 * radius} (or a larger window)"
        )
    return windows.plan_windows(n_frames, window=config.window, overlap=config.overlap, margin=radius)


def _sample(n_frames: int):
    """Frames sampled for the subspace and the noise: all, or runs of consecutive frames spread evenly.

    Returns the sorted frame indices and, per run, the slice of them it occupies.
    """
    if n_frames <= SUBSPACE_SAMPLES:
        return np.arange(n_frames), [slice(0, n_frames)]
    length = SUBSPACE_SAMPLES // SAMPLE_RUNS
    starts = np.linspace(0, n_frames - length, SAMPLE_RUNS).round().astype(np.int64)
    return (starts[:, None] + np.arange(length)).ravel(), [
        slice(k * length, (k + 1) * length) for k in range(SAMPLE_RUNS)
    ]


def _denoiser(sample_shapes: np.ndarray, runs, config: CleanConfig, topology: MeshTopology):
    """The capture's low-rank denoiser, its denoised sample, what was measured and chosen, and the
    share of the rigid trajectory's temporal differences that is noise (below 1 where the shapes'
    are mostly fast motion).

    Pops of the sample are replaced by their neighbours' mean before the principal components are
    fitted; the flow's restoring force, where ``'auto'``, is chosen on the denoised runs. A capture
    whose noise is below :data:`~mocapclean.flow.denoise.NOISE_FLOOR` of its size is not denoised.
    """
    consecutive = [sample_shapes[r] for r in runs]
    spectrum = denoise.FrameSpectrum.of(sample_shapes)
    temporal, spectral = denoise.noise_level(consecutive), spectrum.noise_level()
    sigma = min(temporal, spectral)
    # Fast motion of many dimensions in few frames reads as noise to both estimates; only noise
    # rough in space is trusted where they disagree, spread evenly over the principal coordinates.
    trust = denoise.estimates_agree(temporal, spectral)
    rough = denoise.spatial_noise_level(consecutive, topology.edges, topology.n_vertices)
    sigma = trust * sigma + (1.0 - trust) * min(sigma, denoise.rough_noise(rough, temporal))
    cap = sigma / (1.0 - trust) if trust < 1.0 else np.inf
    share = sigma / temporal if temporal > 0 else 1.0
    # ... and so do the rigid trajectory's fourth differences.
    rigid_share = share if spectrum.motion_fills(min(temporal, spectral)) else 1.0
    scale = float(np.linalg.norm(np.ptp(sample_shapes.reshape(-1, 3), axis=0)))
    sample = sample_shapes.copy()
    parts = [sample[r] for r in runs]
    popped = False
    for part in parts:
        pops = denoise.find_pops(part, sigma)
        part[pops] = 0.5 * (part[pops - 1] + part[pops + 1])
        popped |= pops.size > 0
    # A clean cache with broken frames is repaired too: its pops, and nothing else, are replaced.
    active = config.denoise == "auto" and (sigma > denoise.NOISE_FLOOR * scale or popped)
    if not active and config.restore != "auto":
        return None, sample_shapes, dict(noise_level=sigma, denoise_rank=None, restore=config.restore), rigid_share
    lowrank = denoise.LowRankFrames.fit(sample, sigma, max_rank=config.subspace_max)
    denoised = [lowrank.denoise(part)[0] for part in parts]
    restore = config.restore
    if restore == "auto":
        restore, _ = denoise.choose_restore(
            [lowrank.coordinates(part) for part in denoised],
            steps=config.steps,
            tau=config.tau,
            scale=scale,
            noise_share=share,
            noise_cap=cap,
        )
    choices = dict(noise_level=sigma, denoise_rank=lowrank.rank if active else None, restore=restore)
    if not active:
        return None, sample_shapes, choices, rigid_share
    return lowrank, np.concatenate(denoised), choices, rigid_share


@dataclass(frozen=True, eq=False)
class _NoiseModel:
    """What the cleaning measures and chooses from a capture's data, beside its reduced model.

    Attributes
    ----------
    denoiser : mocapclean.flow.denoise.LowRankFrames or None
    choices : dict
        ``noise_level`` (in the capture's units), ``denoise_rank`` and ``restore`` (:func:`_denoiser`).
    rigid : tuple or None
        The rigid trajectory's smoothing (:func:`_rigid_smoothing`).
    """

    denoiser: object
    choices: dict
    rigid: tuple | None


#: The config values a noise model depends on; an asset's is used only by a config that agrees on them.
_NOISE_MODEL_CONFIG = ("denoise", "restore", "steps", "tau", "rigid", "rigid_strength", "subspace_max")


def _noise_model_config(config: CleanConfig) -> dict:
    """``config``'s values of :data:`_NOISE_MODEL_CONFIG`."""
    return {name: getattr(config, name) for name in _NOISE_MODEL_CONFIG}


def _noise_model(registrations, config: CleanConfig, topology: MeshTopology):
    """The noise model of registered captures of one mesh, and their denoised sample ``(S, n, 3)``."""
    sample = np.concatenate([r.sample_shapes for r in registrations])
    offsets = np.cumsum([0] + [len(r.sample_shapes) for r in registrations])
    runs = [slice(o + run.start, o + run.stop) for r, o in zip(registrations, offsets) for run in r.runs]
    denoiser, denoised, choices, rigid_noise = _denoiser(sample, runs, config, topology)
    return _NoiseModel(denoiser, choices, _rigid_smoothing(registrations, config, noise_share=rigid_noise)), denoised


def _noise_model_values(noise: _NoiseModel, reference: np.ndarray, config: CleanConfig) -> dict:
    """The noise model as :attr:`~mocapclean.reduce.model.ReducedModel.derived` values (arrays and JSON)."""
    values = dict(
        reference=reference,
        choices=noise.choices,
        rigid=None if noise.rigid is None else list(noise.rigid),
        config=_noise_model_config(config),
    )
    lowrank = noise.denoiser
    if lowrank is not None:
        values.update(
            denoiser_mean=lowrank.mean,
            denoiser_basis=lowrank.basis,
            denoiser_gains=lowrank.gains,
            denoiser=dict(sigma=lowrank.sigma, max_rank=lowrank.max_rank),
        )
    return values


def _asset_noise_model(model: CleanModel, config: CleanConfig) -> _NoiseModel | None:
    """The noise model of ``model``'s asset, or None where it has none for ``config``'s choices."""
    derived = {} if model.reduced is None else model.reduced.derived
    if "choices" not in derived or derived["config"] != _noise_model_config(config):
        return None
    denoiser = None
    if "denoiser" in derived:
        denoiser = denoise.LowRankFrames(
            derived["denoiser_mean"], derived["denoiser_basis"], derived["denoiser_gains"], **derived["denoiser"]
        )
    rigid_smoothing = None if derived["rigid"] is None else tuple(derived["rigid"])
    return _NoiseModel(denoiser, dict(derived["choices"]), rigid_smoothing)


def _asset_noise_message(prefix: str, derived: dict, config: CleanConfig, from_asset: bool) -> str:
    """The progress line that says where a clean with an asset takes its noise model from."""
    if from_asset:
        where = "the whole source capture" if derived.get("origin") == "source" else "the asset file"
        return f"{prefix}noise model, restoring force and rigid smoothing from {where}"
    if "config" not in derived:
        return f"{prefix}the asset file holds no noise model (prepared by an earlier version): derived from this shot"
    ours = _noise_model_config(config)
    differ = ", ".join(name for name, value in derived["config"].items() if value != ours[name])
    return (
        f"{prefix}the asset's noise model was derived for another {differ}: derived from this shot "
        "(prepare the asset with this config for shots that agree)"
    )


def derive_asset(captures, topology: MeshTopology, config: CleanConfig, *, label: str = ""):
    """The reduced model of captures of one mesh with all that cleaning derives from them once.

    Every capture is registered onto the first one's first frame; the noise model (denoiser,
    restoring force, rigid smoothing) and the reduced model are derived from their registered
    sample as :func:`clean_frames` derives them from one capture without an asset. Cleaning with
    the model's asset file (``mocapclean prepare``) then derives nothing of its own where the
    config agrees on :data:`_NOISE_MODEL_CONFIG`: one capture's frames come out the same with the
    asset prepared from it as without one, and the same in every shot or chunk cleaned with it.

    Parameters
    ----------
    captures : sequence of (T_c, n, 3) float arrays
    topology : MeshTopology
    config : CleanConfig
    label : str
        Prefix of error messages (the prim).

    Returns
    -------
    mocapclean.reduce.model.ReducedModel
        With :attr:`~mocapclean.reduce.model.ReducedModel.derived` holding the rigid reference and the noise model.
    """
    prefix = f"{label} " if label else ""
    reference = masses = None
    registrations = []
    for frames in captures:
        frames = np.asarray(frames, dtype=np.float64)
        if len(frames) < 3:
            raise InputError(f"{prefix}a capture of {len(frames)} frames: an asset needs captures of 3 frames or more")
        registration = _rigid_pass(
            _TimedReader(lambda start, stop, f=frames: f[start:stop], n_vertices=topology.n_vertices, prefix=prefix),
            _plan(len(frames), config),
            len(frames),
            topology,
            reference=reference,
            masses=masses,
            prefix=prefix,
        )
        reference, masses = registration.reference, registration.masses
        registrations.append(registration)
    if not registrations:
        raise InputError(f"{prefix}no capture to derive an asset from")
    noise, sample = _noise_model(registrations, config, topology)
    reduced = _capture_model(sample, topology, config)
    return dataclasses.replace(reduced, derived=_noise_model_values(noise, reference, config))


def clean_frames(
    read: Callable[[int, int], np.ndarray],
    times: np.ndarray,
    topology: MeshTopology,
    config: CleanConfig,
    *,
    solver: str = "reduced",
    asset=None,
    jobs: int | None = None,
    out_dtype=np.float64,
    progress=None,
    label: str = "",
    qa: str = "all",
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
    solver : {'reduced', 'full-order'}
    asset : path-like, binary file, ReducedModel, optional
        Asset file of the mesh (``mocapclean prepare``), or the model of :func:`derive_asset`: the
        reduced model and rigid reference are read from it (:func:`build_model`), before any
        frame is read, instead of derived from the capture.
    jobs : int, optional
        Worker processes for the windows; default ``config.jobs``. Results equal the serial run.
    out_dtype : numpy dtype
        Of the output buffer (float32 halves the memory of a long capture's output).
    progress : object, optional
        With ``advance(amount, message, seconds=None)`` and ``log(message)`` (e.g.
        :class:`mocapclean.cli.progress.Progress` over the frames of all meshes).
    label : str
        Prefix of progress and error messages (the prim).
    qa : {'all', 'sampled', 'none'}
        QA metrics measured (:data:`~mocapclean.config.QA_LEVELS`; the earlier ``'full'`` and
        ``'fast'`` are accepted); displacement and convergence are always measured.

    Returns
    -------
    CleanResult
    """
    times = np.asarray(times, dtype=np.float64)
    n_frames = times.size
    if times.ndim != 1 or n_frames < 3:
        raise InputError(f"{label or 'mesh'}: cleaning needs at least 3 frames, got {n_frames}")
    solver = canonical_choice("solver", solver, SOLVERS, SOLVER_ALIASES)
    qa = canonical_choice("qa", qa, QA_LEVELS, QA_LEVEL_ALIASES)
    jobs = config.jobs if jobs is None else int(jobs)
    plan = _plan(n_frames, config)
    prefix = f"{label} " if label else ""
    reader = _TimedReader(read, n_vertices=topology.n_vertices, prefix=prefix)

    clock = time.perf_counter()
    # An asset is checked against the mesh before the capture is read, and fixes the reference.
    model = None if asset is None else build_model(None, topology, config, solver=solver, asset=asset, label=label)
    registration = _rigid_pass(
        reader,
        plan,
        n_frames,
        topology,
        reference=None if model is None else model.reference,
        masses=None if model is None else model.masses,
        prefix=prefix,
    )
    prepared = _model_pass(
        registration, times, topology, config, model=model, solver=solver, progress=progress, prefix=prefix
    )
    prepare_s = time.perf_counter() - clock - reader.seconds
    if progress is not None:
        progress.log(_model_message(prefix, n_frames, len(plan), prepared.solver, prepared.model))

    clock = time.perf_counter()
    output = _FlowOutput(
        plan, n_frames, topology, prepared.regions, len(prepared.region_names), out_dtype=out_dtype, qa=qa
    )
    _flow_pass(reader, plan, registration, prepared, output, jobs=jobs, times=times, progress=progress, prefix=prefix)
    flow_s = time.perf_counter() - clock - output.qa_seconds

    clock = time.perf_counter()
    metrics_out = _output_metrics(
        output.points,
        plan,
        times,
        topology,
        prepared.regions,
        len(prepared.region_names),
        qa=qa,
        progress=progress,
        prefix=prefix,
    )
    qa_s = output.qa_seconds + time.perf_counter() - clock
    return CleanResult(
        **{name: getattr(output, name) for name in _FLOW_OUTPUT_FIELDS},
        metrics_out=metrics_out,
        bbox_diagonal=registration.diagonal,
        regions=prepared.regions,
        region_names=prepared.region_names,
        qa=qa,
        model=prepared.model,
        n_windows=len(plan),
        timings=dict(read_s=reader.seconds, prepare_s=prepare_s, flow_s=flow_s, qa_s=qa_s),
        choices={
            **prepared.choices,
            "pops": np.flatnonzero(output.popped).tolist(),
            "fallback_frames": np.flatnonzero(output.solved_again).tolist(),
        },
    )


class _TimedReader:
    """``read(start, stop)`` checked for its shape ``(stop - start, n, 3)``; ``seconds`` adds up its time."""

    def __init__(self, read: Callable[[int, int], np.ndarray], *, n_vertices: int, prefix: str):
        self._read, self._n_vertices, self._prefix = read, n_vertices, prefix
        self.seconds = 0.0

    def __call__(self, start: int, stop: int) -> np.ndarray:
        clock = time.perf_counter()
        frames = np.asarray(self._read(start, stop), dtype=np.float64)
        expected = (stop - start, self._n_vertices, 3)
        if frames.shape != expected:
            raise InputError(f"{self._prefix}frames {start}..{stop - 1}: expected shape {expected}, got {frames.shape}")
        self.seconds += time.perf_counter() - clock
        return frames


@dataclass(frozen=True, eq=False)
class _Registration:
    """What the rigid pass measures over the whole capture.

    Attributes
    ----------
    rotations : (T, 3, 3) float64
    translations : (T, 3) float64
        Each frame's best-fit rigid transform onto ``reference``.
    reference : (n, 3) float64
    masses : (n,) float64
        Vertex weights of the fit.
    sample_shapes : (S, n, 3) float64
        Registered shapes of the frames :func:`_sample` picks.
    runs : list of slice
        The runs of consecutive frames in ``sample_shapes``.
    diagonal : float
        Bounding-box diagonal of the input over all frames.
    static : bool
        Whether the registered shapes differ by no more than :data:`STATIC_TOLERANCE` or the
        float32 rounding of the coordinates.
    kept : (T, n, 3) float64 or None
        The frames where they fit one window (a capture that fits one window is read once).
    """

    rotations: np.ndarray
    translations: np.ndarray
    reference: np.ndarray
    masses: np.ndarray
    sample_shapes: np.ndarray
    runs: list
    diagonal: float
    static: bool
    kept: np.ndarray | None


def _rigid_pass(
    reader, plan, n_frames: int, topology: MeshTopology, *, reference=None, masses=None, prefix: str
) -> _Registration:
    """Register every frame onto ``reference`` (with its ``masses``; default the first frame), window by window."""
    sample, runs = _sample(n_frames)
    rotations, translations = np.empty((n_frames, 3, 3)), np.empty((n_frames, 3))
    sample_shapes = np.empty((sample.size, topology.n_vertices, 3))
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    deformation, magnitude, first_shape = 0.0, 0.0, None
    for w in plan:
        frames = reader(*w.read)
        if reference is None:
            reference = frames[0]
            # Checked before the masses, which coincident points make infinite.
            if not np.ptp(reference, axis=0).any():
                raise InputError(f"{prefix}the mesh has no extent (all points coincide) at its first frame")
            masses = _registration_masses(reference, topology)
        split = rigid.split_rigid(frames, masses=masses, reference=reference)
        first_shape = split.shapes[0] if first_shape is None else first_shape
        deformation = max(deformation, float(np.abs(split.shapes - first_shape).max()))
        magnitude = max(magnitude, float(np.abs(frames).max()))
        rotations[w.read_slice], translations[w.read_slice] = split.rotations, split.translations
        inside = (sample >= w.read[0]) & (sample < w.read[1])
        sample_shapes[inside] = split.shapes[sample[inside] - w.read[0]]
        low, high = np.minimum(low, frames.min(axis=(0, 1))), np.maximum(high, frames.max(axis=(0, 1)))
    diagonal = float(np.linalg.norm(high - low))
    if not diagonal > 0:
        raise InputError(f"{prefix}the mesh has no extent (all points coincide)")
    return _Registration(
        rotations=rotations,
        translations=translations,
        reference=reference,
        masses=masses,
        sample_shapes=sample_shapes,
        runs=runs,
        diagonal=diagonal,
        static=deformation <= max(STATIC_TOLERANCE * diagonal, 8 * np.finfo(np.float32).eps * magnitude),
        kept=frames if len(plan) == 1 else None,
    )


@dataclass(frozen=True, eq=False)
class _Preparation:
    """What the flow pass needs beyond the frames.

    Attributes
    ----------
    model : CleanModel
    config : CleanConfig
        The configuration the windows flow with (``steps = 0`` where the shapes do not deform).
    solver : {'reduced', 'full-order'}
        The solver asked for, or 'full-order' where the shapes do not deform.
    rotations, translations : (T, 3, 3), (T, 3) float64
        The smoothed rigid trajectory the flowed shapes are recombined with.
    restore : (T,) float64
        Restoring force of every frame, the capture's ends included.
    exact : (T,) bool
        Frames kept exactly as they are (pinned keys, ends fixed by a restoring force of 0).
    regions : (n,) int64
    region_names : tuple of str
    choices : dict
        What was measured and chosen from the data (:attr:`CleanResult.choices` but the frame lists).
    """

    model: CleanModel
    config: CleanConfig
    solver: str
    rotations: np.ndarray
    translations: np.ndarray
    restore: np.ndarray
    exact: np.ndarray
    regions: np.ndarray
    region_names: tuple
    choices: dict


def _model_pass(
    registration: _Registration,
    times: np.ndarray,
    topology: MeshTopology,
    config: CleanConfig,
    *,
    model: CleanModel | None,
    solver: str,
    progress,
    prefix: str,
) -> _Preparation:
    """Denoiser, rigid channel, restoring forces and the shared model, from the rigid pass.

    An asset prepared with its noise model (:func:`derive_asset`) for this config's choices gives
    them all, so that every shot cleaned with it derives nothing of its own; otherwise they are
    derived from the capture's registered sample.
    """
    noise = None if model is None else _asset_noise_model(model, config)
    from_asset = noise is not None
    if progress is not None and model is not None and model.reduced is not None:
        progress.log(_asset_noise_message(prefix, model.reduced.derived, config, from_asset))
    sample_shapes = None  # the denoised sample, which only a model built here needs
    if noise is None:
        noise, sample_shapes = _noise_model([registration], config, topology)
    denoiser, choices = noise.denoiser, noise.choices
    restore, exact, held = _restoring_forces(times, config, chosen=choices["restore"], denoised=denoiser is not None)
    rotations, translations, rigid_choices = _rigid_channel(registration, noise.rigid, held=held)
    if registration.static:
        # The shapes differ by rounding of the cache's float32 points only: there is no deformation
        # to smooth (and no subspace to build); the rigid channel is still smoothed.
        config, solver = dataclasses.replace(config, steps=0), "full-order"
        if progress is not None:
            progress.log(f"{prefix}the shapes do not deform beyond rounding: only the rigid motion is cleaned")
    if model is None:
        model = build_model(
            sample_shapes, topology, config, reference=registration.reference, masses=registration.masses, solver=solver
        )
    regions, region_names = mesh_regions(topology, registration.reference)
    return _Preparation(
        model=dataclasses.replace(model, denoiser=denoiser),
        config=config,
        solver=solver,
        rotations=rotations,
        translations=translations,
        restore=restore,
        exact=exact,
        regions=regions,
        region_names=region_names,
        choices={
            **choices,
            "noise_level": choices["noise_level"] / registration.diagonal,
            **rigid_choices,
            "noise_model": model.reduced.derived.get("origin", "asset") if from_asset else "capture",
        },
    )


def _restoring_forces(times: np.ndarray, config: CleanConfig, *, chosen: float, denoised: bool):
    """Restoring force of every frame ``(T,)``, the frames kept exactly and those holding their rigid placement.

    ``chosen`` is the restoring force of unpinned frames (``config.restore`` or the value chosen
    from the data); ``denoised`` whether the flow averages denoised frames.
    """
    restore = restore_per_frame(times, config, restore=chosen)
    # The capture's ends have one neighbour: a free end lags toward it. Denoised ends are held at
    # their denoised frames; otherwise an end is free where its restoring force is positive.
    ends = restore[[0, -1]]
    restore[[0, -1]] = np.where((ends > 0.0) & (not denoised), ends, 1.0)
    # Pinned keys and frames of a restoring force of 1 asked for (a restoring force of 1 chosen
    # from the data is no pin) keep their rigid placement and are kept exactly as they are, as are
    # ends fixed by a restoring force of 0.
    asked = 0.0 if config.restore == "auto" else config.restore
    held = restore_per_frame(times, config, restore=asked) >= 1.0
    exact = held.copy()
    exact[[0, -1]] |= ends == 0.0
    return restore, exact, held


def _rigid_smoothing(registrations, config: CleanConfig, *, noise_share: float):
    """The rigid trajectory's smoothing ``(strength, degree, share)``, or None where it is kept (``config.rigid``).

    ``'auto'`` chooses the strength of least risk summed over the trajectories of ``registrations``
    (captures of one mesh); ``noise_share`` scales their noise estimates (:func:`_denoiser`).
    """
    if config.rigid != "smooth":
        return None
    if config.rigid_strength != "auto":
        return float(config.rigid_strength), 1, 1.0
    reference, masses = registrations[0].reference, registrations[0].masses
    radius = float(np.sqrt(np.average(np.sum((reference - reference.mean(axis=0)) ** 2, axis=1), weights=masses)))
    risks = sum(
        denoise.choose_rigid_strength(r.rotations, r.translations, radius=radius, noise_share=noise_share)[1]
        for r in registrations
    )
    return float(denoise.RIGID_CANDIDATES[int(np.argmin(risks))]), denoise.RIGID_DEGREE, denoise.smoothing_share(risks)


def _rigid_channel(registration: _Registration, smoothing, *, held: np.ndarray):
    """The rigid trajectory of the output: smoothed by ``smoothing`` (:func:`_rigid_smoothing`) or kept
    where it is None, and ``held`` frames kept.

    Returns rotations ``(T, 3, 3)``, translations ``(T, 3)`` and the choices ``rigid_strength`` and
    ``rigid_share`` (None where the trajectory is kept).
    """
    rotations, translations = registration.rotations, registration.translations
    if smoothing is None:
        return rotations, translations, dict(rigid_strength=None, rigid_share=None)
    strength, degree, share = smoothing
    smooth_r, smooth_t = rigid.smooth_rigid(rotations, translations, strength=strength, degree=degree, share=share)
    smooth_r[held], smooth_t[held] = rotations[held], translations[held]
    return smooth_r, smooth_t, dict(rigid_strength=strength, rigid_share=share)


def _model_message(prefix: str, n_frames: int, n_windows: int, solver: str, model: CleanModel) -> str:
    """The progress line that says how the capture is cleaned."""
    message = f"{prefix}{n_frames} frames, {n_windows} window{'s' if n_windows != 1 else ''}, {solver} solver"
    if not model.ghost:
        return message
    cubature = f"{model.n_cubature_elements} cubature elements, " if model.n_cubature_elements else ""
    return f"{message} ({model.n_ghost_vertices} ghost vertices, {cubature}subspace {model.subspace_size})"


def _window_task(window, frames: np.ndarray, registration: _Registration, prepared: _Preparation) -> _WindowTask:
    """The flow inputs of one window of read frames ``(T_w, n, 3)``."""
    s = window.read_slice
    shapes = (frames - registration.translations[s][:, None, :]) @ registration.rotations[s]
    restore = prepared.restore[s].copy()
    # Interior window borders are held at the input (border rule of flow.windows).
    if window.read[0] > 0:
        restore[0] = 1.0
    if window.read[1] < len(prepared.restore):
        restore[-1] = 1.0
    return _WindowTask(
        window.index, shapes, restore, prepared.rotations[s], prepared.translations[s], prepared.exact[s]
    )


def _flowed_windows(reader, plan, registration: _Registration, prepared: _Preparation, *, jobs: int):
    """Yield ``(window, frames, result)`` of every window in plan order, flowed serially or by ``jobs`` workers."""
    model, config = prepared.model, prepared.config
    if jobs <= 1 or len(plan) == 1:
        for w in plan:
            frames = registration.kept if registration.kept is not None else reader(*w.read)
            yield w, frames, _flow_window(_window_task(w, frames, registration, prepared), model, config)
        return
    with concurrent.futures.ProcessPoolExecutor(
        max_workers=jobs, initializer=_init_worker, initargs=(model, config, os.getpid())
    ) as pool:
        inflight = []
        for w in plan:
            frames = reader(*w.read)
            inflight.append((w, frames, pool.submit(_worker_flow, _window_task(w, frames, registration, prepared))))
            # At most ``jobs`` windows in flight plus the one being read: bounded memory, and
            # results are taken in window order, so stitching is the same as serial.
            while len(inflight) > jobs or (w is plan[-1] and inflight):
                done_w, done_frames, future = inflight.pop(0)
                yield done_w, done_frames, future.result()


def _flow_pass(reader, plan, registration, prepared, output: _FlowOutput, *, jobs: int, times, progress, prefix: str):
    """Flow every window into ``output``, reporting each window's frames to ``progress``."""
    last = time.perf_counter()
    # Closed on an error too, so that the worker pool shuts down before the error propagates.
    with contextlib.closing(_flowed_windows(reader, plan, registration, prepared, jobs=jobs)) as flowed:
        for w, frames, result in flowed:
            output.add(w, frames, result)
            if progress is not None:
                now = time.perf_counter()
                progress.advance(
                    w.emit[1] - w.emit[0],
                    f"{prefix}window {w.index + 1}/{len(plan)} frames {times[w.read[0]]:g}-{times[w.read[1] - 1]:g}",
                    seconds=now - last,
                )
                last = now


#: The fields of a :class:`CleanResult` that the flow pass fills frame by frame, as :class:`_FlowOutput` names them.
_FLOW_OUTPUT_FIELDS = ("points", "converged", "metrics_in", "displacement_rms", "displacement_max", "frame_diagonals")


class _FlowOutput:
    """The flow pass's output, stitched and measured frame range by frame range as windows come in.

    Attributes
    ----------
    points : (T, n, 3) array of ``out_dtype``
    converged, popped, solved_again : (T,) bool
        Per frame: every contributing window converged; a contributing window replaced it as a
        pop; the fallback solver of a contributing window solved it.
    displacement_rms, displacement_max, frame_diagonals : (T,) float64
    metrics_in : FrameMetrics
    qa_seconds : float
        Time spent measuring.
    """

    def __init__(self, plan, n_frames: int, topology: MeshTopology, regions, n_regions: int, *, out_dtype, qa: str):
        self._plan, self._topology, self._regions, self._qa = plan, topology, regions, qa
        self._pending: dict[int, np.ndarray] = {}  # window index -> its flowed points
        self.points = np.empty((n_frames, topology.n_vertices, 3), dtype=out_dtype)
        self.converged = np.ones(n_frames, dtype=bool)
        self.popped, self.solved_again = np.zeros(n_frames, dtype=bool), np.zeros(n_frames, dtype=bool)
        self.displacement_rms, self.displacement_max = np.empty(n_frames), np.empty(n_frames)
        self.frame_diagonals = np.empty(n_frames)
        self.metrics_in = FrameMetrics.unmeasured(n_frames, n_regions)
        self.qa_seconds = 0.0

    def add(self, w, frames: np.ndarray, result) -> None:
        """Take window ``w``'s result (:func:`_flow_window`) on its read ``frames``; stitch what is final."""
        points, ok, pops, rescued = result
        self._pending[w.index] = points
        contributes = w.weights > 0
        self.converged[w.read_slice][contributes] &= ok[contributes]
        self.popped[w.read[0] + pops[contributes[pops]]] = True
        self.solved_again[w.read[0] + rescued[contributes[rescued]]] = True
        a, b = w.emit
        if a == b:
            return
        done = sorted(self._pending)
        stitched = windows.stitch([self._plan[k] for k in done], [self._pending[k] for k in done], frames=(a, b))
        source = frames[a - w.read[0] : b - w.read[0]]
        # Vertices of no face carry no energy: they stay exactly as read, rigid motion included.
        loose = self._topology.unreferenced
        stitched[:, loose] = source[:, loose]
        self.points[a:b] = stitched
        clock = time.perf_counter()
        self._measure(w, frames, source)
        self.qa_seconds += time.perf_counter() - clock
        # Windows that no later emitted frame reads are no longer needed.
        for k in [k for k in self._pending if self._plan[k].read[1] <= b]:
            del self._pending[k]

    def _measure(self, w, frames: np.ndarray, source: np.ndarray) -> None:
        a, b = w.emit
        moved = self.points[a:b] - source
        # einsum: norm over a trailing axis of 3 is many times slower for a whole window.
        delta = np.sqrt(np.einsum("tnc,tnc->tn", moved, moved))
        self.displacement_rms[a:b], self.displacement_max[a:b] = np.sqrt(np.mean(delta**2, axis=1)), delta.max(axis=1)
        self.frame_diagonals[a:b] = np.linalg.norm(source.max(axis=1) - source.min(axis=1), axis=1)
        if self._qa != "none":
            n_frames = len(self.points)
            part = _emitted_metrics(frames, w, n_frames, self._topology, self._regions, offset=w.read[0], qa=self._qa)
            _store(self.metrics_in, a, part)


def _emitted_metrics(points, window, n_frames: int, topology, regions, *, offset: int, qa: str) -> FrameMetrics:
    """The metrics of ``window``'s emitted frames, from ``points`` holding the capture's frames from ``offset`` on."""
    a, b = window.emit
    lo, hi = max(a - 1, 0), min(b + 1, n_frames)
    return curve_metrics(
        points[lo - offset : hi - offset],
        topology,
        first=a,
        stop=b,
        n_frames=n_frames,
        regions=regions,
        stride=SAMPLED_STRIDE if qa == "sampled" else 1,
    )


def _output_metrics(points, plan, times, topology, regions, n_regions: int, *, qa: str, progress, prefix: str):
    """The output's :class:`FrameMetrics`, batched by window (each frame's neighbours are final only now)."""
    metrics = FrameMetrics.unmeasured(len(times), n_regions)
    emitting = [w for w in plan if w.emit[0] < w.emit[1]] if qa != "none" else []
    clock = time.perf_counter()
    for k, w in enumerate(emitting):
        _store(metrics, w.emit[0], _emitted_metrics(points, w, len(times), topology, regions, offset=0, qa=qa))
        if progress is not None:
            a, b = w.emit
            elapsed = time.perf_counter() - clock
            progress.log(
                f"{prefix}QA output metrics ({qa}): frames {times[a]:g}-{times[b - 1]:g}, window {k + 1}/"
                f"{len(emitting)} in {elapsed:.1f}s, ETA {elapsed / (k + 1) * (len(emitting) - k - 1):.0f}s"
            )
    return metrics


def _store(metrics: FrameMetrics, start: int, part: FrameMetrics) -> None:
    """Copy the metrics of frames ``start .. start + len(part) - 1`` into ``metrics``."""
    for name in ("energy", "energy_back", "gradient_norm", "jitter", "region_jitter"):
        getattr(metrics, name)[start : start + len(part.energy)] = getattr(part, name)


def clean_curve(
    points: np.ndarray,
    topology: MeshTopology,
    config: CleanConfig,
    *,
    times: np.ndarray | None = None,
    solver: str = "reduced",
    jobs: int | None = None,
    progress=None,
    asset=None,
    qa: str = "all",
) -> CleanResult:
    """Clean a mesh animation held in memory (same computation as the CLI's windowed run).

    Parameters
    ----------
    points : (T, n, 3) float array, T >= 3
        The frames.
    topology : MeshTopology
    config : CleanConfig
    times : (T,) float64, optional
        Time codes (for ``pin_frames``); default ``0 .. T - 1``.
    solver : {'reduced', 'full-order'}
    jobs : int, optional
        Worker processes; default ``config.jobs``.
    progress : object, optional
        See :func:`clean_frames`.
    asset : path-like, binary file, ReducedModel, optional
        See :func:`clean_frames`.
    qa : {'all', 'sampled', 'none'}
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
    return clean_frames(
        lambda a, b: points[a:b],
        times,
        topology,
        config,
        solver=solver,
        jobs=jobs,
        progress=progress,
        asset=asset,
        qa=qa,
    )
