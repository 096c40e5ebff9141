"""Discrete Shells energy: the vectorized core against the per-element reference, derivatives by
finite differences, invariances, closed-form cases, combined targets and batching."""

import math

import numpy as np
import pymeshlab
import pytest
from scipy.spatial.transform import Rotation

from mocapclean.energy import (
    MeshTopology,
    ShellsMaterial,
    combine_targets,
    rest_targets,
    shells_energy,
    shells_gradient,
    shells_hessian,
    shells_rest_gradient,
    targets_energy,
    targets_gradient,
)
from mocapclean.energy.reference import (
    reference_energy,
    reference_gradient,
    reference_hessian,
    reference_rest_gradient,
)

STEPS = (1e-2, 1e-3, 1e-4)


def sphere(subdiv=1):
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=subdiv)
    mesh = ms.current_mesh()
    return mesh.vertex_matrix().copy(), mesh.face_matrix().astype(np.int64)


def torus():
    ms = pymeshlab.MeshSet()
    ms.create_torus(hsubdiv=10, vsubdiv=6)
    mesh = ms.current_mesh()
    return mesh.vertex_matrix().copy(), mesh.face_matrix().astype(np.int64)


def grid(nx, ny, spacing=1.0):
    """Flat open sheet in z = 0 of (nx-1)(ny-1) squares split along alternating diagonals."""
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing, indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    faces = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            a, b, c, d = i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1
            faces += [(a, b, c), (a, c, d)] if (i + j) % 2 else [(a, b, d), (b, c, d)]
    return V, np.array(faces)


MESHES = {"sphere": sphere, "torus": torus, "sheet": lambda: grid(5, 4, 0.4)}


def random_pair(V, seed):
    """A perturbed rest shape and a stretched, bent, noisy deformed shape of mesh vertices ``V``."""
    rng = np.random.default_rng(seed)
    scale = np.ptp(V, axis=0).max()
    rest = V + 0.04 * scale * rng.normal(size=V.shape)
    bend = np.stack([np.zeros(len(V)), np.zeros(len(V)), 0.3 * np.sin(V[:, 0] / scale * 3)], axis=1) * scale
    deformed = rest * [1.1, 0.95, 1.0] + bend + 0.04 * scale * rng.normal(size=V.shape)
    return rest, deformed


def setup(name, seed=0):
    V, F = MESHES[name]()
    rest, deformed = random_pair(V, seed)
    return rest, deformed, F, MeshTopology.from_triangles(F, len(V)).elements


def relative_error(actual, expected):
    return np.abs(actual - expected).max() / np.abs(expected).max()


def converges(errors, scale):
    """Central differences: each tenfold smaller step cuts the error ~100-fold, or it is at round-off."""
    for coarse, fine in zip(errors, errors[1:]):
        assert fine <= coarse / 50.0 or fine <= 1e-9 * scale, errors


# -- against the reference -------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["sphere", "sheet"])
@pytest.mark.parametrize("seed", [0, 1])
def test_energy_and_gradients_match_the_reference(name, seed):
    rest, deformed, F, elements = setup(name, seed)
    energy, floored = reference_energy(rest, deformed, F)
    assert floored == 0
    assert shells_energy(rest, deformed, elements) == pytest.approx(energy, rel=1e-10)
    energy_by_elements, grad = reference_gradient(rest, deformed, F)
    assert energy_by_elements == pytest.approx(energy, rel=1e-12)
    assert relative_error(shells_gradient(rest, deformed, elements), grad) < 1e-10
    assert (
        relative_error(shells_rest_gradient(rest, deformed, elements), reference_rest_gradient(rest, deformed, F))
        < 1e-10
    )


def test_triangles_without_hinges_match_the_reference():
    """A mesh with no interior edge (two loose triangles) has no hinge: its gradients still scatter."""
    F = np.array([[0, 1, 2], [3, 4, 5]])
    rng = np.random.default_rng(7)
    rest = rng.standard_normal((6, 3))
    deformed = rest + 0.1 * rng.standard_normal((6, 3))
    elements = MeshTopology.from_triangles(F, 6).elements
    assert len(elements.hinges) == 0
    _, grad = reference_gradient(rest, deformed, F)
    assert relative_error(shells_gradient(rest, deformed, elements), grad) < 1e-10
    expected = reference_rest_gradient(rest, deformed, F)
    assert relative_error(shells_rest_gradient(rest, deformed, elements), expected) < 1e-10


def test_hessian_matches_the_reference():
    rest, deformed, F, elements = setup("sphere")
    H = shells_hessian(rest, deformed, elements)
    assert relative_error(H.toarray(), reference_hessian(rest, deformed, F)) < 1e-6


def test_reference_is_sensitive_to_the_rest_shape():
    """Guards the comparisons above against a reference that ignores an argument."""
    rest, deformed, F, _ = setup("sphere")
    assert reference_energy(rest, deformed, F)[0] != pytest.approx(
        reference_energy(rest * 1.01, deformed, F)[0], rel=1e-6
    )
    assert reference_energy(rest, rest, F)[0] == 0.0


# -- finite differences ----------------------------------------------------------------------------


def _directional_errors(f, exact, x, direction):
    return [abs((f(x + h * direction) - f(x - h * direction)) / (2 * h) - exact) for h in STEPS]


@pytest.mark.parametrize("name", list(MESHES))
def test_deformed_gradient_by_central_differences(name):
    rest, deformed, _, elements = setup(name, 2)
    direction = np.random.default_rng(5).normal(size=deformed.shape)
    exact = np.sum(shells_gradient(rest, deformed, elements) * direction)
    errors = _directional_errors(lambda x: shells_energy(rest, x, elements), exact, deformed, direction)
    converges(errors, abs(exact))


@pytest.mark.parametrize("name", list(MESHES))
def test_rest_gradient_by_central_differences(name):
    rest, deformed, _, elements = setup(name, 3)
    direction = np.random.default_rng(6).normal(size=rest.shape)
    exact = np.sum(shells_rest_gradient(rest, deformed, elements) * direction)
    errors = _directional_errors(lambda x: shells_energy(x, deformed, elements), exact, rest, direction)
    converges(errors, abs(exact))


@pytest.mark.parametrize("name", list(MESHES))
def test_hessian_by_central_differences_of_the_gradient(name):
    rest, deformed, _, elements = setup(name, 4)
    H = shells_hessian(rest, deformed, elements)
    assert abs(H - H.T).max() <= 1e-12 * abs(H).max()
    direction = np.random.default_rng(7).normal(size=deformed.shape)
    exact = H @ direction.ravel()
    errors = [
        np.abs(
            (
                shells_gradient(rest, deformed + h * direction, elements)
                - shells_gradient(rest, deformed - h * direction, elements)
            ).ravel()
            / (2 * h)
            - exact
        ).max()
        for h in STEPS
    ]
    converges(errors, np.abs(exact).max())


@pytest.mark.parametrize("name", list(MESHES))
def test_gauss_newton_hessian_is_psd_and_exact_at_rest(name):
    rest, deformed, _, elements = setup(name, 5)
    gn = shells_hessian(rest, deformed, elements, gauss_newton=True).toarray()
    eigenvalues = np.linalg.eigvalsh(gn)
    assert eigenvalues.min() >= -1e-12 * eigenvalues.max()
    # The full Hessian is indefinite away from rest, which is why the Gauss-Newton part exists.
    assert np.linalg.eigvalsh(shells_hessian(rest, deformed, elements).toarray()).min() < -1e-6 * eigenvalues.max()
    # At the rest shape every residual vanishes and the two coincide.
    full_at_rest = shells_hessian(rest, rest, elements).toarray()
    gn_at_rest = shells_hessian(rest, rest, elements, gauss_newton=True).toarray()
    np.testing.assert_allclose(full_at_rest, gn_at_rest, atol=1e-12 * abs(gn_at_rest).max())


def test_gauss_newton_hessian_of_a_batch_is_the_block_diagonal_of_its_shapes():
    from mocapclean.energy import geometry as geo
    from mocapclean.energy import targets_hessian

    rest, deformed, F, elements = setup("torus", 7)
    n = len(rest)
    shapes = np.stack([deformed, rest + 0.5 * (deformed - rest), rest])
    targets = rest_targets(rest, elements)  # one rest shape, broadcast over the batch

    def gauss_newton(X):  # sum over elements of 2 a grad f grad f^T, one element at a time
        H = np.zeros((3 * n, 3 * n))
        for gradients, index, stiffness in (
            (geo.edge_length_gradients, elements.edges, targets.length_stiffness),
            (geo.triangle_area_gradients, elements.faces, targets.area_stiffness),
            (geo.dihedral_angle_gradients, elements.hinges, targets.bend_stiffness),
        ):
            _, local = gradients(X, index)
            for element, g, a in zip(index, local, stiffness):
                columns = (3 * element[:, None] + np.arange(3)).ravel()
                H[np.ix_(columns, columns)] += 2.0 * a * np.outer(g.ravel(), g.ravel())
        return H

    batch = targets_hessian(shapes, elements, targets, gauss_newton=True).toarray()
    expected = np.zeros_like(batch)
    for b, X in enumerate(shapes):
        expected[3 * n * b : 3 * n * (b + 1), 3 * n * b : 3 * n * (b + 1)] = gauss_newton(X)
    np.testing.assert_allclose(batch, expected, atol=1e-12 * abs(expected).max())


# -- properties ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(MESHES))
def test_energy_vanishes_at_rest_and_is_nonnegative(name):
    rest, deformed, _, elements = setup(name, 6)
    assert shells_energy(rest, rest, elements) == 0.0
    assert np.abs(shells_gradient(rest, rest, elements)).max() == 0.0
    assert np.abs(shells_rest_gradient(rest, rest, elements)).max() == 0.0
    rng = np.random.default_rng(6)
    others = rest + rng.normal(size=(20,) + rest.shape) * rng.uniform(1e-4, 0.3, size=(20, 1, 1))
    energies = shells_energy(rest, others, elements)
    assert (energies > 0).all()
    assert shells_energy(rest, deformed, elements) > 0


def _rigid(seed):
    rng = np.random.default_rng(seed)
    return Rotation.random(random_state=seed).as_matrix(), rng.normal(size=3) * 3.0


@pytest.mark.parametrize("name", list(MESHES))
def test_rigid_motions_leave_the_energy_unchanged(name):
    rest, deformed, _, elements = setup(name, 7)
    R, t = _rigid(7)
    energy = shells_energy(rest, deformed, elements)
    grad = shells_gradient(rest, deformed, elements)
    assert shells_energy(rest, deformed @ R.T + t, elements) == pytest.approx(energy, rel=1e-11)
    assert shells_energy(rest @ R.T + t, deformed @ R.T + t, elements) == pytest.approx(energy, rel=1e-11)
    # The gradient turns with the deformed shape; its rest-side twin with both.
    assert relative_error(shells_gradient(rest, deformed @ R.T + t, elements), grad @ R.T) < 1e-11
    rest_grad = shells_rest_gradient(rest, deformed, elements)
    assert relative_error(shells_rest_gradient(rest @ R.T + t, deformed @ R.T + t, elements), rest_grad @ R.T) < 1e-11
    # A mirror image of the deformed shape bends the other way: only the angles' sign flips.
    mirrored = deformed * [1.0, 1.0, -1.0]
    assert shells_energy(rest, mirrored, elements) != pytest.approx(energy, rel=1e-3)


# -- closed forms ----------------------------------------------------------------------------------


@pytest.mark.parametrize("s", [0.5, 1.3, 2.0])
def test_uniform_scaling_of_a_flat_sheet(s):
    V, F = grid(4, 5, 0.7)
    elements = MeshTopology.from_triangles(F, len(V)).elements
    lengths = np.linalg.norm(V[elements.edges[:, 1]] - V[elements.edges[:, 0]], axis=1)
    areas = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    expected = 0.5 * np.sum((s - 1) ** 2 * lengths) + 0.5 * np.sum((s**2 - 1) ** 2 * areas)
    assert shells_energy(V, s * V, elements) == pytest.approx(expected, rel=1e-13)
    assert reference_energy(V, s * V, F)[0] == pytest.approx(expected, rel=1e-13)
    # No bending: the energy is the same with the bending stiffness switched off.
    no_bending = ShellsMaterial(k_bending=0.0)
    assert shells_energy(V, s * V, elements, no_bending) == pytest.approx(expected, rel=1e-13)


def _hinge(rest_angle, angle):
    """Two triangles on the edge (0, 1) of length 2 with wing ``l`` turned about it by the angles."""

    def shape(a):
        return np.array([[0.0, 0, 0], [2, 0, 0], [0.5, 1.0, 0], [1.2, -1.5 * math.cos(a), 1.5 * math.sin(a)]])

    return shape(rest_angle), shape(angle), np.array([[0, 1, 2], [1, 0, 3]])


@pytest.mark.parametrize("rest_angle, angle", [(0.0, 0.4), (0.0, -0.4), (0.5, 1.7), (-1.0, 2.0)])
def test_folding_a_hinge_gives_exactly_the_bending_term(rest_angle, angle):
    rest, deformed, F = _hinge(rest_angle, angle)
    elements = MeshTopology.from_triangles(F).elements
    # |e| = 2, A1 = 2 * 1 / 2 = 1, A2 = 2 * 1.5 / 2 = 1.5: k_B (dtheta)^2 3 |e|^2 / (A1 + A2).
    expected = (angle - rest_angle) ** 2 * 3 * 4 / 2.5
    assert shells_energy(rest, deformed, elements) == pytest.approx(expected, rel=1e-12)
    assert reference_energy(rest, deformed, F)[0] == pytest.approx(expected, rel=1e-12)


# -- combined targets and batching -----------------------------------------------------------------


def test_combined_targets_equal_the_weighted_sum_of_energies():
    V, F = sphere()
    elements = MeshTopology.from_triangles(F, len(V)).elements
    rng = np.random.default_rng(8)
    frames, examples = 3, 4
    rests = V + 0.1 * rng.normal(size=(frames, examples) + V.shape)
    x = V * 1.05 + 0.1 * rng.normal(size=(frames,) + V.shape)
    weights = rng.uniform(0.1, 1.0, size=(frames, examples))
    combined = combine_targets(rest_targets(rests, elements), weights)
    assert combined.batch_shape == (frames,)
    explicit = np.array(
        [
            sum(weights[f, j] * shells_energy(rests[f, j], x[f], elements) for j in range(examples))
            for f in range(frames)
        ]
    )
    explicit_grad = np.array(
        [
            sum(weights[f, j] * shells_gradient(rests[f, j], x[f], elements) for j in range(examples))
            for f in range(frames)
        ]
    )
    np.testing.assert_allclose(targets_energy(x, elements, combined), explicit, rtol=1e-11)
    energy, grad = targets_gradient(x, elements, combined, with_energy=True)
    np.testing.assert_allclose(energy, explicit, rtol=1e-11)
    assert relative_error(grad, explicit_grad) < 1e-11
    # Leaving out the constant leaves exactly the varying part.
    without = targets_energy(x, elements, combined, constant=False)
    np.testing.assert_allclose(without + combined.constant, explicit, rtol=1e-11)


def test_batched_results_equal_per_frame_results():
    V, F = torus()
    elements = MeshTopology.from_triangles(F, len(V)).elements
    rng = np.random.default_rng(9)
    rests = V + 0.05 * rng.normal(size=(4,) + V.shape)
    xs = V * 1.1 + 0.05 * rng.normal(size=(4,) + V.shape)
    energies = shells_energy(rests, xs, elements)
    grads = shells_gradient(rests, xs, elements)
    rest_grads = shells_rest_gradient(rests, xs, elements)
    H = shells_hessian(rests, xs, elements)
    size = 3 * len(V)
    assert H.shape == (4 * size, 4 * size)
    for f in range(4):
        assert energies[f] == pytest.approx(shells_energy(rests[f], xs[f], elements), rel=1e-14)
        np.testing.assert_allclose(grads[f], shells_gradient(rests[f], xs[f], elements), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(
            rest_grads[f], shells_rest_gradient(rests[f], xs[f], elements), rtol=1e-13, atol=1e-13
        )
        block = H[f * size : (f + 1) * size, f * size : (f + 1) * size]
        assert abs(block - shells_hessian(rests[f], xs[f], elements)).max() <= 1e-13 * abs(block).max()
    off_diagonal = H.tolil()
    for f in range(4):
        off_diagonal[f * size : (f + 1) * size, f * size : (f + 1) * size] = 0
    assert off_diagonal.count_nonzero() == 0


def test_one_rest_shape_broadcasts_over_frames():
    V, F = torus()
    elements = MeshTopology.from_triangles(F, len(V)).elements
    rng = np.random.default_rng(10)
    xs = V * 1.1 + 0.05 * rng.normal(size=(3,) + V.shape)
    size = 3 * len(V)
    H = shells_hessian(V, xs, elements)
    energies = shells_energy(V, xs, elements)
    grads = shells_gradient(V, xs, elements)
    rest_grads = shells_rest_gradient(V, xs, elements)
    for f in range(3):
        assert energies[f] == pytest.approx(shells_energy(V, xs[f], elements), rel=1e-14)
        np.testing.assert_allclose(grads[f], shells_gradient(V, xs[f], elements), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(rest_grads[f], shells_rest_gradient(V, xs[f], elements), rtol=1e-13, atol=1e-13)
        block = H[f * size : (f + 1) * size, f * size : (f + 1) * size]
        assert abs(block - shells_hessian(V, xs[f], elements)).max() <= 1e-13 * abs(block).max()


def test_features_energy_is_the_energy_between_the_shapes():
    from mocapclean.energy import features_energy
    from shapes import bending_block

    points, topology = bending_block(5)
    targets = rest_targets(points, topology.elements)
    expected = targets_energy(points[1:], topology.elements, targets.take(np.arange(4)))
    assert np.allclose(
        features_energy(targets.take(np.arange(4)), targets.take(np.arange(1, 5))), expected, rtol=1e-12, atol=0
    )
    assert expected.min() > 0
