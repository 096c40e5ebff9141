"""Meshes as they come from production: polygons, boundaries, several shells, non-manifold edges,
collapsed triangles and malformed face lists."""

import math

import numpy as np
import pymeshlab
import pytest

from mocapclean.energy import (
    MeshTopology,
    ShellsMaterial,
    rest_targets,
    shells_energy,
    shells_gradient,
    shells_hessian,
    shells_rest_gradient,
)
from mocapclean.energy.reference import reference_energy, reference_gradient, reference_mesh, reference_rest_gradient
from mocapclean.errors import MeshError


def relative_error(actual, expected):
    return np.abs(actual - expected).max() / np.abs(expected).max()


def sphere():
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=1)
    mesh = ms.current_mesh()
    return mesh.vertex_matrix().copy(), mesh.face_matrix().astype(np.int64)


def quad_grid(nx, ny):
    """Vertices of an nx-by-ny lattice in z = 0 and its quads as USD counts and indices."""
    x, y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    quads = [
        (i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1)
        for i in range(nx - 1)
        for j in range(ny - 1)
    ]
    return V, quads


def wavy(V, seed):
    """A deformation of a flat lattice that stretches and bends it everywhere."""
    rng = np.random.default_rng(seed)
    out = V * [1.1, 0.9, 1.0]
    out[:, 2] = 0.4 * np.sin(V[:, 0]) * np.cos(0.7 * V[:, 1])
    return out + 0.05 * rng.normal(size=V.shape)


def assert_matches_reference(rest, deformed, triangles, topology):
    energy, floored = reference_energy(rest, deformed, triangles)
    assert int(rest_targets(rest, topology.elements).floored) == floored
    assert shells_energy(rest, deformed, topology.elements) == pytest.approx(energy, rel=1e-10)
    _, grad = reference_gradient(rest, deformed, triangles)
    assert relative_error(shells_gradient(rest, deformed, topology.elements), grad) < 1e-10
    rest_grad = reference_rest_gradient(rest, deformed, triangles)
    assert relative_error(shells_rest_gradient(rest, deformed, topology.elements), rest_grad) < 1e-10


def test_quad_mesh_is_fan_triangulated_for_the_energy():
    V, quads = quad_grid(4, 5)
    # One pentagon too: a quad with an extra vertex lifted above its middle.
    V = np.vstack([V, [1.5, 1.5, 0.3]])
    pentagon = quads.pop(4)
    polygons = quads + [pentagon[:2] + (len(V) - 1,) + pentagon[2:]]
    topology = MeshTopology.from_polygons([len(p) for p in polygons], np.concatenate(polygons), len(V))
    triangles = [(p[0], p[k], p[k + 1]) for p in polygons for k in range(1, len(p) - 1)]
    np.testing.assert_array_equal(topology.faces, triangles)
    np.testing.assert_array_equal(
        topology.polygon_of_face, [q for q, p in enumerate(polygons) for _ in range(len(p) - 2)]
    )
    # Lattice edges, one diagonal per quad, and the pentagon's two new sides and two diagonals.
    lattice_edges = 3 * 5 + 4 * 4
    assert len(topology.edges) == lattice_edges + len(quads) + 2 + 2
    assert_matches_reference(V, wavy(V, 0), triangles, topology)


def test_open_sheet_has_no_bending_on_its_boundary():
    V, quads = quad_grid(5, 4)
    triangles = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    topology = MeshTopology.from_triangles(triangles, len(V))
    ends = V[topology.edges]
    # On the rectangle's border both ends share x = 0, y = 0, x = 4 or y = 3.
    on_side = np.any(np.all(ends[:, :, :2] == [[0, 0]], axis=1) | np.all(ends[:, :, :2] == [[4, 3]], axis=1), axis=1)
    np.testing.assert_array_equal(topology.boundary_edges, on_side)
    assert topology.boundary_edges.sum() == 2 * 4 + 2 * 3
    np.testing.assert_array_equal(topology.hinge_edges, np.flatnonzero(~topology.boundary_edges))
    mesh = reference_mesh(triangles)
    assert sorted(map(tuple, topology.edges[topology.boundary_edges].tolist())) == mesh.boundary
    assert_matches_reference(V, wavy(V, 1), triangles, topology)


def test_turning_a_corner_triangle_about_its_interior_edge_bends_one_hinge():
    V, quads = quad_grid(3, 3)
    triangles = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    topology = MeshTopology.from_triangles(triangles, len(V))
    # A corner vertex in a single triangle: its two edges there are boundary edges.
    corner = int(np.flatnonzero(np.bincount(np.ravel(triangles), minlength=len(V)) == 1)[0])
    a, b = [v for v in next(t for t in triangles if corner in t) if v != corner]
    # Turning it about the triangle's interior edge (a, b) keeps every length and area.
    phi = 0.7
    axis = (V[b] - V[a]) / np.linalg.norm(V[b] - V[a])
    r = V[corner] - V[a]
    turned = r * math.cos(phi) + np.cross(axis, r) * math.sin(phi) + axis * (axis @ r) * (1 - math.cos(phi))
    deformed = V.copy()
    deformed[corner] = V[a] + turned
    # One hinge bends by phi; both its triangles have area 1/2: k_B phi^2 3 |e|^2 / (1/2 + 1/2).
    expected = phi**2 * 3 * np.sum((V[b] - V[a]) ** 2)
    assert shells_energy(V, deformed, topology.elements) == pytest.approx(expected, rel=1e-12)
    assert shells_energy(V, deformed, topology.elements, ShellsMaterial(k_bending=0.0)) < 1e-25


def test_disconnected_shells_add_up():
    V, F = sphere()
    rng = np.random.default_rng(2)
    second = V * 0.8 + [3.0, 0.0, 0.0]
    rest = np.vstack([V, second])
    deformed = rest * 1.1 + 0.05 * rng.normal(size=rest.shape)
    both = MeshTopology.from_triangles(np.vstack([F, F + len(V)]), 2 * len(V))
    one = MeshTopology.from_triangles(F, len(V)).elements
    assert int(rest_targets(rest, both.elements).floored) == 0
    parts = [slice(0, len(V)), slice(len(V), None)]
    energy = sum(shells_energy(rest[p], deformed[p], one) for p in parts)
    assert shells_energy(rest, deformed, both.elements) == pytest.approx(energy, rel=1e-13)
    for gradient in (shells_gradient, shells_rest_gradient):
        joint = gradient(rest, deformed, both.elements)
        np.testing.assert_allclose(
            np.vstack([gradient(rest[p], deformed[p], one) for p in parts]), joint, rtol=1e-12, atol=1e-12
        )
    H = shells_hessian(rest, deformed, both.elements)
    size = 3 * len(V)
    assert abs(H[:size, size:]).max() == 0.0
    assert abs(H[size:, size:] - shells_hessian(rest[parts[1]], deformed[parts[1]], one)).max() <= 1e-12 * abs(H).max()


def _fan():
    """Three wings on the spine (0, 1), plus a fourth triangle hinged on the wing (0, 1, 2)."""
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.4, -0.5, -0.8], [0.6, -0.5, 0.8], [1.2, 1.1, 0.2]])
    triangles = [(0, 1, 2), (1, 0, 3), (0, 1, 4), (2, 1, 5)]
    return V, triangles


def test_nonmanifold_edge_is_reported_and_gets_no_hinge():
    V, triangles = _fan()
    topology = MeshTopology.from_triangles(triangles)
    np.testing.assert_array_equal(topology.edges[topology.nonmanifold_edges], [[0, 1]])
    assert reference_mesh(triangles).nonmanifold == [(0, 1)]
    spine = {0, 1}
    assert not any(set(h[:2]) == spine for h in topology.hinges.tolist())
    assert [sorted(h[:2]) for h in topology.hinges.tolist()] == [[1, 2]]
    assert_matches_reference(V, wavy(V, 3), triangles, topology)
    # A wing turned rigidly about the spine costs nothing: the spine carries no bending.
    turned = V.copy()
    c, s = math.cos(0.9), math.sin(0.9)
    turned[4] = [V[4, 0], c * V[4, 1] - s * V[4, 2], s * V[4, 1] + c * V[4, 2]]
    assert shells_energy(V, turned, topology.elements) < 1e-25
    # Whereas turning the fourth triangle about its manifold edge (1, 2) does cost bending.
    bent = V.copy()
    bent[5, 2] += 0.5
    assert shells_energy(V, bent, topology.elements, ShellsMaterial(k_length=0.0, k_area=0.0)) > 1e-2


def _collapse(rest, face, how):
    i, j, k = face
    out = rest.copy()
    out[k] = 0.5 * (out[i] + out[j]) if how == "flat" else out[i]
    return out


@pytest.mark.parametrize("how", ["flat", "coincident"])
def test_collapsed_rest_triangle_stays_finite_and_is_counted(how):
    V, F = sphere()
    rng = np.random.default_rng(4)
    rest = _collapse(V, F[0], how)
    deformed = V * 1.05 + 0.05 * rng.normal(size=V.shape)
    elements = MeshTopology.from_triangles(F, len(V)).elements
    floored = int(rest_targets(rest, elements).floored)
    # The triangle's area; for coincident vertices also the zero-length edge, the triangle across
    # it (two of its vertices coincide too) and the hinge of those two.
    assert floored == (1 if how == "flat" else 4)
    energy, reference_floored = reference_energy(rest, deformed, F)
    assert reference_floored == floored
    assert shells_energy(rest, deformed, elements) == pytest.approx(energy, rel=1e-10)
    for value in (
        shells_energy(rest, deformed, elements),
        shells_gradient(rest, deformed, elements),
        shells_rest_gradient(rest, deformed, elements),
        shells_hessian(rest, deformed, elements).data,
        shells_hessian(rest, deformed, elements, gauss_newton=True).data,
        # And the collapsed shape as the deformed one.
        shells_energy(deformed, rest, elements),
        shells_gradient(deformed, rest, elements),
        shells_hessian(deformed, rest, elements).data,
    ):
        assert np.isfinite(value).all()
    _, grad = reference_gradient(rest, deformed, F)
    assert relative_error(shells_gradient(rest, deformed, elements), grad) < 1e-10


def test_nearly_collapsed_rest_triangle_floors_like_the_reference():
    """Below the floor the divisors follow the mean of all rest quantities, in d1 E too."""
    V, F = sphere()
    rng = np.random.default_rng(5)
    rest = _collapse(V, F[0], "flat")
    rest[F[0, 2]] += 1e-5 * rng.normal(size=3)
    deformed = V * 1.05 + 0.05 * rng.normal(size=V.shape)
    topology = MeshTopology.from_triangles(F, len(V))
    assert int(rest_targets(rest, topology.elements).floored) == 1
    assert_matches_reference(rest, deformed, F, topology)


def test_capture_with_a_collapsed_frame_serves_as_rest_for_its_neighbours():
    V, F = sphere()
    rng = np.random.default_rng(6)
    frames = V + 0.03 * rng.normal(size=(5,) + V.shape)
    frames[2, F[3]] = frames[2, F[3]].mean(axis=0)  # all three vertices at one point
    elements = MeshTopology.from_triangles(F, len(V)).elements
    floored = rest_targets(frames, elements).floored
    assert floored[2] > 0 and (floored[[0, 1, 3, 4]] == 0).all()
    for rest, deformed in ((frames[:-1], frames[1:]), (frames[1:], frames[:-1])):
        assert np.isfinite(shells_energy(rest, deformed, elements)).all()
        assert np.isfinite(shells_gradient(rest, deformed, elements)).all()
        assert np.isfinite(shells_rest_gradient(rest, deformed, elements)).all()
        assert np.isfinite(shells_hessian(rest, deformed, elements).data).all()


@pytest.mark.parametrize(
    "counts, indices, n, message",
    [
        ([3, 3], [0, 1, 2, 2, 1, 1], 4, "face 1 repeats a vertex"),
        ([3, 5], [0, 1, 2, 0, 2, 3, 4, 2], 5, "face 1 repeats a vertex"),
        ([3, 3], [0, 1, 2, 2, 1, 7], 4, "face 1 has a vertex index outside"),
        ([3, 3], [0, 1, 2, 2, 1, -1], 4, "face 1 has a vertex index outside"),
        ([3, 2], [0, 1, 2, 2, 1], 4, "face 1 has 2 vertices"),
        ([4], [0, 1, 2], 4, "sum to 4"),
        ([], [], 4, "no faces"),
    ],
)
def test_malformed_polygons_raise_mesh_errors(counts, indices, n, message):
    with pytest.raises(MeshError, match=message):
        MeshTopology.from_polygons(np.array(counts, dtype=int), np.array(indices, dtype=int), n)


@pytest.mark.parametrize(
    "triangles, n, message",
    [
        ([[0, 1, 2], [0, 0, 3]], 4, "face 1 repeats a vertex"),
        ([[0, 1, 2], [0, 3, 4]], 4, "face 1 has a vertex index outside"),
        ([[0, 1, 2, 3]], 4, "shape"),
    ],
)
def test_malformed_triangles_raise_mesh_errors(triangles, n, message):
    with pytest.raises(MeshError, match=message):
        MeshTopology.from_triangles(triangles, n)
