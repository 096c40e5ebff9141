"""Mesh connectivity: triangulation of polygons and the element sets of the Discrete Shells energy.

A :class:`MeshTopology` is built once per mesh from its faces. Its :class:`ElementSet` lists the
edges, triangles and hinges that carry the energy (see :mod:`mocapclean.energy.geometry`), with a
weight per element (1 for the full mesh; fitted weights for a cubature subset), and the sparse
scatter matrices that sum per-element gradients into vertex gradients in one product.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mocapclean.errors import MeshError

__all__ = ["ElementSet", "MeshTopology", "KindArrays", "triangulate_polygons"]

# Values (local gradient coordinates) per sparse product of ElementSet.scatter: a group's
# transposed copy of 2 MB stays in cache.
_SCATTER_GROUP = 1 << 18


def triangulate_polygons(face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray):
    """Fan-triangulate polygons (for the energy only; the cache keeps its polygons).

    Parameters
    ----------
    face_vertex_counts : (f,) int array
        Number of vertices of each polygon (USD ``faceVertexCounts``), each at least 3.
    face_vertex_indices : (sum(counts),) int array
        Concatenated polygon vertex indices (USD ``faceVertexIndices``).

    Returns
    -------
    triangles : (m, 3) int64 array
    polygon_of_triangle : (m,) int64 array
        Index of the polygon each triangle comes from.
    """
    counts = np.asarray(face_vertex_counts, dtype=np.int64)
    indices = np.asarray(face_vertex_indices, dtype=np.int64)
    if counts.ndim != 1 or indices.ndim != 1:
        raise MeshError("face vertex counts and indices must be one-dimensional")
    if np.any(counts < 3):
        bad = int(np.flatnonzero(counts < 3)[0])
        raise MeshError(f"face {bad} has {int(counts[bad])} vertices (at least 3 are needed)")
    if counts.sum() != indices.size:
        raise MeshError(
            f"face vertex counts sum to {int(counts.sum())} but there are {indices.size} face vertex indices"
        )
    # A repeated vertex can land in different fan triangles (0,1,2,3,1 gives no degenerate
    # triangle), so it is looked for in the polygon itself.
    owner = np.repeat(np.arange(counts.size), counts)
    order = np.lexsort((indices, owner))
    repeated = (np.diff(indices[order]) == 0) & (np.diff(owner[order]) == 0)
    if repeated.any():
        bad = int(owner[order][np.flatnonzero(repeated)[0]])
        raise MeshError(f"face {bad} repeats a vertex: {indices[owner == bad].tolist()}")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    per_polygon = counts - 2
    polygon = np.repeat(np.arange(counts.size), per_polygon)
    # k-th triangle of a polygon: (v0, v_{k+1}, v_{k+2})
    k = np.arange(polygon.size) - np.repeat(np.cumsum(per_polygon) - per_polygon, per_polygon)
    first = starts[polygon]
    triangles = np.stack([indices[first], indices[first + k + 1], indices[first + k + 2]], axis=1)
    return triangles, polygon


@dataclass(frozen=True, eq=False)
class KindArrays:
    """An array per element kind and one of weights per kind: the fields that the
    :data:`~mocapclean.energy.KINDS` name (``kind.name``, ``kind.weights``), in their order.

    Attributes
    ----------
    edges, faces, hinges : int64 arrays
    edge_weights, face_weights, hinge_weights : float64 arrays
    """

    edges: np.ndarray
    faces: np.ndarray
    hinges: np.ndarray
    edge_weights: np.ndarray
    face_weights: np.ndarray
    hinge_weights: np.ndarray


@dataclass(frozen=True, eq=False)
class ElementSet(KindArrays):
    """Elements carrying the energy, with one weight each, over a mesh of ``n_vertices`` vertices.

    Attributes
    ----------
    n_vertices : int
    edges : (ne, 2) int64 array
    faces : (nf, 3) int64 array
    hinges : (nh, 4) int64 array
        ``(i, j, k, l)``: the interior edge ``(i, j)``, ``k`` opposite it in triangle ``(i, j, k)``
        and ``l`` opposite it in triangle ``(j, i, l)``.
    edge_weights, face_weights, hinge_weights : float64 arrays of shapes (ne,), (nf,), (nh,)
        Multipliers of each element's energy: ones for a full mesh, cubature weights for a subset.
    """

    n_vertices: int
    _scatter: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def create(cls, n_vertices, edges, faces, hinges, edge_weights=None, face_weights=None, hinge_weights=None):
        """Validate and normalize index arrays and weights (default weights are ones)."""
        edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        hinges = np.asarray(hinges, dtype=np.int64).reshape(-1, 4)

        def weights(w, k):
            return np.ones(k) if w is None else np.asarray(w, dtype=np.float64).reshape(k)

        return cls(
            edges,
            faces,
            hinges,
            weights(edge_weights, len(edges)),
            weights(face_weights, len(faces)),
            weights(hinge_weights, len(hinges)),
            int(n_vertices),
        )

    def subset(self, edges=None, faces=None, hinges=None, *, edge_weights=None, face_weights=None, hinge_weights=None):
        """The elements at the given positions (integer arrays) with the given weights (a cubature set)."""

        def pick(array, where):
            return array[np.asarray(where, dtype=np.int64)] if where is not None else array[:0]

        return ElementSet.create(
            self.n_vertices,
            pick(self.edges, edges),
            pick(self.faces, faces),
            pick(self.hinges, hinges),
            edge_weights if edges is not None else None,
            face_weights if faces is not None else None,
            hinge_weights if hinges is not None else None,
        )

    def scatter_matrix(self, kind: str) -> sp.csr_matrix:
        """Sparse ``(n_vertices, k * p)`` matrix summing per-element-vertex rows into vertices.

        ``kind`` is ``'edges'``, ``'faces'`` or ``'hinges'``; cached on first use.
        """
        if kind not in self._scatter:
            index = getattr(self, kind)
            count = index.size
            self._scatter[kind] = sp.csr_matrix(
                (np.ones(count), (index.ravel(), np.arange(count))), shape=(self.n_vertices, count)
            )
        return self._scatter[kind]

    def scatter(self, kind: str, local: np.ndarray) -> np.ndarray:
        """Sum local gradients ``(..., k, p, 3)`` of elements of ``kind`` into ``(..., n, 3)``."""
        k_p = local.shape[-3] * local.shape[-2]
        batch = local.shape[:-3]
        if k_p == 0:
            # No element of this kind (a mesh without interior edges has no hinges).
            return np.zeros(batch + (self.n_vertices, 3))
        flat = local.reshape((-1, k_p, 3))
        out = np.empty((flat.shape[0], self.n_vertices, 3))
        matrix = self.scatter_matrix(kind)
        # One product per group of frames, with the group's coordinates side by side as columns:
        # moving the frame axis inward is a transposing copy, which stays in cache only for small
        # groups (a large frame is a group of its own and needs no copy).
        group = max(1, _SCATTER_GROUP // max(3 * k_p, 1))
        for start in range(0, flat.shape[0], group):
            part = flat[start : start + group]
            columns = np.moveaxis(part, 0, 1).reshape(k_p, -1)
            out[start : start + group] = np.moveaxis((matrix @ columns).reshape(self.n_vertices, -1, 3), 1, 0)
        return out.reshape(batch + (self.n_vertices, 3))


@dataclass(frozen=True, eq=False)
class MeshTopology:
    """Connectivity of a triangulated mesh, computed once (a real precomputation).

    Attributes
    ----------
    n_vertices : int
    faces : (nf, 3) int64 array
        Triangles (polygons fan-triangulated).
    polygon_of_face : (nf,) int64 array
        Source polygon of each triangle.
    edges : (ne, 2) int64 array
        Unique undirected edges, ``edges[:, 0] < edges[:, 1]``.
    boundary_edges : (ne,) bool array
        Edges with a single incident triangle (no bending energy).
    nonmanifold_edges : (q,) int64 array
        Positions in ``edges`` of edges with more than two incident triangles; they carry length
        energy but no bending energy, and callers report them.
    hinges : (nh, 4) int64 array
        One per interior manifold edge, see :class:`ElementSet`.
    hinge_edges : (nh,) int64 array
        Position in ``edges`` of each hinge's edge.
    """

    n_vertices: int
    faces: np.ndarray
    polygon_of_face: np.ndarray
    edges: np.ndarray
    boundary_edges: np.ndarray
    nonmanifold_edges: np.ndarray
    hinges: np.ndarray
    hinge_edges: np.ndarray
    elements: ElementSet = field(repr=False)

    @classmethod
    def from_polygons(cls, face_vertex_counts, face_vertex_indices, n_vertices: int) -> MeshTopology:
        """Topology of a polygon mesh given as USD-style counts and indices."""
        triangles, polygon = triangulate_polygons(face_vertex_counts, face_vertex_indices)
        return cls._build(triangles, polygon, n_vertices)

    @classmethod
    def from_triangles(cls, faces, n_vertices: int | None = None) -> MeshTopology:
        """Topology of a triangle mesh ``faces`` ``(m, 3)``."""
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise MeshError(f"triangles must have shape (m, 3), got {faces.shape}")
        if n_vertices is None:
            n_vertices = int(faces.max()) + 1 if faces.size else 0
        return cls._build(faces, np.arange(len(faces)), n_vertices)

    @classmethod
    def _build(cls, faces: np.ndarray, polygon: np.ndarray, n_vertices: int) -> MeshTopology:
        if faces.size == 0:
            raise MeshError("the mesh has no faces")
        if faces.min() < 0 or faces.max() >= n_vertices:
            bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= n_vertices).any(1))[0])
            raise MeshError(
                f"face {int(polygon[bad])} has a vertex index outside [0, {n_vertices}): {faces[bad].tolist()}"
            )
        repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
        if repeated.any():
            bad = int(np.flatnonzero(repeated)[0])
            raise MeshError(f"face {int(polygon[bad])} repeats a vertex: {faces[bad].tolist()}")

        # Half-edge c of triangle f runs from faces[f, c] to faces[f, c+1]; its opposite vertex is faces[f, c+2].
        origin = faces.ravel()
        target = np.roll(faces, -1, axis=1).ravel()
        opposite = np.roll(faces, -2, axis=1).ravel()
        low, high = np.minimum(origin, target), np.maximum(origin, target)
        key = low * n_vertices + high
        order = np.argsort(key, kind="stable")
        unique_keys, first, counts = np.unique(key[order], return_index=True, return_counts=True)
        edges = np.stack([unique_keys // n_vertices, unique_keys % n_vertices], axis=1)

        interior = np.flatnonzero(counts == 2)
        h1 = order[first[interior]]
        h2 = order[first[interior] + 1]
        # Orientation of the second triangle is rebuilt from the edge, so inconsistently oriented
        # neighbours still give the right (unsigned-area) hinge geometry.
        hinges = np.stack([origin[h1], target[h1], opposite[h1], opposite[h2]], axis=1)
        elements = ElementSet.create(n_vertices, edges, faces, hinges)
        return cls(
            n_vertices=int(n_vertices),
            faces=faces,
            polygon_of_face=np.asarray(polygon, dtype=np.int64),
            edges=edges,
            boundary_edges=counts == 1,
            nonmanifold_edges=np.flatnonzero(counts > 2),
            hinges=hinges,
            hinge_edges=interior,
            elements=elements,
        )

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def unreferenced(self) -> np.ndarray:
        """Vertices of no face ``(k,)`` int64: no energy sees them, so cleaning leaves them where they are."""
        used = np.zeros(self.n_vertices, dtype=bool)
        used[self.faces.ravel()] = True
        return np.flatnonzero(~used)

    def fingerprint(self) -> str:
        """A short hash of the connectivity (vertex count and triangles), to match asset files to caches."""
        import hashlib

        digest = hashlib.sha256()
        digest.update(np.int64(self.n_vertices).tobytes())
        digest.update(np.ascontiguousarray(self.faces, dtype=np.int64).tobytes())
        return digest.hexdigest()[:16]
