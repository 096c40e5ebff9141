"""The QA metrics of :mod:`mocapclean.report.metrics` against the implementation they replaced.

``reference_curve_metrics`` below is :func:`curve_metrics` as it was before the one-pass rewrite
(commit e0157c8, then in ``mocapclean/clean.py``), kept verbatim as the oracle: rest targets of
blocks of frames (:func:`rest_targets`), segment energies from them (:func:`features_energy`) and
the gradient of (4) as one :func:`targets_gradient` evaluation of an energy whose gradient it is.
It shares no per-frame code with the new pass, which computes each frame's features once from
its edge vectors, takes the hinges' normals from their triangles and sums the gradient's
per-element vectors onto edges and vertices with sparse matrices.

Tolerance: the new pass computes every feature (length, area, dihedral angle, rest stiffness) bit
for bit as the reference does, and sums the same terms in other orders (and the gradient's
coefficients in another, equivalent arrangement), so the two differ by rounding only: measured at
most 2e-15 relative on these meshes, slivers and a hinge folding through the branch cut included
(and 3e-15 on the 175 frames of a real capture). ``RTOL = 1e-9`` leaves six orders of magnitude
for the cancellation in the gradient's sums (the norm of per-element terms that nearly cancel
carries their rounding, which a mesh or motion unlike these could amplify) while an error in a
formula (a sign, a missed term, a wrong divisor) shows at 1e-3 or more.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import grid_mesh
from mocapclean.energy import (
    DEFAULT_MATERIAL,
    ElasticTargets,
    MeshTopology,
    ShellsMaterial,
    features_energy,
    rest_targets,
    targets_gradient,
)
from mocapclean.energy.geometry import angle_difference
from shapes import box_mesh

RTOL = 1e-9
METRIC_BLOCK = 32
_COEFFICIENT_VALUES = 1 << 16


class FrameMetrics:
    """Stand-in for the result type (the reference fills the same five arrays)."""

    def __init__(self, energy, energy_back, gradient_norm, jitter, region_jitter):
        self.energy, self.energy_back, self.gradient_norm = energy, energy_back, gradient_norm
        self.jitter, self.region_jitter = jitter, region_jitter

    @classmethod
    def unmeasured(cls, n_frames, n_regions):
        return cls(*(np.full(n_frames, np.nan) for _ in range(4)), np.full((n_frames, n_regions), np.nan))


# ---- the reference (verbatim but for names) ----------------------------------------------------


def reference_curve_metrics(
    points: np.ndarray,
    topology: MeshTopology,
    *,
    first: int,
    stop: int,
    n_frames: int,
    regions: np.ndarray | None = None,
    stride: int = 1,
) -> FrameMetrics:
    """Per-frame metrics of frames ``first .. stop - 1`` of a curve, from a chunk with context.

    The rest targets (:func:`mocapclean.energy.rest_targets`) of every frame are computed once; the
    segment energies follow from them without geometry, and the gradient of (4) at a frame is one
    gradient evaluation (:func:`_gradient_norms`).

    Parameters
    ----------
    points : (K, n, 3) float array
        Frames ``first - 1 .. stop`` of the curve, clipped to ``0 .. n_frames - 1`` (the
        neighbours the gradient and the last segment need).
    topology : MeshTopology
    first, stop : int
        The frames measured (``0 <= first < stop <= n_frames``).
    n_frames : int
        Frames of the whole curve: its ends get NaN gradients and jitter, its last frame NaN energies.
    regions : (n,) int array, optional
        Region of every vertex (:func:`mesh_regions`); default one region.
    stride : int
        Energies and gradients only on frames whose index is a multiple of ``stride`` (``--qa
        fast``); NaN on the others. Jitter is measured on every frame.

    Returns
    -------
    FrameMetrics
        Arrays of ``stop - first`` values.
    """
    points = np.asarray(points, dtype=np.float64)
    lo, hi = max(first - 1, 0), min(stop + 1, n_frames)
    if not 0 <= first < stop <= n_frames or points.shape[:1] != (hi - lo,):
        raise ValueError(
            f"need frames {lo}..{hi - 1} ({hi - lo}) for frames {first}..{stop - 1}, got {points.shape[0]}"
        )
    regions = np.zeros(points.shape[1], dtype=np.int64) if regions is None else np.asarray(regions)
    n_regions = int(regions.max()) + 1
    metrics = FrameMetrics.unmeasured(stop - first, n_regions)
    frames = np.arange(first, stop)
    interior = frames[(frames > 0) & (frames < n_frames - 1)]
    if interior.size:
        at = interior - lo
        second = np.sum((points[at + 1] - 2.0 * points[at] + points[at - 1]) ** 2, axis=2)
        metrics.jitter[interior - first] = np.sqrt(second.mean(axis=1))
        sizes = np.bincount(regions, minlength=n_regions)
        per_region = np.stack([np.bincount(regions, weights=row, minlength=n_regions) for row in second])
        metrics.region_jitter[interior - first] = np.sqrt(per_region / sizes)
    measured = frames[frames % stride == 0]
    elements = topology.elements
    for block in np.array_split(measured, -(-measured.size // METRIC_BLOCK)):
        # The block's frames and their neighbours, once each.
        needed = np.unique(np.clip(np.concatenate([block - 1, block, block + 1]), lo, hi - 1))
        targets = rest_targets(points[needed - lo], elements)
        starts = block[block + 1 < n_frames]
        here, after = (targets.take(_reference_positions(needed, starts + k)) for k in (0, 1))
        metrics.energy[starts - first] = features_energy(here, after)
        metrics.energy_back[starts - first] = features_energy(after, here)
        inner = block[(block > 0) & (block < n_frames - 1)]
        if inner.size:
            metrics.gradient_norm[inner - first] = _reference_gradient_norms(
                points[inner - lo], targets, *(_reference_positions(needed, inner + k) for k in (-1, 0, 1)), topology
            )
    return metrics


def _reference_positions(sorted_frames: np.ndarray, frames: np.ndarray):
    """Positions of ``frames`` in ``sorted_frames``: a slice when consecutive (views, not copies, of the targets)."""
    positions = np.searchsorted(sorted_frames, frames)
    if positions.size and np.all(np.diff(positions) == 1):
        return slice(int(positions[0]), int(positions[-1]) + 1)
    return positions


def _reference_gradient_norms(
    shapes, targets, previous, current, following, topology: MeshTopology, material: ShellsMaterial = DEFAULT_MATERIAL
) -> np.ndarray:
    r"""Norms of the gradient of (4) at frames ``shapes`` ``(B, n, 3)``, in one gradient evaluation.

    Every term of the left-hand side of (3) at :math:`x_i` is a sum of per-element coefficients
    times feature gradients at :math:`x_i`: :math:`\partial_2 E(x_{i\pm1}, x_i)` and the residual
    part of :math:`\partial_1 E(x_i, x_{i\pm1})` on lengths, areas and angles, and the derivative
    of the rest stiffnesses (through the floored divisors, as
    :func:`mocapclean.energy.shells_rest_gradient`) on lengths and areas. The sum of
    coefficients ``g`` is handed to :func:`mocapclean.energy.targets_gradient` as the energy
    :math:`\sum |g| (f - (f(x_i) - g / 2|g|))^2`, whose gradient at :math:`x_i` is exactly
    :math:`\sum g \nabla f`.

    Parameters
    ----------
    shapes : (B, n, 3) float64
        The frames :math:`x_i`.
    targets : ElasticTargets
        Rest targets of a set of frames holding every :math:`x_{i-1}, x_i, x_{i+1}`.
    previous, current, following : (B,) int array or slice
        Positions of :math:`x_{i-1}, x_i, x_{i+1}` in ``targets``.
    topology : MeshTopology
    material : ShellsMaterial

    Returns
    -------
    (B,) float64
    """
    from scipy.sparse import csr_matrix

    hinge_faces = _reference_hinge_faces(topology)
    n_hinges = len(hinge_faces)
    incidence = csr_matrix(
        (np.ones(2 * n_hinges), (np.repeat(np.arange(n_hinges), 2), hinge_faces.ravel())),
        shape=(n_hinges, len(topology.faces)),
    ).T.tocsr()
    index = np.arange(len(targets.constant))
    p, j, q = index[previous], index[current], index[following]
    # The coefficients of a few frames at a time: their temporaries stay in cache.
    step = max(1, _COEFFICIENT_VALUES // (len(topology.edges) + len(topology.faces) + n_hinges))
    parts = [
        _reference_linear_targets(targets, p[c], j[c], q[c], topology, hinge_faces, incidence, material)
        for c in (slice(start, start + step) for start in range(0, len(j), step))
    ]
    linear = parts[0] if len(parts) == 1 else ElasticTargets.concatenate(parts, axis=0)
    gradient = targets_gradient(shapes, topology.elements, linear)
    return np.sqrt(np.einsum("bnc,bnc->b", gradient, gradient))


def _reference_linear_targets(
    targets, p, j, q, topology: MeshTopology, hinge_faces, incidence, material
) -> ElasticTargets:
    """The energy whose gradient at frames ``j`` is the gradient of (4) there (see :func:`_gradient_norms`)."""
    kinds = (
        (targets.length_stiffness, targets.length_target, np.subtract),
        (targets.area_stiffness, targets.area_target, np.subtract),
        (targets.bend_stiffness, targets.bend_target, angle_difference),
    )
    coefficients, squares = [], []
    for stiffness, feature, difference in kinds:
        back, ahead = difference(feature[j], feature[p]), difference(feature[j], feature[q])
        own = stiffness[j]
        coefficients.append(2.0 * ((stiffness[p] + own) * back + (stiffness[q] + own) * ahead))
        # x_i is the rest shape of both segments to its neighbours: their residuals scale its stiffnesses.
        squares.append(back**2 + ahead**2)
    (g_length, g_area, g_bend), (s_length, s_area, s_bend) = coefficients, squares
    lengths, areas = targets.length_target[j], targets.area_target[j]
    g_length += _reference_through_divisor(lengths, -targets.length_stiffness[j] * s_length, material.floor)
    g_area += _reference_through_divisor(areas, -targets.area_stiffness[j] * s_area, material.floor)
    # Bending stiffness k w 3 l^2 / S: l is the hinge's edge length, S its two triangles' areas.
    hinge_edges = topology.hinge_edges
    bend = targets.bend_stiffness[j] * s_bend
    length = lengths[:, hinge_edges]
    g_length[:, hinge_edges] += np.divide(2.0 * bend, length, out=np.zeros_like(bend), where=length > 0)
    area_sum = areas[:, hinge_faces[:, 0]] + areas[:, hinge_faces[:, 1]]
    g_area += (incidence @ _reference_through_divisor(area_sum, -bend, material.floor).T).T
    fields = []
    for g, feature in zip((g_length, g_area, g_bend), (lengths, areas, targets.bend_target[j])):
        weight = np.where(g != 0.0, np.abs(g), 1.0)
        fields += [weight, feature - g / (2.0 * weight)]
    return ElasticTargets(*fields, constant=np.zeros(len(j)), floored=np.zeros(len(j), dtype=np.int64))


def _reference_through_divisor(values: np.ndarray, numerator: np.ndarray, floor: float) -> np.ndarray:
    """Derivative of ``numerator / divisor`` (per element, times the divisor) by each rest quantity.

    ``numerator`` is the energy term's derivative by its divisor times the divisor (``-a r^2``); the
    divisor is ``max(value, floor * mean)`` as in :func:`mocapclean.energy.rest_targets`, so a
    floored divisor depends on every value through the mean.
    """
    limit = floor * values.mean(axis=-1, keepdims=True)
    low = values < limit
    by_divisor = numerator / np.where(low, limit, values)
    through_mean = floor * np.where(low, by_divisor, 0.0).sum(axis=-1, keepdims=True) / max(values.shape[-1], 1)
    return np.where(low, 0.0, by_divisor) + through_mean


def _reference_hinge_faces(topology: MeshTopology) -> np.ndarray:
    """``(nh, 2)`` positions in ``topology.faces`` of each hinge's triangles ``(i, j, k)`` and ``(j, i, l)``."""
    n = np.int64(topology.n_vertices)

    def keys(triangles):
        ordered = np.sort(triangles, axis=1)
        return (ordered[:, 0] * n + ordered[:, 1]) * n + ordered[:, 2]

    face_keys = keys(topology.faces)
    order = np.argsort(face_keys)
    hinges = topology.hinges
    found = [order[np.searchsorted(face_keys[order], keys(hinges[:, corners]))] for corners in ([0, 1, 2], [1, 0, 3])]
    return np.stack(found, axis=1)


# ---- the comparisons ---------------------------------------------------------------------------

from mocapclean.report.metrics import curve_metrics  # noqa: E402

FIELDS = ("energy", "energy_back", "gradient_norm", "jitter", "region_jitter")


def _assert_same(new, old):
    for name in FIELDS:
        a, b = getattr(new, name), getattr(old, name)
        assert a.shape == b.shape, name
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=RTOL, atol=0, err_msg=name)


def _both(points, topology, **kwargs):
    return curve_metrics(points, topology, **kwargs), reference_curve_metrics(points, topology, **kwargs)


def _noisy(rest, n_frames, level, seed):
    """A travelling wave over ``rest`` (its own scale), with white noise of ``level`` times its size."""
    size = np.ptp(rest, axis=0).max()
    t = np.arange(n_frames)[:, None]
    frames = np.repeat(rest[None], n_frames, axis=0)
    frames[:, :, 1] += 0.15 * size * np.sin(0.3 * t + 2.0 * rest[None, :, 0] / size)
    frames += level * size * np.random.default_rng(seed).standard_normal(frames.shape)
    return frames


def _grid(quads):
    rest, faces = grid_mesh(7, 5, quads=quads)
    counts = np.full(len(faces), faces.shape[1])
    return rest, MeshTopology.from_polygons(counts, faces.ravel(), len(rest))


@pytest.mark.parametrize("quads", [False, True])
@pytest.mark.parametrize("level", [1e-3, 2e-2])
def test_open_grid_with_floored_rest_quantities(quads, level):
    rest, topology = _grid(quads)
    points = _noisy(rest, 12, level, seed=int(quads) + int(level * 1e3))
    # A nearly collapsed triangle and a nearly collapsed edge: floored divisors (the mean's derivative).
    points[4, 9] = points[4, 10] + 1e-7
    points[7, 3] = points[7, 4] + 1e-6 * np.array([1.0, 0.0, 0.0])
    new, old = _both(points, topology, first=0, stop=12, n_frames=12)
    _assert_same(new, old)
    assert np.isfinite(new.gradient_norm[1:-1]).all() and np.isfinite(new.energy[:-1]).all()


def _box(flip):
    V, F = box_mesh((3, 4, 6), (1.0, 1.5, 3.0))
    if flip:
        # Inconsistently oriented neighbours: every fifth triangle reversed.
        F = F.copy()
        F[::5] = F[::5, ::-1]
    return V, MeshTopology.from_triangles(F, len(V))


@pytest.mark.parametrize("flip", [False, True])
def test_closed_mesh_consistently_or_not_oriented(flip):
    V, topology = _box(flip)
    points = _noisy(V, 10, 5e-3, seed=3)
    new, old = _both(points, topology, first=0, stop=10, n_frames=10)
    _assert_same(new, old)


def test_chunks_with_context_strides_and_regions():
    V, topology = _box(False)
    T = 23
    points = _noisy(V, T, 1e-2, seed=4)
    regions = (V[:, 2] > 1.5).astype(np.int64) + (V[:, 0] > 0).astype(np.int64) * 2
    for first, stop in [(0, T), (0, 5), (5, 13), (17, T), (T - 1, T), (0, 1)]:
        lo, hi = max(first - 1, 0), min(stop + 1, T)
        for stride in (1, 2, 8):
            kwargs = dict(first=first, stop=stop, n_frames=T, regions=regions)
            if any(f % stride == 0 for f in range(first, stop)):
                _assert_same(*_both(points[lo:hi], topology, stride=stride, **kwargs))
                continue
            # No frame measured (the reference fails on this: no block to split): jitter only.
            new = curve_metrics(points[lo:hi], topology, stride=stride, **kwargs)
            old = reference_curve_metrics(points[lo:hi], topology, stride=1, **kwargs)
            assert np.isnan(new.energy).all() and np.isnan(new.gradient_norm).all()
            np.testing.assert_allclose(new.jitter, old.jitter, rtol=RTOL)


def _folded(angles):
    """Two triangles on the edge (0, 1), the second folded about it by each of ``angles`` (pi: flat, 0: shut)."""
    frames = np.zeros((len(angles), 4, 3))
    frames[:, 1] = [1.0, 0.0, 0.0]
    frames[:, 2] = [0.5, 1.0, 0.0]
    frames[:, 3, 0] = 0.5
    frames[:, 3, 1], frames[:, 3, 2] = np.cos(angles), np.sin(angles)
    return frames


def test_hinges_folding_through_the_branch_cut():
    topology = MeshTopology.from_triangles(np.array([[0, 1, 2], [1, 0, 3]]), 4)
    # Nearly shut, through the cut (|theta| near pi changes sign) and back.
    points = _folded(np.array([0.05, 0.02, -0.01, -0.03, 0.01, 0.4, 1.0]))
    new, old = _both(points, topology, first=0, stop=7, n_frames=7)
    _assert_same(new, old)


def test_non_manifold_edge_and_a_mesh_without_hinges():
    # Three triangles on the edge (0, 1): no hinge there; the rest of the mesh is a strip.
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 2, 5], [2, 5, 6]])
    rest = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0.2], [0.5, 0.1, 1], [1.5, 1, 0], [1, 2, 0.3]], float)
    topology = MeshTopology.from_triangles(faces, len(rest))
    assert len(topology.nonmanifold_edges) == 1
    points = _noisy(rest, 6, 2e-2, seed=5)
    _assert_same(*_both(points, topology, first=0, stop=6, n_frames=6))
    single = MeshTopology.from_triangles(np.array([[0, 1, 2]]), 3)
    assert len(single.hinges) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the reference's mean of no hinge's area sum
        _assert_same(*_both(_noisy(rest[:3], 5, 2e-2, seed=6), single, first=0, stop=5, n_frames=5))


def test_static_frames_measure_zero():
    V, topology = _box(False)
    points = np.repeat(V[None], 5, axis=0)
    new = curve_metrics(points, topology, first=0, stop=5, n_frames=5)
    np.testing.assert_array_equal(new.energy[:-1], 0.0)
    np.testing.assert_array_equal(new.energy_back[:-1], 0.0)
    np.testing.assert_array_equal(new.gradient_norm[1:-1], 0.0)
