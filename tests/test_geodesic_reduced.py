"""The reduced-coordinate curve evaluation: residual against the full-order one projected onto the
basis, exact Jacobian against finite differences."""

import dataclasses

import numpy as np
import pytest

from mocapclean.energy import DEFAULT_MATERIAL, MeshTopology, rest_targets
from mocapclean.geodesic.reduced import ReducedCurveSpace
from mocapclean.geodesic.subspace import geodesic_subspace
from tests.shapes import ProjectedCurves, bend, box_mesh


@pytest.fixture(scope="module")
def block():
    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 4.0))
    poses = bend(V, [np.pi / 3, 0.0], direction=0)
    topology = MeshTopology.from_triangles(F, len(V))
    return poses, topology, geodesic_subspace(poses, topology, size=14)


@pytest.fixture(scope="module")
def curves(block):
    poses, topology, basis = block
    t = np.array([0.0, 0.5, 0.7, 1.0])[:, None, None]
    q = ((1 - t) * poses[0] + t * poses[1] - basis.reference).reshape(4, -1) @ basis.basis
    rng = np.random.default_rng(0)
    q[1:-1] += 1e-2 * rng.normal(size=(2, basis.dim))  # off the chord and off any solution
    q = np.stack([q, q + 1e-3 * rng.normal(size=q.shape)])  # two curves in one batch
    n = topology.n_vertices
    fast = ReducedCurveSpace(topology.elements, np.arange(n), basis)
    general = ProjectedCurves(topology.elements, basis)
    return q, fast, general


def test_energy_and_residual_match_the_projected_full_order_evaluation(curves):
    q, fast, general = curves
    _, e_general, F_general = general.evaluate(q, False)
    merit, e_fast, F_fast = fast.evaluate(q)
    assert np.allclose(e_fast, e_general, rtol=1e-12)
    assert np.abs(F_fast - F_general).max() < 1e-10 * np.abs(F_general).max()
    assert np.allclose(merit, (F_fast**2).sum(axis=(1, 2)))


@pytest.mark.parametrize("floor", [1e-3, 0.9])
def test_symmetric_residual_matches_the_projected_full_order_evaluation(block, curves, floor):
    # floor 0.9 floors the rest quantities below 0.9 of their mean: their divisors then depend
    # on every element through the mean.
    _, topology, basis = block
    q = curves[0]
    material = dataclasses.replace(DEFAULT_MATERIAL, floor=floor)
    vertices = np.arange(topology.n_vertices)
    fast = ReducedCurveSpace(topology.elements, vertices, basis, material=material)
    general = ProjectedCurves(topology.elements, basis, material=material)
    floored = rest_targets(general.positions(q), topology.elements, material).floored
    assert (floored > 0).all() if floor > 0.5 else (floored == 0).all()
    m_general, e_general, g_general = general.evaluate(q, True)
    merit, e_fast, g_fast = fast.evaluate(q, True)
    assert np.allclose(e_fast, e_general, rtol=1e-12) and np.allclose(merit, e_general, rtol=1e-12)
    assert np.abs(g_fast - g_general).max() < 1e-10 * np.abs(g_general).max()


def test_symmetric_residual_is_the_gradient_of_the_energy(curves):
    q, fast, _ = curves
    _, _, gradient = fast.evaluate(q[:1], True)
    eps = 1e-6
    numeric = np.zeros_like(gradient)
    for i in range(1, q.shape[1] - 1):
        for a in range(q.shape[2]):
            plus, minus = q[:1].copy(), q[:1].copy()
            plus[0, i, a] += eps
            minus[0, i, a] -= eps
            numeric[0, i - 1, a] = (fast.evaluate(plus, True)[1][0] - fast.evaluate(minus, True)[1][0]) / (2 * eps)
    # Measured 2e-10 (central differences).
    assert np.abs(numeric - gradient).max() < 1e-7 * np.abs(gradient).max()


@pytest.mark.parametrize("space", ["fast", "general"])
def test_one_interior_shape_has_its_averaging_energy_as_the_merit(block, curves, space):
    # With one interior shape the asymmetric residual is the gradient of that shape's averaging
    # energy E(x_0, x_1) + E(x_2, x_1), which the line search then descends (a curve-wide |F|^2 has
    # other minima: the finger's 3-shape geodesic stalled there).
    from mocapclean.energy import shells_energy

    poses, topology, basis = block
    q = curves[0][:, [0, 1, 3]]
    evaluation = curves[1] if space == "fast" else curves[2]
    merit, _, F = evaluation.evaluate(q, False)
    X = curves[2].positions(q)
    expected = shells_energy(X[:, 0], X[:, 1], topology.elements) + shells_energy(X[:, 2], X[:, 1], topology.elements)
    assert np.allclose(merit, expected, rtol=1e-12)
    eps = 1e-6
    numeric = np.zeros(basis.dim)
    for a in range(basis.dim):
        plus, minus = q[:1].copy(), q[:1].copy()
        plus[0, 1, a] += eps
        minus[0, 1, a] -= eps
        numeric[a] = (evaluation.evaluate(plus, False)[0][0] - evaluation.evaluate(minus, False)[0][0]) / (2 * eps)
    assert np.abs(numeric - F[0, 0]).max() < 1e-7 * np.abs(F[0, 0]).max()


def test_jacobian_is_exact(curves):
    q, fast, _ = curves
    diagonal, lower, upper = fast.jacobian(q, definite=False)
    G, T, d = q.shape
    eps = 1e-6
    for g in range(G):
        for j in range(1, T - 1):
            columns = []
            for a in range(d):
                plus, minus = q.copy(), q.copy()
                plus[g, j, a] += eps
                minus[g, j, a] -= eps
                columns.append((fast.evaluate(plus)[2][g] - fast.evaluate(minus)[2][g]) / (2 * eps))
            numeric = np.stack(columns, axis=-1)  # (T - 2, d, d): dF_i / dq_j
            i = j - 1
            blocks = [(numeric[i], diagonal[g, i])]
            if i + 1 < T - 2:
                blocks.append((numeric[i + 1], lower[g, i + 1]))
            if i > 0:
                blocks.append((numeric[i - 1], upper[g, i - 1]))
            for expected, exact in blocks:
                # Measured 1.2e-7: the blocks are summed in single precision (reduced._single; 1e-10
                # in double, the central differences' own error).
                assert np.linalg.norm(exact - expected) < 1e-6 * np.linalg.norm(expected)


def test_definite_guard_and_gauss_newton_blocks(curves):
    q, fast, _ = curves
    exact = fast.jacobian(q, definite=False)
    guarded = fast.jacobian(q)
    plain = fast.jacobian(q, curvature=False)
    # The neighbour blocks never change; kept diagonal blocks are the exact ones, dropped ones Gauss-Newton.
    for k in (1, 2):
        assert np.array_equal(exact[k], guarded[k]) and np.array_equal(exact[k], plain[k])
    for d_exact, d_guard, d_plain in zip(
        exact[0].reshape(-1, 14, 14), guarded[0].reshape(-1, 14, 14), plain[0].reshape(-1, 14, 14)
    ):
        assert np.allclose(d_guard, d_exact) or np.allclose(d_guard, d_plain)
        assert np.linalg.eigvalsh(0.5 * (d_plain + d_plain.T))[0] > -1e-9 * np.abs(d_plain).max()


def test_jacobian_does_not_depend_on_its_chunks_or_groups(curves, monkeypatch):
    import mocapclean.geodesic.reduced as reduced

    q, fast, _ = curves
    whole = fast.jacobian(q, definite=False)
    single = fast.jacobian(q[:, 1:], definite=False)  # one interior shape: no neighbour blocks
    # Chunks of a few elements: more chunks than faces, so some hold no element of a kind; and
    # one curve per group of curves.
    monkeypatch.setattr(reduced, "_JACOBIAN_CHUNK", 64)
    monkeypatch.setattr(reduced, "_CHUNK_ELEMENTS", 1)
    # Single precision sums in another order: equal to rounding (an element lost or counted twice
    # between chunks would be off by about 1 / (elements per block), 1e-3 here).
    for expected, states in ((whole, q), (single, q[:, 1:])):
        chunked = fast.jacobian(states, definite=False)
        for a, b in zip(expected, chunked):
            assert np.allclose(a, b, rtol=1e-5, atol=1e-5 * np.abs(a).max())


def test_evaluation_does_not_depend_on_its_groups(curves, monkeypatch):
    import mocapclean.geodesic.reduced as reduced

    q, fast, _ = curves
    for symmetric in (False, True):
        whole = fast.evaluate(q, symmetric)
        monkeypatch.setattr(reduced, "_EVALUATION_CHUNK", 1)  # one curve per group
        grouped = fast.evaluate(q, symmetric)
        monkeypatch.undo()
        # Groups of another size may be summed by BLAS in another order: equal to double rounding.
        for a, b in zip(whole, grouped):
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(a).max())
