r"""Discrete geodesics in shape space, the limits of the smoothing flow, coarse to fine in time.

Brandt et al. 2016, sections 5-6.

A discrete geodesic :math:`(x_0, \dots, x_m)` between fixed ends minimizes the energy (4),
:math:`\sum_i E(x_{i-1}, x_i) + E(x_i, x_{i-1})`; its interior shapes are stationary points of the
smoothing flow (2) (Lemma 1). Following section 6, starting from the two end shapes, two steps
alternate until the curve has the requested number of shapes:

1. refine: insert two (``insert``, default 2) or three shapes between every pair of successive
   shapes (fewer at the coarsest level, so that any count is reached exactly), initialized by the
   rotation-aware blend of the pair (:func:`_blend_refine`);
2. solve for the flow's fixed point until the squared norm of the reduced *stationarity
   residual* is below ``tolerance`` (1e-8) times the degrees of freedom (reduced coordinates
   times interior shapes).

The residual is the left-hand side of the flow's fixed-point equation: for the symmetric
averaging (1) it is the gradient (3) of (4); for the asymmetric averaging (10) it is
:math:`\partial_2 E(x_{i-1}, x_i) + \partial_2 E(x_{i+1}, x_i)`, whose zeros are the limits of that
flow (the (10)-geodesics of Table 2; the gradient of (4) itself does not vanish there).

Step 2 is, by default (``method='newton'``), a curve-wide Newton iteration on that residual
(:mod:`mocapclean.geodesic.newton`; the asymmetric residual of a reduced solve and its exact Jacobian
are evaluated by :mod:`mocapclean.geodesic.reduced`): the flow is a Jacobi-like iteration (each step averages every
shape from its neighbours' previous positions) and needs tens to hundreds of steps per level,
where the coupled iteration needs tens of cheap ones. ``method='flow'`` runs the flow itself: the
reference that the tests compare the Newton iteration's limit with. There several geodesics of
the same mesh (:func:`geodesics`) are concatenated into one curve of the flow, with the end shapes
pinned by a restoring force of 1, and a converged curve is pinned as a whole.

Shapes vary in one shared reduced space (:mod:`mocapclean.geodesic.subspace`; no per-frame
augmentation, since the shapes change with every refinement), on the full mesh's elements, or at
full order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocapclean.config import DEFAULT_GHOST_VERTICES, ENERGIES, ENERGY_ALIASES, canonical_choice
from mocapclean.energy import (
    DEFAULT_MATERIAL,
    MeshTopology,
    ShellsMaterial,
    combine_targets,
    features_energy,
    rest_targets,
    shells_energy,
    shells_rest_gradient,
    targets_gradient,
)
from mocapclean.errors import InputError
from mocapclean.parallel import thread_map

#: With ``energy='auto'``, meshes of more vertices are solved on a ghost mesh.
GHOST_ABOVE = 5000

__all__ = [
    "GeodesicResult",
    "geodesic",
    "geodesics",
    "refinement_levels",
    "resolved_energy",
    "path_energy_and_length",
    "registered_error",
]


@dataclass(frozen=True)
class GeodesicResult:
    r"""Discrete geodesics and how they were computed.

    Attributes
    ----------
    points : (G, N, n, 3) float64 array
        The geodesics, N shapes each (end shapes exactly the inputs), the in-betweens rigidly
        placed if asked (``placed``).
    energy : (G,) float64 array
        Energy (4) of each geodesic on the full mesh.
    length : (G,) float64 array
        Length :math:`\sum_i \sqrt{E(x_{i-1}, x_i) + E(x_i, x_{i-1})}` (:func:`path_energy_and_length`).
    levels : tuple of int
        Shapes per curve at each refinement level (the last is N).
    steps : tuple of int
        Flow steps run at each level.
    energy_history : list of (s + 1,) float64 arrays
        Per level, the summed energy (4) of all curves on the solver's evaluation mesh before the
        level's first step and after every step.
    residual_history : list of (s + 1,) float64 arrays
        Per level, the largest ratio over the curves of the squared residual norm to the degrees
        of freedom, before the first step and after every step.
    converged : (G,) bool array
        Whether each curve met the stopping rule at every level.
    dim : int
        Reduced dimension (``3 n`` at full order).
    cubature : Cubature or None
        The cubature elements the solver evaluated (``energy='cubature'``), or None.
    ghost : GhostMesh or None
        The ghost mesh the solver evaluated (``energy='ghost'``), or None.
    """

    points: np.ndarray
    energy: np.ndarray
    length: np.ndarray
    levels: tuple
    steps: tuple
    energy_history: list
    residual_history: list
    converged: np.ndarray
    dim: int
    cubature: object = None
    ghost: object = None

    @property
    def evaluation(self) -> str:
        """The elements the solver evaluated: ``'fine'`` (all of the mesh's), ``'ghost'`` or ``'cubature'``."""
        return "cubature" if self.cubature is not None else "ghost" if self.ghost is not None else "fine"


def refinement_levels(shapes: int, *, insert: int = 3) -> list:
    """Splits of every segment at each refinement level, coarse to fine.

    Parameters
    ----------
    shapes : int
        Shapes of the final curve, at least 2.
    insert : int
        Most shapes inserted between two successive shapes per level (the paper: two or three).

    Returns
    -------
    list of (S,) int64 arrays
        For each level, into how many segments each segment of the previous level is split (1 to
        ``insert + 1``, as even as possible); the first level refines the single segment between
        the ends. Empty for ``shapes == 2``.
    """
    if shapes < 2:
        raise InputError(f"a geodesic needs at least 2 shapes, got {shapes}")
    if insert < 1:
        raise InputError(f"insert at least 1 shape per level, got {insert}")
    counts = [shapes - 1]
    while counts[-1] > 1:
        counts.append(-(-counts[-1] // (insert + 1)))
    counts = counts[::-1]
    splits = []
    for coarse, fine in zip(counts[:-1], counts[1:]):
        base, extra = divmod(fine, coarse)
        # Segments of the middle get the extra split: symmetric in time.
        order = np.argsort(np.abs(np.arange(coarse) - (coarse - 1) / 2), kind="stable")
        split = np.full(coarse, base, dtype=np.int64)
        split[order[:extra]] += 1
        splits.append(split)
    return splits


def _refine(states: np.ndarray, split: np.ndarray) -> np.ndarray:
    """Linear interpolation of states ``(G, S + 1, ...)``, splitting segment ``j`` into ``split[j]``."""
    segment = np.repeat(np.arange(len(split)), split)
    fraction = (np.arange(segment.size) - np.repeat(np.cumsum(split) - split, split)) / np.repeat(split, split)
    fraction = fraction.reshape((1, -1) + (1,) * (states.ndim - 2))
    inner = (1.0 - fraction) * states[:, segment] + fraction * states[:, segment + 1]
    return np.concatenate([inner, states[:, -1:]], axis=1)


#: Vertex positions per chunk of :func:`path_energy_and_length`.
_LENGTH_CHUNK = 1 << 20


def resolved_energy(energy: str, n_vertices: int) -> str:
    """``energy`` (:data:`~mocapclean.config.ENERGIES` or an earlier spelling) with ``'auto'`` resolved:
    ``'ghost'`` above :data:`GHOST_ABOVE` vertices, ``'fine'`` below."""
    energy = canonical_choice("energy", energy, ENERGIES, ENERGY_ALIASES)
    if energy == "auto":
        return "ghost" if n_vertices > GHOST_ABOVE else "fine"
    return energy


def path_energy_and_length(points: np.ndarray, topology: MeshTopology, *, material: ShellsMaterial = DEFAULT_MATERIAL):
    r"""Path energy (4), :math:`\sum_i E(x_{i-1}, x_i) + E(x_i, x_{i-1})`, and length of curves ``(..., N, n, 3)``.

    The length is :math:`\sum_i \sqrt{E(x_{i-1}, x_i) + E(x_i, x_{i-1})}`: ``E(x, y)`` is a
    second-order approximation of half the squared Riemannian distance, so the summands
    approximate the segments' lengths and the sum converges as the curve is refined (Figure 6),
    while the energy (4) of a geodesic falls like ``length^2 / (N - 1)``.

    Returns
    -------
    energy, length : (...) float64 arrays
    """
    points = np.asarray(points, dtype=np.float64)
    shape, N = points.shape[:-3], points.shape[-3]
    curves = points.reshape((-1,) + points.shape[-3:])
    # Every shape's features once (E(x, y) needs only those of x and y), in chunks of about
    # _LENGTH_CHUNK vertex positions: those of a long curve on a large mesh would not fit in memory.
    # The chunks run on threads (numpy releases the GIL in its array loops).
    step = max(1, _LENGTH_CHUNK // max(points.shape[-2], 1))
    both = np.empty((len(curves), N - 1))

    def segments(chunk):
        c, s = chunk
        own = rest_targets(curves[c, s : s + step + 1], topology.elements, material)
        before, after = own.take(slice(None, -1)), own.take(slice(1, None))
        both[c, s : s + step] = features_energy(before, after) + features_energy(after, before)

    thread_map(segments, [(c, s) for c in range(len(curves)) for s in range(0, N - 1, step)])
    both = both.reshape(shape + (N - 1,))
    return both.sum(-1), np.sqrt(np.maximum(both, 0.0)).sum(-1)


def registered_error(points: np.ndarray, reference: np.ndarray, masses: np.ndarray) -> float:
    """Relative L2 difference of two curves ``(N, n, 3)`` after a best rigid fit of each shape (Table 2).

    Each shape of ``points`` is rigidly fitted (mass-weighted) to its counterpart in ``reference``;
    the result is ``|points - reference| / |reference|`` over all shapes as one vector.
    """
    from mocapclean.linalg import rigid_fit

    points = np.asarray(points, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if points.shape != reference.shape or points.ndim != 3:
        raise InputError(f"curves must have the same shape (N, n, 3), got {points.shape} and {reference.shape}")
    R, t = rigid_fit(points, reference, masses)
    fitted = np.einsum("tab,tnb->tna", R, points) + t[:, None, :]
    return float(np.linalg.norm(fitted - reference) / np.linalg.norm(reference))


def _residuals(positions, interior, elements, material, symmetric):
    """Fixed-point residuals ``(B, m, 3)`` of the flow at frames ``interior`` of a concatenated curve."""
    neighbours = np.stack([interior - 1, interior + 1], axis=1)
    # sum_j d2 E(x_j, x_i) over both neighbours j: one combined energy of x_i.
    targets = combine_targets(rest_targets(positions[neighbours], elements, material), np.ones(neighbours.shape))
    grad = targets_gradient(positions[interior], elements, targets)
    if symmetric:
        grad = grad + shells_rest_gradient(positions[interior][:, None], positions[neighbours], elements, material).sum(
            1
        )
    return grad


def _checked_ends(firsts, lasts, n: int):
    """End shapes ``(G, n, 3)`` as float64 arrays, checked."""
    firsts = np.asarray(firsts, dtype=np.float64)
    lasts = np.asarray(lasts, dtype=np.float64)
    if firsts.ndim != 3 or firsts.shape[1:] != (n, 3) or lasts.shape != firsts.shape:
        raise InputError(f"end shapes must be (G, {n}, 3) arrays of equal shape, got {firsts.shape} and {lasts.shape}")
    if not (np.isfinite(firsts).all() and np.isfinite(lasts).all()):
        raise InputError("end shapes contain NaN or infinite coordinates")
    return firsts, lasts


def _check_options(averaging, method, ghost_vertices, tau, newton_iterations, max_iterations, tolerance, max_steps):
    """Refuse options of :func:`geodesics` out of their ranges."""
    if averaging not in ("asymmetric", "symmetric"):
        raise InputError(f"averaging must be 'asymmetric' or 'symmetric', not {averaging!r}")
    if method not in ("newton", "flow"):
        raise InputError(f"method must be 'newton' or 'flow', not {method!r}")
    if ghost_vertices < 4:
        raise InputError(f"a ghost mesh needs at least 4 vertices, got {ghost_vertices}")
    if not 0.0 < tau <= 1.0:
        raise InputError(f"tau must lie in (0, 1], got {tau}")
    if newton_iterations < 1 or max_iterations < 1:
        raise InputError(
            f"newton_iterations and max_iterations must be at least 1, got {newton_iterations} and {max_iterations}"
        )
    if tolerance <= 0 or max_steps < 1:
        raise InputError(f"tolerance must be positive and max_steps at least 1, got {tolerance} and {max_steps}")


def _end_states(firsts, lasts, basis) -> np.ndarray:
    """States ``(G, 2, d)`` of the end shapes: their coordinates (no basis) or reduced coordinates,
    which must reproduce them."""
    G = len(firsts)
    if basis is None:
        return np.stack([firsts, lasts], axis=1).reshape(G, 2, -1)
    ends = np.concatenate([firsts, lasts])
    states = basis.encode(ends)
    miss = np.linalg.norm(basis.decode(states) - ends, axis=(1, 2))
    scale = np.linalg.norm(np.ptp(basis.reference, axis=0)) * np.sqrt(firsts.shape[1])
    if miss.max() > 1e-8 * scale:
        raise InputError(f"an end shape lies outside the reduced space (distance {miss.max():.3g})")
    return np.stack([states[:G], states[G:]], axis=1)


def _ghost(energy: str, ghost, reference: np.ndarray, topology: MeshTopology, ghost_vertices: int):
    """The ghost mesh a solve evaluates (``ghost``, or one built on ``reference``), or None."""
    if energy != "ghost":
        return None
    if ghost is None:
        from mocapclean.reduce.ghost import ghost_mesh

        ghost = ghost_mesh(reference, topology, target_vertices=ghost_vertices)
    return ghost


def geodesics(
    firsts: np.ndarray,
    lasts: np.ndarray,
    *,
    topology: MeshTopology,
    shapes: int,
    basis=None,
    full_order: bool = False,
    method: str = "newton",
    averaging: str = "asymmetric",
    insert: int = 2,
    tolerance: float = 1e-8,
    max_iterations: int = 50,
    tau: float = 1.0,
    max_steps: int = 500,
    newton_iterations: int = 4,
    energy: str = "auto",
    cubature=None,
    ghost=None,
    ghost_vertices: int = DEFAULT_GHOST_VERTICES,
    placed: bool = False,
    material: ShellsMaterial = DEFAULT_MATERIAL,
) -> GeodesicResult:
    """Discrete geodesics from ``firsts[g]`` to ``lasts[g]``, all with ``shapes`` shapes.

    Parameters
    ----------
    firsts, lasts : (G, n, 3) float64 arrays
        End shapes of the G geodesics (one mesh).
    topology : MeshTopology
    shapes : int
        Shapes per geodesic, ends included (at least 2).
    basis : Subspace, optional
        Shared reduced space; every end shape must lie in it (default: built from ``firsts[0]``
        and ``lasts[0]`` when G is 1). Ignored with ``full_order``.
    full_order : bool
        Solve on the full mesh coordinates (the oracle).
    method : {'newton', 'flow'}
        ``'newton'``: solve each level's fixed-point equations of the flow directly, by the
        curve-wide Gauss-Newton iteration of :mod:`mocapclean.geodesic.newton` (default; a few
        iterations per level). ``'flow'``: run the smoothing flow (2) itself until the stopping
        rule holds (tens to hundreds of steps per level; kept as the reference the Newton
        iteration is tested against).
    averaging : {'asymmetric', 'symmetric'}
        Elastic averaging (10) or (1): which fixed points (geodesics) are computed.
    insert : int
        Most shapes inserted between successive shapes per refinement level.
    tolerance : float
        Stopping rule at every level: squared residual norm below ``tolerance`` times the degrees
        of freedom, the reduced coordinates (all coordinates at full order) of the interior shapes.
    max_iterations : int
        ``'newton'``: most iterations per level.
    tau : float in (0, 1]
        ``'flow'``: step size of the flow (2).
    max_steps : int
        ``'flow'``: most flow steps per level; curves not converged by then are reported in
        ``converged``.
    newton_iterations : int
        ``'flow'``: most (Gauss-)Newton iterations per average and flow step. The averages need
        not be solved exactly: the flow's fixed points are the same.
    energy : {'auto', 'fine', 'ghost', 'cubature'}
        Reduced solves: evaluate energies, residuals and Jacobians on all elements of the mesh
        (``'fine'``; the earlier ``'full'`` is accepted), on a ghost mesh of about ``ghost_vertices`` vertices
        (:mod:`mocapclean.reduce.ghost`: a coarse mesh on a subset of the fine vertices, where a
        reduced state means the same coefficients; the paper's scheme for the 40k-vertex
        elephant, section 6), or on cubature elements fitted to these geodesics
        (:mod:`mocapclean.geodesic.cubature`). ``'auto'``: the ghost mesh for meshes of more than
        :data:`GHOST_ABOVE` vertices, all elements otherwise. Ignored with ``full_order``; the
        reported energy and length are always those of the full mesh.
    cubature : Cubature, optional
        With ``energy='cubature'``, elements fitted before (e.g. to the control shapes of a
        Bezier curve) instead of a fit to ``firsts`` and ``lasts``.
    ghost : GhostMesh, optional
        With the ghost mesh, one built before instead of one of ``ghost_vertices`` vertices.
    ghost_vertices : int
        With the ghost mesh, its wanted number of vertices (the paper's 1,250 by default).
    placed : bool
        Move every in-between by a rigid motion so that what the two end shapes share stays put
        (:func:`~mocapclean.geodesic.placement.placed_inbetweens`, each curve weighted by its first
        shape's vertex masses; what ``mocapclean geodesic`` writes). The averagings leave each
        in-between's rigid placement free: unplaced (default), it is wherever the solver's
        iteration drifted. The energy and length are the same either way.
    material : ShellsMaterial, optional

    Returns
    -------
    GeodesicResult
    """
    firsts, lasts = _checked_ends(firsts, lasts, topology.n_vertices)
    _check_options(averaging, method, ghost_vertices, tau, newton_iterations, max_iterations, tolerance, max_steps)
    n, G = topology.n_vertices, len(firsts)
    splits = refinement_levels(shapes, insert=insert)
    energy = resolved_energy(energy, n)
    if full_order:
        # All coordinates on all elements, whatever ``basis`` and ``energy`` say.
        basis, energy = None, "fine"
    elif basis is None:
        if G != 1:
            raise InputError("several geodesics need a shared basis that holds all their end shapes")
        from mocapclean.geodesic.subspace import geodesic_subspace

        basis = geodesic_subspace(np.stack([firsts[0], lasts[0]]), topology, averaging=averaging, material=material)
    states = _end_states(firsts, lasts, basis)
    dim = 3 * n if basis is None else basis.dim
    ghost = _ghost(energy, ghost, firsts[0] if basis is None else basis.reference, topology, ghost_vertices)
    if energy == "cubature" and cubature is None:
        from mocapclean.geodesic.cubature import geodesic_cubature

        # Segments of every level, as fractions of the curve.
        spacings = 1.0 / np.array([split.sum() for split in splits], dtype=np.float64)
        cubature = geodesic_cubature(firsts, lasts, basis, topology, spacings=spacings, material=material)
    elif energy != "cubature":
        cubature = None
    if ghost is not None:
        elements, vertices = ghost.topology.elements, ghost.vertices
    elif cubature is not None:
        elements, vertices = cubature.elements(topology.elements)
    else:
        elements, vertices = topology.elements, np.arange(n)
    run = _newton_levels if method == "newton" else _flow_levels
    states, converged, levels, steps, energy_history, residual_history = run(
        states,
        splits,
        elements=elements,
        vertices=vertices,
        basis=basis,
        averaging=averaging,
        tolerance=tolerance,
        max_iterations=max_iterations,
        tau=tau,
        max_steps=max_steps,
        newton_iterations=newton_iterations,
        topology=topology,
        material=material,
    )
    decode, _ = _coordinates(basis, n)
    points = decode(states.reshape((-1,) + states.shape[2:])).reshape(G, -1, n, 3)
    # The ends are the inputs themselves, not their (equal up to rounding) reduced images.
    points[:, 0], points[:, -1] = firsts, lasts
    energy, length = path_energy_and_length(points, topology, material=material)
    if placed:
        from mocapclean.energy.geometry import vertex_masses
        from mocapclean.geodesic.placement import placed_inbetweens

        points = np.stack([placed_inbetweens(p, vertex_masses(f, topology.faces)) for p, f in zip(points, firsts)])
    return GeodesicResult(
        points,
        energy,
        length,
        tuple(levels),
        tuple(steps),
        energy_history,
        residual_history,
        converged,
        dim,
        cubature,
        ghost,
    )


def _coordinates(basis, n: int):
    """``(decode, encode)`` between curve states and positions ``(k, n, 3)``: the subspace's own
    methods, or (no basis: full order, states the flattened coordinates) reshapes."""
    if basis is not None:
        return basis.decode, basis.encode
    return (lambda s: s.reshape(len(s), n, 3)), (lambda X: X.reshape(len(X), -1))


def _blend_refine(states, split, decode, encode, masses):
    """:func:`_refine` with the rotation-aware blend of each segment's ends
    (:func:`~mocapclean.geodesic.blend.blend_path`).

    A bending motion rotates the shapes: the chord between two of them shrinks the shape in
    between (its membrane far from rest, a residual of the order of 1e4 per degree of freedom on
    the finger), the blend rotates both ends towards each other about their best-fit rotation
    axis. The blended shapes are projected onto the reduced space (``encode``). ``masses``
    ``(G, n)``: each curve's own, for its rigid fits.
    """
    from mocapclean.geodesic.blend import blend_path

    G, S = states.shape[0], len(split)
    points = decode(states.reshape((-1,) + states.shape[2:])).reshape((G, S + 1) + masses.shape[1:] + (3,))
    out = []
    for g in range(G):
        parts = []
        for j, m in enumerate(split):
            t = np.arange(m) / m
            parts.append(blend_path(points[g, j], points[g, j + 1], t, masses[g]))
        parts.append(points[g, -1:])
        inner = encode(np.concatenate(parts))
        inner[0], inner[-1] = states[g, 0], states[g, -1]
        # Keep the solved shapes exactly: only the inserted ones are blended.
        starts = np.concatenate([[0], np.cumsum(split)])
        inner[starts] = states[g]
        out.append(inner)
    return np.stack(out)


def _curve_space(elements, vertices, basis, material):
    """The space the Newton iteration solves in: all coordinates without a basis, else its reduced coordinates."""
    if basis is None:
        from mocapclean.geodesic.newton import CurveSpace

        return CurveSpace(elements, material=material)
    from mocapclean.geodesic.reduced import ReducedCurveSpace

    return ReducedCurveSpace(elements, vertices, basis, material=material)


def _newton_levels(
    states, splits, *, elements, vertices, topology, basis, averaging, tolerance, max_iterations, material, **_
):
    """Coarse to fine, each level solved by :func:`~mocapclean.geodesic.newton.solve_curves`."""
    from mocapclean.energy import geometry as geo
    from mocapclean.geodesic.newton import solve_curves

    n = topology.n_vertices
    symmetric = averaging == "symmetric"
    space = _curve_space(elements, vertices, basis, material)
    decode, encode = _coordinates(basis, n)
    # Each curve's own (first shape's) masses: a curve's start does not depend on its batch.
    masses = geo.vertex_masses(decode(states[:, 0]), topology.faces)
    converged = np.ones(len(states), dtype=bool)
    levels, steps, energy_history, residual_history = [], [], [], []
    options = dict(symmetric=symmetric, tolerance=tolerance, max_iterations=max_iterations)
    for split in splits:
        initial = _blend_refine(states, split, decode, encode, masses)
        level = solve_curves(space, initial, **options)
        if not level.converged.all() and not space.full_order:
            level = _rescued(space, level, initial, **options)
        states = level.states
        converged &= level.converged
        levels.append(states.shape[1])
        steps.append(level.iterations)
        energy_history.append(level.energy_history)
        residual_history.append(level.residual_history)
    return states, converged, levels, steps, energy_history, residual_history


def _rescued(space, level, initial, *, symmetric, tolerance, max_iterations):
    """The level's :class:`~mocapclean.geodesic.newton.SolveResult` with its stalled curves solved again.

    The guarded Jacobian stalls at other minima of ``|F|^2`` on some curves. An asymmetric curve is
    then solved again from the level's start ``initial`` through the symmetric geodesic: (4) is
    minimized (a descent on the energy, not on ``|F|^2``, whose spurious minima are the trap) and
    its minimizer, close to the asymmetric one, starts the asymmetric solve (docs/method.md has the
    iterations this saves). Curves still stalled go on with Newton's steps on the exact Jacobian
    (each a descent direction of ``|F|^2``) from where they stalled. A curve keeps whichever state
    has the smaller residual; the level's histories go on over all curves, the converged ones'
    terms fixed.
    """
    from mocapclean.geodesic.newton import SolveResult, solve_curves

    options = dict(tolerance=tolerance, max_iterations=max_iterations)
    states, done, energy, ratio = level.states, level.converged, level.energy, level.ratio
    iterations, energies, residuals = level.iterations, [level.energy_history], [level.residual_history]
    for origin in (None,) if symmetric else (initial, None):
        stalled, kept = np.flatnonzero(~done), np.flatnonzero(done)
        if stalled.size == 0:
            break
        if origin is None:
            rescue = solve_curves(space, states[stalled], symmetric=symmetric, definite=False, handover=0.0, **options)
        else:
            through = solve_curves(space, origin[stalled], symmetric=True, **options)
            iterations += through.iterations
            rescue = solve_curves(space, through.states, symmetric=False, **options)
        kept_energy, kept_ratio = energy[kept].sum(), ratio[kept].max(initial=0.0)
        better = rescue.converged | (rescue.ratio < ratio[stalled])
        chosen = stalled[better]
        states[chosen], energy[chosen] = rescue.states[better], rescue.energy[better]
        ratio[chosen] = rescue.ratio[better]
        done[stalled] = rescue.converged
        iterations += rescue.iterations
        energies.append(rescue.energy_history + kept_energy)
        residuals.append(np.maximum(rescue.residual_history, kept_ratio))
    return SolveResult(states, done, iterations, np.concatenate(energies), np.concatenate(residuals), energy, ratio)


def _flow_levels(
    states,
    splits,
    *,
    elements,
    vertices,
    topology,
    basis,
    averaging,
    tolerance,
    tau,
    max_steps,
    newton_iterations,
    material,
    **_,
):
    """Coarse to fine, each level by the smoothing flow on the concatenated curves (see the module docstring)."""
    from mocapclean.flow.flow import smoothing_flow

    G, n = len(states), topology.n_vertices
    if basis is None:
        from mocapclean.flow.averaging import FullOrderSolver

        solver = FullOrderSolver(topology, material=material, max_iterations=newton_iterations)

        def project(grad):
            """The identity on flattened gradients."""
            return grad.reshape(len(grad), -1)

        dim = 3 * n
        states = states.reshape(G, states.shape[1], n, 3)
    else:
        from mocapclean.reduce.solver import ReducedSolver

        solver = ReducedSolver(
            elements, vertices, basis.reference, basis.basis, None, material=material, max_iterations=newton_iterations
        )
        # The basis on the evaluation vertices (all, or the cubature's) projects their gradients.
        U = basis.basis.reshape(n, 3, -1)[vertices].reshape(-1, basis.dim)

        def project(grad):
            """The reduced gradient."""
            return grad.reshape(len(grad), -1) @ U

        dim = basis.dim
    symmetric = averaging == "symmetric"
    converged = np.ones(G, dtype=bool)
    levels, steps, energy_history, residual_history = [], [], [], []
    for split in splits:
        states = _refine(states, split)
        T = states.shape[1]
        levels.append(T)
        frames = np.arange(G * T).reshape(G, T)
        interior = frames[:, 1:-1].ravel()
        dofs = dim * (T - 2)
        done = np.zeros(G, dtype=bool)
        level_energy, level_residual = [], []
        for step in range(max_steps + 1):
            flat_states = states.reshape((G * T,) + states.shape[2:])
            positions = solver.positions(flat_states)
            grad = project(_residuals(positions, interior, elements, material, symmetric))
            ratio = (grad**2).reshape(G, -1).sum(1) / dofs
            done |= ratio < tolerance
            level_residual.append(float(ratio.max()))
            if done.all() or step == max_steps:
                break
            # Pin the ends of every curve and every converged curve (restoring force 1).
            restore = np.zeros((G, T))
            restore[:, [0, -1]] = 1.0
            restore[done] = 1.0
            result = smoothing_flow(
                solver.decode(flat_states),
                topology=topology,
                steps=1,
                solver=solver,
                tau=tau,
                restore=restore.ravel(),
                averaging=averaging,
            )
            if step == 0:
                level_energy.append(result.history["geodesic_energy"][0])
            level_energy.append(result.history["geodesic_energy"][1])
            states = result.states.reshape(states.shape)
        converged &= done
        steps.append(step)
        # The concatenated curve's energy includes the jumps between curves: keep the curves' own.
        junctions = _junction_energy(positions, frames, elements, material)
        energy_history.append(np.asarray(level_energy) - junctions)
        residual_history.append(np.asarray(level_residual))
    if basis is None:
        states = states.reshape(G, states.shape[1], -1)
    return states, converged, levels, steps, energy_history, residual_history


def _junction_energy(positions, frames, elements, material):
    """Energy (4) of the segments joining successive curves of a concatenated curve (constant: pinned ends)."""
    if len(frames) < 2:
        return 0.0
    a, b = positions[frames[:-1, -1]], positions[frames[1:, 0]]
    return float(shells_energy(a, b, elements, material).sum() + shells_energy(b, a, elements, material).sum())


def geodesic(first: np.ndarray, last: np.ndarray, *, topology: MeshTopology, shapes: int, **options) -> GeodesicResult:
    """The discrete geodesic from ``first`` to ``last`` ``(n, 3)`` with ``shapes`` shapes.

    Options are those of :func:`geodesics`; the result holds one curve (``points[0]``).
    """
    first = np.asarray(first, dtype=np.float64)
    last = np.asarray(last, dtype=np.float64)
    if first.ndim != 2 or last.ndim != 2:
        raise InputError(f"end shapes must be (n, 3) arrays, got {first.shape} and {last.shape}")
    return geodesics(first[None], last[None], topology=topology, shapes=shapes, **options)
