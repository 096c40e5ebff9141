"""Test shapes: the paper's bending and twisting blocks, and a smooth bend of any mesh.

Every generator returns ``(points, topology)``: float64 frames ``(T, n, 3)`` and the
:class:`~mocapclean.energy.MeshTopology` of the (triangle) mesh.
"""

from __future__ import annotations

import os

import numpy as np

from mocapclean.energy import MeshTopology

__all__ = [
    "box_mesh",
    "bend",
    "bending_block",
    "twisting_block",
    "bent_mesh_sequence",
    "sample_mesh",
    "ProjectedCurves",
]


def box_mesh(segments=(5, 5, 20), size=(1.0, 1.0, 4.0)):
    """Triangulated surface of an axis-aligned box, base centred at the origin, height along +z.

    Parameters
    ----------
    segments : (3,) ints
        Grid segments along x, y, z. ``(5, 5, 20)`` gives 452 vertices (the paper's block has 450).
    size : (3,) floats
        Extent along x, y, z.

    Returns
    -------
    V : (n, 3) float64 array
    F : (m, 3) int64 array, consistently oriented (outward normals)
    """
    segments = np.asarray(segments, dtype=np.int64)
    points, triangles = [], []
    offset = 0
    for axis in range(3):
        b, c = [a for a in range(3) if a != axis]
        for side in (0, segments[axis]):
            i, j = np.meshgrid(np.arange(segments[b] + 1), np.arange(segments[c] + 1), indexing="ij")
            grid = np.zeros(i.shape + (3,), dtype=np.int64)
            grid[..., axis], grid[..., b], grid[..., c] = side, i, j
            idx = np.arange(i.size).reshape(i.shape) + offset
            q0, q1, q2, q3 = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            tris = np.concatenate(
                [np.stack([q0, q1, q2], -1).reshape(-1, 3), np.stack([q0, q2, q3], -1).reshape(-1, 3)]
            )
            points.append(grid.reshape(-1, 3))
            triangles.append(tris)
            offset += i.size
    lattice = np.concatenate(points)
    unique, inverse = np.unique(lattice, axis=0, return_inverse=True)
    F = inverse.ravel()[np.concatenate(triangles)]
    V = unique / segments * np.asarray(size, dtype=np.float64)
    V[:, :2] -= 0.5 * np.asarray(size[:2])
    # Orient outward: the box is convex, so compare each normal with the direction from the centre.
    x0, x1, x2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    normal = np.cross(x1 - x0, x2 - x0)
    centre = 0.5 * (V.min(0) + V.max(0))
    inward = np.einsum("ij,ij->i", normal, (x0 + x1 + x2) / 3.0 - centre) < 0
    F[inward] = F[inward][:, [0, 2, 1]]
    return V, F


def bend(V, angles, *, axis=2, direction=0, base=None, height=None):
    """Bend a shape along ``axis`` into circular arcs, one per frame.

    The centre line ``axis`` (from ``base`` to ``base + height``) becomes an arc of total angle
    ``angles[t]`` in the plane of ``axis`` and the unit vector ``direction``; positive angles bend
    towards ``+direction``. Written with ``sin(a)/a`` and ``(1 - cos a)/a`` so that zero angles are
    exact (the identity).

    Parameters
    ----------
    V : (n, 3) float64 array
    angles : (T,) float array
        Total bend angle per frame (radians).
    axis : int
        Coordinate axis along which the shape is bent.
    direction : int or (3,) float array
        Coordinate axis or unit vector orthogonal to ``axis``, per call (same for all frames), or
        ``(T, 3)`` unit vectors, one per frame.
    base, height : float, optional
        Start and length of the bent part along ``axis`` (default: the shape's extent).

    Returns
    -------
    (T, n, 3) float64 array
    """
    V = np.asarray(V, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64).reshape(-1)
    z_axis = np.eye(3)[axis]
    u = np.eye(3)[direction] if np.ndim(direction) == 0 else np.asarray(direction, dtype=np.float64)
    u = np.broadcast_to(u, (angles.size, 3))
    lo = V[:, axis].min() if base is None else base
    H = V[:, axis].max() - lo if height is None else height
    z = np.clip(V[:, axis] - lo, 0.0, H)  # above the bent part, points move rigidly with the top
    above = V[:, axis] - lo - z
    s = V @ u.T  # (n, T): coordinate along the bend direction
    a = angles[None, :] * z[:, None] / H
    sinc = np.sinc(a / np.pi)
    versine = 0.5 * a * np.sinc(a / (2 * np.pi)) ** 2  # (1 - cos a) / a
    cos, sin = np.cos(a), np.sin(a)
    s_new = z[:, None] * versine + s * cos + above[:, None] * sin
    z_new = z[:, None] * sinc - s * sin + above[:, None] * cos
    rest = V[None, :, :] - s.T[:, :, None] * u[:, None, :] - V[None, :, axis, None] * z_axis
    return rest + s_new.T[:, :, None] * u[:, None, :] + (lo + z_new.T)[:, :, None] * z_axis


def bending_block(n_frames=155, *, max_angle=np.pi / 3):
    """The paper's bending block (Figure 3): bent over, upright, bent over another way.

    The block bends over towards -x, straightens up to upright at the middle frame at constant
    angular speed, then bends over towards +y: the velocity jumps at the upright frame (a C1
    corner of the curve). Bending back along the same axis would be a straight segment
    with no corner, so the second half bends the other way, as in the paper.

    Returns
    -------
    points : (n_frames, 452, 3) float64 array
    topology : MeshTopology
    """
    V, F = box_mesh()
    t = np.linspace(-1.0, 1.0, n_frames)
    directions = np.where((t < 0)[:, None], [[-1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    return bend(V, max_angle * np.abs(t), direction=directions), MeshTopology.from_triangles(F, len(V))


def twisting_block(n_frames=6, *, max_angle=np.pi / 2):
    """A block twisted about its long axis by an angle periodic over the frames (a closed curve).

    Frame ``t`` is twisted by ``max_angle * sin(2 pi t / n_frames)`` from bottom to top (paper,
    Figure 4); the frame after the last would be the first again.

    Returns
    -------
    points : (n_frames, 452, 3) float64 array
    topology : MeshTopology
    """
    V, F = box_mesh()
    twist = max_angle * np.sin(2 * np.pi * np.arange(n_frames) / n_frames)
    a = twist[:, None] * (V[:, 2] / V[:, 2].max())[None, :]
    c, s = np.cos(a), np.sin(a)
    points = np.stack([c * V[:, 0] - s * V[:, 1], s * V[:, 0] + c * V[:, 1], np.broadcast_to(V[:, 2], a.shape)], -1)
    return points, MeshTopology.from_triangles(F, len(V))


def bent_mesh_sequence(V, F, n_frames, *, max_angle=np.pi / 4):
    """Animate any mesh by a smooth bend along its longest extent.

    The bend angle is ``max_angle * sin(2 pi t / (n_frames - 1))``: smooth, from straight through
    bent one way and the other back to straight. The bend plane is that of the two longest
    bounding-box axes.

    Parameters
    ----------
    V : (n, 3) float array
    F : (m, 3) int array
    n_frames : int

    Returns
    -------
    points : (n_frames, n, 3) float64 array
    topology : MeshTopology
    """
    V = np.asarray(V, dtype=np.float64)
    order = np.argsort(np.ptp(V, axis=0))
    t = np.arange(n_frames) / max(n_frames - 1, 1)
    points = bend(V, max_angle * np.sin(2 * np.pi * t), axis=int(order[2]), direction=int(order[1]))
    return points, MeshTopology.from_triangles(F, len(V))


def sample_mesh(name="cow.obj"):
    """A real scanned mesh shipped with pymeshlab (``cow.obj``: 2,904 vertices, closed manifold).

    Returns
    -------
    V : (n, 3) float64 array
    F : (m, 3) int64 array
    """
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", name))
    mesh = ms.current_mesh()
    return np.array(mesh.vertex_matrix(), dtype=np.float64), np.array(mesh.face_matrix(), dtype=np.int64)


class ProjectedCurves:
    """Reduced curves ``(G, T, r)`` evaluated at full order and projected onto a subspace's basis.

    The oracle of the reduced curve space (:class:`~mocapclean.geodesic.reduced.ReducedCurveSpace`):
    its energy (4), and its residuals as ``U^T`` times the full-order ones
    (:class:`~mocapclean.geodesic.newton.CurveSpace`); the merit as
    :meth:`~mocapclean.geodesic.newton.CurveSpace.evaluate` defines it, in reduced coordinates.
    """

    def __init__(self, elements, subspace, *, material=None):
        from mocapclean.energy import DEFAULT_MATERIAL
        from mocapclean.geodesic.newton import CurveSpace

        self.subspace = subspace
        self.full = CurveSpace(elements, material=DEFAULT_MATERIAL if material is None else material)

    def positions(self, states):
        return self.subspace.decode(states)

    def evaluate(self, states, symmetric=False):
        G, T = states.shape[:2]
        merit, energy, gradient = self.full.evaluate(self.positions(states).reshape(G, T, -1), symmetric)
        residual = gradient @ self.subspace.basis
        if not (symmetric or T == 3):
            merit = np.einsum("gir,gir->g", residual, residual)
        return merit, energy, residual


def coarse_sample_mesh(target_vertices):
    """The demo's sample mesh coarsened by edge collapse to about ``target_vertices`` vertices.

    Returns
    -------
    V : (n, 3) float64 array
    F : (m, 3) int64 array
    diagonal : float
        Of ``V``'s bounding box.
    """
    from mocapclean import demo_data
    from mocapclean.energy import MeshTopology
    from mocapclean.reduce.ghost import ghost_mesh

    points, faces = demo_data.sample_mesh()
    coarse = ghost_mesh(points, MeshTopology.from_triangles(faces, len(points)), target_vertices=target_vertices)
    rest = points[coarse.vertices]
    return rest, coarse.topology.faces, float(np.linalg.norm(np.ptp(rest, axis=0)))
