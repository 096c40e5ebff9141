"""The ghost mesh: a coarse mesh whose vertices are a subset of the fine mesh's (paper, section 6).

The reduced energy and forces are evaluated on a coarse version of the reference shape
(Hildebrandt et al. 2011): the subspace restricted to the coarse vertices is isomorphic to the fine
one, and a reduced state means the same coefficients on both meshes. Quadric edge collapse with
the collapsed vertex kept at an endpoint (``optimalplacement=False``) makes every coarse vertex a
fine vertex. The map back to fine indices is carried through the collapse as the vertex quality
(each fine vertex's index, exact in float64), so vertices with duplicate coordinates are told apart;
it is then checked against the exact coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocapclean.config import DEFAULT_GHOST_VERTICES
from mocapclean.energy import MeshTopology
from mocapclean.errors import MeshError

__all__ = ["GhostMesh", "ghost_mesh"]

#: A ghost triangle below this fraction of the mean area is a sliver (well below a scanned mesh's smallest).
_SLIVER = 1e-3


@dataclass(frozen=True, eq=False)
class GhostMesh:
    """A coarse mesh on a subset of the fine vertices.

    Attributes
    ----------
    vertices : (m,) int64 array
        Fine index of every coarse vertex (strictly increasing).
    topology : MeshTopology
        Connectivity of the coarse mesh over ``m`` vertices, indexing ``vertices``.
    """

    vertices: np.ndarray
    topology: MeshTopology

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)


def ghost_mesh(
    reference: np.ndarray, topology: MeshTopology, *, target_vertices: int = DEFAULT_GHOST_VERTICES
) -> GhostMesh:
    """Coarsen a mesh by quadric edge collapse, keeping coarse vertices on fine vertices.

    Parameters
    ----------
    reference : (n, 3) float array
        Shape that drives the collapse (the subspace's reference ``x_sigma``).
    topology : MeshTopology
        The fine mesh.
    target_vertices : int
        Wanted number of coarse vertices (approximate). A mesh not larger than this is returned
        as it is (identity map, same topology).

    Returns
    -------
    GhostMesh

    Raises
    ------
    MeshError
        When the collapse produces a mesh that cannot carry the energy (non-manifold edges that the
        fine mesh does not have, or coarse vertices that are not fine vertices).
    """
    reference = np.asarray(reference, dtype=np.float64)
    if reference.shape != (topology.n_vertices, 3):
        raise MeshError(f"reference of shape {reference.shape} does not match a mesh of {topology.n_vertices} vertices")
    if target_vertices < 4:
        raise MeshError(f"a ghost mesh needs at least 4 vertices, asked for {target_vertices}")
    if topology.n_vertices <= target_vertices:
        return GhostMesh(np.arange(topology.n_vertices), topology)
    fine_index, coordinates, faces = _collapse(reference, topology, target_vertices, planar=False)
    if _sliver_ratio(reference[fine_index], faces) < _SLIVER:
        # Flat regions have zero quadric error for any collapse and can end as slivers, on which
        # geodesics do not converge: collapse again with pymeshlab's planar term and a higher
        # quality threshold. Only then: elsewhere the planar term moves the ghost vertices and
        # makes the cleaning worse (docs/method.md).
        fine_index, coordinates, faces = _collapse(reference, topology, target_vertices, planar=True)
    if (
        fine_index.min() < 0
        or fine_index.max() >= topology.n_vertices
        or not np.array_equal(reference[fine_index], coordinates)
        or len(np.unique(fine_index)) != len(fine_index)
    ):
        raise MeshError("edge collapse moved vertices off the fine mesh; cannot map the ghost mesh back")
    # Coarse vertices in increasing fine order, so the restriction of the basis is a sorted gather.
    order = np.argsort(fine_index)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[faces]
    ghost = MeshTopology.from_triangles(faces, len(order))
    if len(ghost.nonmanifold_edges) > len(topology.nonmanifold_edges):
        raise MeshError(
            f"the ghost mesh has {len(ghost.nonmanifold_edges)} non-manifold edges (fine mesh: "
            f"{len(topology.nonmanifold_edges)})"
        )
    return GhostMesh(fine_index[order], ghost)


def _collapse(reference: np.ndarray, topology: MeshTopology, target_vertices: int, *, planar: bool):
    """pymeshlab's quadric edge collapse: fine index, coordinates of the coarse vertices and the coarse faces.

    The fine indices are carried through the collapse as the vertex quality.
    """
    import pymeshlab

    used = np.unique(topology.faces)
    local = np.full(topology.n_vertices, -1, dtype=np.int64)
    local[used] = np.arange(len(used))
    mesh = pymeshlab.Mesh(
        vertex_matrix=reference[used],
        face_matrix=local[topology.faces].astype(np.int32),
        v_scalar_array=used.astype(np.float64),
    )
    ms = pymeshlab.MeshSet()
    ms.add_mesh(mesh)
    faces_per_vertex = topology.n_faces / len(used)
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=max(4, int(round(target_vertices * faces_per_vertex))),
        optimalplacement=False,
        planarquadric=planar,
        # With the planar term, a higher quality threshold than pymeshlab's default 0.3: chosen on
        # the bent box (docs/method.md), not derived.
        qualitythr=0.5 if planar else 0.3,
        preservetopology=True,
        preserveboundary=True,
        autoclean=True,
    )
    ms.meshing_remove_unreferenced_vertices()
    coarse = ms.current_mesh()
    return (
        np.rint(coarse.vertex_scalar_array()).astype(np.int64),
        np.array(coarse.vertex_matrix(), dtype=np.float64),
        np.array(coarse.face_matrix(), dtype=np.int64),
    )


def _sliver_ratio(X: np.ndarray, faces: np.ndarray) -> float:
    """Smallest triangle area of a mesh ``(X, faces)`` relative to its mean."""
    areas = np.linalg.norm(np.cross(X[faces[:, 1]] - X[faces[:, 0]], X[faces[:, 2]] - X[faces[:, 0]]), axis=1)
    return float(areas.min() / max(areas.mean(), np.finfo(float).tiny)) if len(areas) else 1.0
