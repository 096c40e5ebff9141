r"""Per-frame QA metrics of a mesh animation at full resolution (:func:`curve_metrics`).

The metrics of frame :math:`i` are the segment energies :math:`E(x_i, x_{i+1})` and
:math:`E(x_{i+1}, x_i)` of the Discrete Shells energy (:mod:`mocapclean.energy.shells`), the norm of
the gradient of the geodesic energy (4) at :math:`x_i` (the left-hand side of (3), the paper's
Figure 7), and the positional jitter of the whole mesh and of each region.

All of them are evaluated in one pass over the frames. The *features* of a frame (edge lengths,
triangle areas, dihedral angles and the rest stiffnesses they give) are computed once, from one
gather of its edge vectors: every other difference of positions (a triangle's two sides, a
hinge's edge and its two spokes) is one of those up to its sign, so it is picked, not recomputed,
and every feature is bit for bit the value of :func:`mocapclean.energy.rest_targets`. A segment's
energies are then weighted sums of the squared differences of its two frames' features, with no
geometry, and the gradient of (4) at :math:`x_i` is a sum of per-element coefficients (from the
features of :math:`x_{i-1}, x_i, x_{i+1}`) times the gradients of the features at :math:`x_i`,
whose ingredients (edge vectors, normals) are those the features of :math:`x_i` were computed
from, kept until :math:`x_{i+1}` is known. The per-element gradient vectors are summed onto the
edges (a bincount) and then the vertices (a sparse product). A frame costs about a third of one
full-order energy and gradient evaluation (:func:`rest_targets` and :func:`targets_gradient`);
the blocks of rest targets and the gradient evaluation of an equivalent energy this replaced
(kept in ``tests/test_qa_metrics.py``) cost 3.5-4x as much (docs/benchmarks.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocapclean.energy import DEFAULT_MATERIAL, MeshTopology, ShellsMaterial
from mocapclean.energy.geometry import TINY, angle_difference

__all__ = ["MAX_REGIONS", "SPATIAL_CLUSTERS", "FrameMetrics", "curve_metrics", "jitter", "mesh_regions"]

#: Regions of the per-region jitter: the largest connected components, or k-means clusters of a
#: mesh in one piece (a body's limbs and head, roughly).
MAX_REGIONS = 8
SPATIAL_CLUSTERS = 6


@dataclass(frozen=True, eq=False)
class FrameMetrics:
    """Per-frame QA metrics of one curve at full resolution.

    Attributes
    ----------
    energy : (T,) float64
        ``E(x_i, x_i+1)``; NaN on the last frame (no next frame) and on frames not measured.
    energy_back : (T,) float64
        ``E(x_i+1, x_i)``; NaN where ``energy`` is.
    gradient_norm : (T,) float64
        Norm of the left-hand side of eq. (3); NaN at the capture's first and last frames and on
        frames not measured.
    jitter : (T,) float64
        RMS over vertices of the second difference ``|x_i+1 - 2 x_i + x_i-1|`` (length units); NaN
        at the capture's first and last frames.
    region_jitter : (T, R) float64
        The same RMS over the vertices of each region (see :func:`mesh_regions`).
    """

    energy: np.ndarray
    energy_back: np.ndarray
    gradient_norm: np.ndarray
    jitter: np.ndarray
    region_jitter: np.ndarray

    @classmethod
    def unmeasured(cls, n_frames: int, n_regions: int) -> FrameMetrics:
        """All-NaN metrics of ``n_frames`` frames (``--qa none``)."""
        return cls(*(np.full(n_frames, np.nan) for _ in range(4)), np.full((n_frames, n_regions), np.nan))

    @property
    def curve_length(self) -> float:
        """The geodesic energy (4) of a whole curve: both segment energies summed over all segments.

        NaN when some segment was not measured (``--qa fast`` or ``none``): a partial sum would
        pass for the curve's length.
        """
        return float(np.sum(self.energy[:-1]) + np.sum(self.energy_back[:-1]))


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


def mesh_regions(topology: MeshTopology, reference: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """Regions of a mesh for per-region QA: its connected components, or spatial clusters of one.

    Parameters
    ----------
    topology : MeshTopology
    reference : (n, 3) float array
        A shape of the mesh (the clusters of a one-piece mesh are k-means clusters of its points).

    Returns
    -------
    labels : (n,) int64
        Region of every vertex, ``0 .. R - 1``.
    names : tuple of str
        ``R`` names: ``component k`` (largest first; the smallest beyond :data:`MAX_REGIONS` are
        merged into ``other components``) or ``cluster k``.
    """
    from scipy.cluster.vq import kmeans2
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = topology.n_vertices
    edges = topology.edges
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    if count > 1:
        # Largest first; a mesh of many small pieces keeps its MAX_REGIONS - 1 largest apart.
        order = np.argsort(-np.bincount(labels, minlength=count), kind="stable")
        rank = np.empty(count, dtype=np.int64)
        rank[order] = np.arange(count)
        labels = np.minimum(rank[labels], MAX_REGIONS - 1)
        names = [f"component {k + 1}" for k in range(min(count, MAX_REGIONS))]
        if count > MAX_REGIONS:
            names[-1] = "other components"
        return labels, tuple(names)
    reference = np.asarray(reference, dtype=np.float64)
    # No more clusters than distinct points: k-means++ cannot seed more, and warns.
    k = min(SPATIAL_CLUSTERS, len(np.unique(reference, axis=0)))
    _, labels = kmeans2(reference, k, seed=0, minit="++")
    # Empty clusters are dropped and the rest renumbered, so every region has vertices.
    used, labels = np.unique(labels, return_inverse=True)
    return labels.astype(np.int64), tuple(f"cluster {k + 1}" for k in range(used.size))


def curve_metrics(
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

    The features of every frame needed are computed once, in frame order (see the module
    docstring): a segment's energies when both its frames are known, a frame's gradient of (4)
    when its next frame is.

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
    sizes = np.bincount(regions, minlength=n_regions)
    # Frame by frame: the temporaries of one frame stay in cache.
    second = np.empty(points.shape[1:])
    per_vertex = np.empty(points.shape[1])
    for i in interior:
        np.multiply(points[i - lo], 2.0, out=second)
        np.subtract(points[i + 1 - lo], second, out=second)
        second += points[i - 1 - lo]
        second *= second
        # The sum over the coordinates, in the order of np.sum (a reduction over a short axis is slow).
        np.add(second[:, 0], second[:, 1], out=per_vertex)
        per_vertex += second[:, 2]
        metrics.jitter[i - first] = np.sqrt(per_vertex.mean())
        metrics.region_jitter[i - first] = np.sqrt(
            np.bincount(regions, weights=per_vertex, minlength=n_regions) / sizes
        )
    measured = frames[frames % stride == 0]
    starts = set(measured[measured + 1 < n_frames].tolist())
    inner = set(measured[(measured > 0) & (measured < n_frames - 1)].tolist())
    needed = sorted(starts | {s + 1 for s in starts} | {i + k for i in inner for k in (-1, 0, 1)})
    if not needed:
        return metrics
    stencil = _stencil(topology)
    scratch = _Scratch(stencil)
    kept: dict[int, _Frame] = {}
    segments: dict[int, _Segment] = {}
    for k in needed:
        kept[k] = _frame_features(points[k - lo], stencil, scratch, geometry=k in inner)
        if k - 1 in kept:
            segments[k - 1] = segment = _Segment.between(kept[k - 1], kept[k])
            if k - 1 in starts:
                metrics.energy[k - 1 - first], metrics.energy_back[k - 1 - first] = segment.energies(
                    kept[k - 1], kept[k]
                )
        if k - 1 in inner:
            metrics.gradient_norm[k - 1 - first] = _gradient_norm(
                kept[k - 1], segments[k - 2], segments[k - 1], stencil, scratch
            )
        # Frames and segments no later frame needs (a frame's geometry only until its gradient).
        for old in [j for j in kept if j < k - 1]:
            del kept[old]
        for old in [j for j in segments if j < k - 1]:
            del segments[old]
        if k - 1 in kept:
            kept[k - 1].geometry = None
    return metrics


@dataclass(frozen=True, eq=False)
class _Stencil:
    """What the per-frame pass needs of a mesh's elements, computed once per element set.

    Every difference of positions is an edge vector ``D = x[edges[:, 1]] - x[edges[:, 0]]`` up to
    its sign: a triangle ``(a, b, c)`` has ``x_b - x_a`` and ``x_c - x_a``, a hinge ``(i, j, k, l)``
    ``x_j - x_i``, ``x_k - x_i`` and ``x_l - x_i``. Negating a difference is exact, and a cross or
    dot product of negated vectors is the negated product, so the features computed from the edge
    vectors and these signs are those :mod:`mocapclean.energy.geometry` computes from the corners.
    The edges are reordered: first each hinge's own edge ``(i, j)``, in the order of the hinges and
    running from ``i`` to ``j``, so a hinge's edge vector and length are those of its edge (a view,
    no gather); then the edges of no hinge. Sums over the edges only change their order.
    """

    edges: tuple  # (e0, e1): vertices of each edge, in the stencil's order
    face_edges: tuple  # edges of x_b - x_a and x_c - x_a
    hinge_edges: tuple  # edges of x_k - x_i and x_l - x_i (x_j - x_i is edge h of hinge h)
    angle_sign: np.ndarray  # sign of the sine and cosine of a hinge's angle from its unsigned edge vectors
    incidence: object  # (nf, nh) CSC: the two triangles of each hinge
    onto_edges: np.ndarray  # (2 nf + 2 nh,) the edge each per-element gradient vector is summed onto
    onto_vertices: object  # (n, ne) CSC: an edge vector's + at its second vertex, - at its first
    length_weight: np.ndarray
    area_weight: np.ndarray
    bend_weight: np.ndarray
    floor: float


def _stencil(topology: MeshTopology, material: ShellsMaterial = DEFAULT_MATERIAL) -> _Stencil:
    """The :class:`_Stencil` of ``topology.elements``, cached with its other scatter matrices."""
    cache = topology.elements._scatter
    key = ("curve_metrics", material)
    if key not in cache:
        cache[key] = _build_stencil(topology, material)
    return cache[key]


def _edge_lookup(edges: np.ndarray, n: int):
    """``edge_of(a, b)``: the edge of each pair of vertices and the sign that makes its edge vector ``x_b - x_a``."""
    n = np.int64(n)
    e0, e1 = edges[:, 0], edges[:, 1]
    keys = np.minimum(e0, e1) * n + np.maximum(e0, e1)
    order = np.argsort(keys, kind="stable")

    def edge_of(a, b):
        wanted = np.minimum(a, b) * n + np.maximum(a, b)
        found = order[np.minimum(np.searchsorted(keys, wanted, sorter=order), max(len(keys) - 1, 0))]
        if len(wanted) and not np.array_equal(keys[found], wanted):
            raise ValueError("a side of an element is not among the element set's edges")
        return found, np.where(e0[found] == a, 1.0, -1.0)

    return edge_of


def _build_stencil(topology: MeshTopology, material: ShellsMaterial) -> _Stencil:
    from scipy.sparse import csc_matrix

    elements = topology.elements
    n = elements.n_vertices
    faces, hinges = elements.faces, elements.hinges
    i, j, k, l = hinges.T
    own, _ = _edge_lookup(elements.edges, n)(i, j)
    uses = np.bincount(own, minlength=len(elements.edges))
    if uses.size and uses.max() > 1:
        raise ValueError("curve_metrics needs one hinge per interior edge (a MeshTopology's elements)")
    rest = np.flatnonzero(uses == 0)
    edges = np.concatenate([hinges[:, :2], elements.edges[rest]])
    edge_weights = np.concatenate([elements.edge_weights[own], elements.edge_weights[rest]])
    edge_of = _edge_lookup(edges, n)
    (ab, _), (ac, _) = edge_of(faces[:, 0], faces[:, 1]), edge_of(faces[:, 0], faces[:, 2])
    (ik, s_ik), (il, s_il) = edge_of(i, k), edge_of(i, l)
    ne, nf, nh = len(edges), len(faces), len(hinges)
    hinge_faces = _hinge_faces(topology)
    # Sparse matrices of fixed entries per column, built as such (no sorting of coordinates).
    incidence = csc_matrix((np.ones(2 * nh), hinge_faces.ravel(), np.arange(0, 2 * nh + 1, 2)), shape=(nf, nh))
    # The gradients of a triangle's area and of a hinge's angle are sums of edge vectors (a vector
    # added at one end of an edge and subtracted at the other): per triangle two, onto the edges
    # ac and ab, per hinge three, onto ik, il and its own (added directly; see _gradient_norm).
    onto_edges = np.concatenate([ac, ab, ik, il])
    # Contiguous: a strided index array is copied by every take.
    e0, e1 = np.ascontiguousarray(edges[:, 0]), np.ascontiguousarray(edges[:, 1])
    onto_vertices = csc_matrix(
        (np.tile([1.0, -1.0], ne), np.stack([e1, e0], axis=1).ravel(), np.arange(0, 2 * ne + 1, 2)), shape=(n, ne)
    )
    return _Stencil(
        edges=(e0, e1),
        face_edges=(ab, ac),
        hinge_edges=(ik, il),
        angle_sign=s_ik * s_il,
        incidence=incidence,
        onto_edges=onto_edges,
        onto_vertices=onto_vertices,
        length_weight=material.k_length * edge_weights,
        area_weight=material.k_area * elements.face_weights,
        bend_weight=material.k_bending * elements.hinge_weights * 3.0,
        floor=material.floor,
    )


# Vector arithmetic on (3, k) arrays of coordinates, written into ``out`` with the scratch row
# ``tmp`` (fresh arrays would cost more than the arithmetic), in the order of operations of
# mocapclean.energy.geometry, so the results are the same bit for bit.


def _dot(a, b, out, tmp):
    np.multiply(a[0], b[0], out=out)
    out += np.multiply(a[1], b[1], out=tmp)
    out += np.multiply(a[2], b[2], out=tmp)
    return out


def _cross(a, b, out, tmp):
    for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(a[i], b[j], out=out[c])
        out[c] -= np.multiply(a[j], b[i], out=tmp)
    return out


def _pick(D, index, out=None):
    # mode='clip' (the indices are valid) writes into ``out`` directly; 'raise' would write a copy first.
    out = np.empty((3, len(index))) if out is None else out
    for c in range(3):
        np.take(D[c], index, out=out[c], mode="clip")
    return out


class _Scratch:
    """Temporaries of one call: rows and vectors per element kind, and the gradient's per-element vectors."""

    def __init__(self, st: _Stencil):
        ne, nf, nh = len(st.edges[0]), len(st.face_edges[0]), len(st.hinge_edges[0])
        self.edge, self.face, self.hinge, self.hinge2 = np.empty(ne), np.empty(nf), np.empty(nh), np.empty(nh)
        self.face_vector, self.vector, self.vector2 = np.empty((3, nf)), np.empty((3, nh)), np.empty((3, nh))
        self.spoke_k, self.spoke_l = np.empty((3, nh)), np.empty((3, nh))
        self.rows = np.empty((3, 2 * nf + 2 * nh))


class _Frame:
    """Features and rest stiffnesses of one frame, and what its gradient needs of its geometry (or None)."""

    __slots__ = ("length", "area", "angle", "length_stiffness", "area_stiffness", "bend_stiffness", "geometry")


class _Geometry:
    """Edge vectors, normals and per-element factors of a frame whose gradient is measured."""

    __slots__ = (
        "D",
        "ab",
        "ac",
        "normal",
        "N1",
        "N2",
        "length",
        "area",
        "n1n1",
        "n2n2",
        "t2",
        "t3",
        "ell",
        "divisors",
        "low",
    )


def _divisor(values: np.ndarray, floor: float):
    """``max(values, floor * mean)`` as :func:`mocapclean.energy.rest_targets` floors it, and the
    mask of the floored values (None when none is)."""
    if values.size == 0:
        return values, None
    limit = floor * values.mean()
    if not values.min() < limit:
        return values, None
    low = values < limit
    return np.where(low, limit, values), low


def _guarded(values: np.ndarray) -> np.ndarray:
    """``max(values, TINY)``, the divisor guard of mocapclean.energy.geometry (the values themselves
    when none is that small)."""
    return values if not values.size or values.min() > TINY else np.maximum(values, TINY)


def _frame_features(x: np.ndarray, st: _Stencil, scratch: _Scratch, *, geometry: bool) -> _Frame:
    """Lengths, areas, angles and stiffnesses of a frame ``(n, 3)``, those of :func:`rest_targets` bit
    for bit (a floored divisor up to the rounding of its mean), and with ``geometry`` what its gradient needs."""
    C = np.ascontiguousarray(x.T)
    e0, e1 = st.edges
    te, tf, th, th2 = scratch.edge, scratch.face, scratch.hinge, scratch.hinge2
    D = np.empty((3, len(e0)))
    for c in range(3):
        np.take(C[c], e1, out=D[c], mode="clip")
        D[c] -= np.take(C[c], e0, out=te, mode="clip")
    LL = _dot(D, D, np.empty(len(e0)), te)
    L = np.sqrt(LL)
    ab, ac = (_pick(D, index) for index in st.face_edges)
    normal = _cross(ab, ac, np.empty(ab.shape), tf)
    twice = _dot(normal, normal, np.empty(len(tf)), tf)
    np.sqrt(twice, out=twice)
    A = 0.5 * twice
    nh = len(th)
    De, ell = D[:, :nh], L[:nh]
    Dik, Dil = _pick(D, st.hinge_edges[0], scratch.spoke_k), _pick(D, st.hinge_edges[1], scratch.spoke_l)
    N1, N2 = _cross(De, Dik, np.empty(Dik.shape), th), _cross(Dil, De, np.empty(Dik.shape), th)
    sine = _dot(_cross(N1, N2, scratch.vector, th), De, np.empty(nh), th)
    sine /= _guarded(ell)
    sine *= st.angle_sign
    cosine = _dot(N1, N2, np.empty(nh), th)
    cosine *= st.angle_sign
    theta = np.arctan2(sine, cosine, out=sine)
    n1n1, n2n2 = _dot(N1, N1, cosine, th), _dot(N2, N2, np.empty(nh), th)
    S = np.sqrt(n1n1, out=th2)
    S += np.sqrt(n2n2, out=th)
    S *= 0.5
    (L_div, L_low), (A_div, A_low), (S_div, S_low) = (_divisor(values, st.floor) for values in (L, A, S))
    frame = _Frame()
    frame.length, frame.area, frame.angle = L, A, theta
    frame.length_stiffness = st.length_weight / L_div
    frame.area_stiffness = st.area_weight / A_div
    frame.bend_stiffness = np.multiply(st.bend_weight, np.multiply(ell, ell, out=th))
    frame.bend_stiffness /= S_div
    frame.geometry = None
    if geometry:
        g = frame.geometry = _Geometry()
        g.D, g.ab, g.ac, g.normal, g.N1, g.N2, g.ell = D, ab, ac, normal, N1, N2, ell
        g.length, g.n1n1, g.n2n2 = _guarded(L), _guarded(n1n1), _guarded(n2n2)
        g.area = A if not A.size or A.min() > 0.5 * TINY else np.maximum(A, 0.5 * TINY)
        g.divisors = (L_div, A_div, S_div if S_div is not S else S.copy())
        g.low = (L_low, A_low, S_low)
        # Where x_k and x_l project onto the hinge's edge (unsigned: the signs cancel against the normals').
        ee = _guarded(LL[:nh])
        g.t2 = _dot(Dik, De, np.empty(nh), th)
        g.t2 /= ee
        g.t3 = _dot(Dil, De, np.empty(nh), th)
        g.t3 /= ee
    return frame


class _Segment:
    """Differences of the features of frames ``s`` and ``s + 1``, their squares and stiffness moments.

    ``length``, ``area``: ``f_s - f_s+1``; ``angle``: ``angle_difference(theta_s, theta_s+1)``,
    ``angle_back``: ``angle_difference(theta_s+1, theta_s)`` (None where no difference wraps: it is
    then ``-angle`` exactly). The moments ``(a_s + a_s+1) * difference`` (with ``angle_back`` for
    ``angle_back_moment``) are the terms of the gradients of (4) at both frames; None where neither
    frame's gradient is measured.
    """

    __slots__ = (
        "length_sq",
        "area_sq",
        "angle_sq",
        "angle_back_sq",
        "length_moment",
        "area_moment",
        "angle_moment",
        "angle_back_moment",
    )

    @classmethod
    def between(cls, here: _Frame, after: _Frame) -> _Segment:
        segment = cls()
        length = here.length - after.length
        area = here.area - after.area
        angle = here.angle - after.angle
        angle_back = None
        # angle_difference in both directions, wrapping only where some difference leaves [-pi, pi).
        if angle.size and not (angle.min() > -np.pi and angle.max() < np.pi):
            angle = angle_difference(here.angle, after.angle)
            angle_back = angle_difference(after.angle, here.angle)
        segment.length_sq, segment.area_sq, segment.angle_sq = length**2, area**2, angle**2
        segment.angle_back_sq = segment.angle_sq if angle_back is None else angle_back**2
        segment.length_moment = segment.area_moment = segment.angle_moment = segment.angle_back_moment = None
        if here.geometry is not None or after.geometry is not None:
            segment.length_moment = (here.length_stiffness + after.length_stiffness) * length
            segment.area_moment = (here.area_stiffness + after.area_stiffness) * area
            bend = here.bend_stiffness + after.bend_stiffness
            segment.angle_moment = bend * angle
            segment.angle_back_moment = None if angle_back is None else bend * angle_back
        return segment

    def energies(self, here: _Frame, after: _Frame) -> tuple[float, float]:
        """``E(x_s, x_s+1)`` and ``E(x_s+1, x_s)``."""
        forward = (
            _sum_product(here.length_stiffness, self.length_sq)
            + _sum_product(here.area_stiffness, self.area_sq)
            + _sum_product(here.bend_stiffness, self.angle_back_sq)
        )
        back = (
            _sum_product(after.length_stiffness, self.length_sq)
            + _sum_product(after.area_stiffness, self.area_sq)
            + _sum_product(after.bend_stiffness, self.angle_sq)
        )
        return forward, back


def _sum_product(a: np.ndarray, b: np.ndarray) -> float:
    # einsum's own loop: a BLAS dot may wait on threads that other work on the machine holds up.
    return float(np.einsum("i,i->", a, b))


def _through_divisor(coefficient: np.ndarray, by_divisor: np.ndarray, low, floor: float) -> None:
    """Subtract from ``coefficient`` the derivative of ``a r^2`` by each rest quantity through its divisor.

    ``by_divisor`` is ``a r^2`` over the divisor ``max(value, floor * mean)`` (as in
    :func:`mocapclean.energy.rest_targets`); ``low`` marks the floored divisors (or is None), which
    depend on no value of their own but on every value through the mean.
    """
    coefficient -= by_divisor
    if low is not None:
        coefficient[low] += by_divisor[low]
        coefficient -= floor * by_divisor[low].sum() / max(by_divisor.size, 1)


def _gradient_norm(frame: _Frame, before: _Segment, after: _Segment, st: _Stencil, scratch: _Scratch) -> float:
    r"""Norm of the gradient of (4) at ``frame`` (the left-hand side of (3)).

    Every term at :math:`x_i` is a per-element coefficient times a feature gradient at
    :math:`x_i`: :math:`\partial_2 E(x_{i\pm1}, x_i)` and the residual part of
    :math:`\partial_1 E(x_i, x_{i\pm1})` on lengths, areas and angles, whose coefficients are
    ``2 ((a_i-1 + a_i)(f_i - f_i-1) + (a_i+1 + a_i)(f_i - f_i+1))`` (the segments' moments), and the
    derivative of the rest stiffnesses of :math:`x_i` (through the floored divisors, as
    :func:`mocapclean.energy.shells_rest_gradient`) on lengths and areas. ``before`` and ``after``
    are the segments to the previous and the following frame.

    The feature gradients are those of :mod:`mocapclean.energy.geometry`: ``+-D / |D|`` on an
    edge, ``h x (x_c - x_b)`` and its cyclic shifts on a triangle (``h`` half its unit normal), and
    on a hinge ``s2 n1`` at ``k``, ``s3 n2`` at ``l`` and ``-(t s2 n1 + t' s3 n2)`` at ``j``
    (``t, t'`` where ``x_k, x_l`` project onto the edge), ``i`` taking the rest. Each is a sum of
    vectors added at one end of an edge and subtracted at the other, so they are summed onto the
    edges and then onto the vertices (:func:`_build_stencil`).
    """
    g = frame.geometry
    floor = st.floor
    te, tf, th = scratch.edge, scratch.face, scratch.hinge
    L_low, A_low, S_low = g.low
    g_length = np.subtract(after.length_moment, before.length_moment)
    g_length *= 2.0
    by = np.add(before.length_sq, after.length_sq, out=te)
    L_div, A_div, S_div = g.divisors
    by *= frame.length_stiffness
    _through_divisor(g_length, np.divide(by, L_div, out=by), L_low, floor)
    g_area = np.subtract(after.area_moment, before.area_moment)
    g_area *= 2.0
    by = np.add(before.area_sq, after.area_sq, out=tf)
    by *= frame.area_stiffness
    _through_divisor(g_area, np.divide(by, A_div, out=by), A_low, floor)
    if before.angle_back_moment is None:
        g_bend = np.subtract(after.angle_moment, before.angle_moment)
    else:
        g_bend = np.add(after.angle_moment, before.angle_back_moment)
    # Negated: the hinges' vectors onto their spokes are subtracted (see below).
    g_bend *= -2.0
    # Bending stiffness k w 3 l^2 / S: l is the hinge's edge length, S its two triangles' areas.
    nf, nh = len(g_area), len(g_bend)
    bend = np.add(before.angle_back_sq, after.angle_sq, out=th)
    bend *= frame.bend_stiffness
    ell = g.ell
    through_length = np.multiply(bend, 2.0)
    if not ell.size or ell.min() > 0:
        through_length /= ell
    else:
        np.divide(through_length, ell, out=through_length, where=ell > 0)
        through_length[ell <= 0] = 0.0
    g_length[:nh] += through_length
    # Through the hinges' area sums (as _through_divisor), onto both triangles of each hinge.
    by_area_sum = np.divide(bend, S_div, out=bend)
    if S_low is not None:
        through_mean = floor * by_area_sum[S_low].sum() / by_area_sum.size
        by_area_sum[S_low] = 0.0
        by_area_sum += through_mean
    g_area -= st.incidence @ by_area_sum

    # Per-element gradient vectors, as edge vectors (see _build_stencil and below for where each goes).
    rows = scratch.rows
    g_length /= g.length
    # Half the unit normal: 0.5 / |n| = 0.25 / A.
    g_area *= 0.25
    g_area /= g.area
    h = np.multiply(g.normal, g_area, out=scratch.face_vector)
    # Each row is added onto one edge (one bincount; an edge's vector is added at its second vertex
    # and subtracted at its first): h x ab onto ac, ac x h onto ab, a hinge's vectors along n1 and n2
    # onto ik and il (k and l take them with a minus: the coefficients are negated above), and
    # those scaled by t2 and t3, subtracted from its own edge.
    _cross(h, g.ab, rows[:, :nf], tf)
    _cross(g.ac, h, rows[:, nf : 2 * nf], tf)
    p1 = np.multiply(g_bend, ell, out=g_bend)
    p2 = np.divide(p1, g.n2n2)
    p1 /= g.n1n1
    P, Q = (rows[:, 2 * nf + k * nh : 2 * nf + (k + 1) * nh] for k in range(2))
    np.multiply(g.N1, p1, out=P)
    np.multiply(g.N2, p2, out=Q)
    R = np.multiply(P, g.t2, out=scratch.vector)
    R += np.multiply(Q, g.t3, out=scratch.vector2)
    total = 0.0
    for c in range(3):
        edge = np.bincount(st.onto_edges, weights=rows[c], minlength=len(te))
        edge += np.multiply(g_length, g.D[c], out=te)
        edge[:nh] -= R[c]
        G = st.onto_vertices @ edge
        total += _sum_product(G, G)
    return float(np.sqrt(total))


def _hinge_faces(topology: MeshTopology) -> np.ndarray:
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
