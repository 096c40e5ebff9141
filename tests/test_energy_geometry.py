"""Element geometry: lengths, areas, dihedral angles and their exact derivatives, by finite differences."""

import math

import numpy as np
import pytest

from mocapclean.energy import geometry as geo

STEPS = (1e-2, 1e-3, 1e-4)


def _converges(errors, scale):
    """Central differences: each tenfold smaller step cuts the error ~100-fold, or it is at round-off."""
    for coarse, fine in zip(errors, errors[1:]):
        assert fine <= coarse / 50.0 or fine <= 1e-9 * scale, errors


def _random_elements(rng, count, p):
    """``count`` independent elements of ``p`` vertices each: positions (2, count*p, 3), indices (count, p)."""
    X = rng.normal(size=(2, count * p, 3))
    return X, np.arange(count * p).reshape(count, p)


def _random_hinges(rng, count):
    """Hinges with dihedral angles spread over (-3, 3) rad and well-shaped triangles."""
    edge = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    points = []
    for angle in rng.uniform(-3.0, 3.0, size=count):
        k = np.array([rng.uniform(0.2, 0.8), rng.uniform(0.5, 1.5), 0.0])
        u, r = rng.uniform(0.2, 0.8), rng.uniform(0.5, 1.5)
        # l on the far side of the edge from k, rotated about the edge so that the hinge is not flat.
        l = np.array([u, -r * math.cos(angle), -r * math.sin(angle)])
        frame, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        points.append((np.vstack([edge, k, l])) @ frame.T + rng.normal(size=3))
    return np.concatenate(points)[None], np.arange(4 * count).reshape(count, 4)


CASES = {
    "edges": (geo.edge_lengths, geo.edge_length_gradients, geo.edge_length_hessians, 2),
    "triangles": (geo.triangle_areas, geo.triangle_area_gradients, geo.triangle_area_hessians, 3),
    "hinges": (geo.dihedral_angles, geo.dihedral_angle_gradients, geo.dihedral_angle_hessians, 4),
}


def _elements(kind, seed):
    rng = np.random.default_rng(seed)
    if kind == "hinges":
        return _random_hinges(rng, 25)
    return _random_elements(rng, 25, CASES[kind][3])


@pytest.mark.parametrize("kind", CASES)
@pytest.mark.parametrize("seed", [0, 1])
def test_element_gradients_match_central_differences(kind, seed):
    value, gradient, _, p = CASES[kind]
    X, index = _elements(kind, seed)
    v, g = gradient(X, index)
    np.testing.assert_array_equal(v, value(X, index))
    assert g.shape == X.shape[:-2] + (len(index), p, 3)
    direction = np.random.default_rng(seed + 10).normal(size=X.shape)
    exact = np.einsum("...kpc,...kpc->...k", g, direction[..., index, :])
    errors = [
        np.abs((value(X + h * direction, index) - value(X - h * direction, index)) / (2 * h) - exact).max()
        for h in STEPS
    ]
    _converges(errors, np.abs(exact).max())


@pytest.mark.parametrize("kind", CASES)
@pytest.mark.parametrize("seed", [0, 1])
def test_element_hessians_match_central_differences_of_gradients(kind, seed):
    _, gradient, hessian, p = CASES[kind]
    X, index = _elements(kind, seed)
    H = hessian(X, index)
    assert H.shape == X.shape[:-2] + (len(index), 3 * p, 3 * p)
    np.testing.assert_allclose(H, np.swapaxes(H, -1, -2), atol=1e-12)
    direction = np.random.default_rng(seed + 20).normal(size=X.shape)
    local_direction = direction[..., index, :].reshape(X.shape[:-2] + (len(index), 3 * p))
    exact = np.einsum("...ab,...b->...a", H, local_direction)

    def local_gradient(Y):
        return gradient(Y, index)[1].reshape(exact.shape)

    errors = [
        np.abs((local_gradient(X + h * direction) - local_gradient(X - h * direction)) / (2 * h) - exact).max()
        for h in STEPS
    ]
    _converges(errors, np.abs(exact).max())


def test_dihedral_angle_of_a_known_fold():
    """Rotating one wing of a flat hinge by phi about the edge gives |theta| = phi, sign by direction."""
    phis = np.array([0.0, 0.3, 1.0, 2.0, 3.0])
    X = np.zeros((len(phis), 4, 3))
    X[:, 1] = [1.0, 0.0, 0.0]
    X[:, 2] = [0.3, 1.0, 0.0]
    X[:, 3] = np.stack([np.full_like(phis, 0.6), -np.cos(phis), np.sin(phis)], axis=1)
    hinge = np.array([[0, 1, 2, 3]])
    theta = geo.dihedral_angles(X, hinge)[:, 0]
    np.testing.assert_allclose(np.abs(theta), phis, atol=1e-14)
    mirrored = X * [1.0, 1.0, -1.0]
    np.testing.assert_allclose(geo.dihedral_angles(mirrored, hinge)[:, 0], -theta, atol=1e-14)


def test_flat_hinge_has_finite_angle_derivatives():
    """atan2 keeps the derivatives of the angle bounded at a flat hinge, where acos would not."""
    X = np.array([[[0.0, 0, 0], [1, 0, 0], [0.4, 1, 0], [0.5, -1, 0]]])
    hinge = np.array([[0, 1, 2, 3]])
    theta, dtheta = geo.dihedral_angle_gradients(X, hinge)
    assert theta[0, 0] == 0.0
    # Moving k off the plane by h turns the angle by ~h / (distance of k to the edge) = h.
    np.testing.assert_allclose(np.abs(dtheta[0, 0, 2]), [0.0, 0.0, 1.0], atol=1e-14)
    assert np.isfinite(geo.dihedral_angle_hessians(X, hinge)).all()


def test_vertex_masses_share_each_area_in_thirds():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(2, 5, 3))
    faces = np.array([[0, 1, 2], [0, 2, 3], [3, 2, 4]])
    masses = geo.vertex_masses(X, faces)
    areas = geo.triangle_areas(X, faces)
    np.testing.assert_allclose(masses.sum(-1), areas.sum(-1), rtol=1e-14)
    np.testing.assert_allclose(masses[:, 1], areas[:, 0] / 3, rtol=1e-14)
    np.testing.assert_allclose(masses[:, 2], areas.sum(-1) / 3, rtol=1e-14)


def test_degenerate_elements_have_zero_not_infinite_derivatives():
    """Collapsed elements (as in a frame of a capture) give zero gradients and Hessians, never inf/NaN."""
    point = np.array([0.3, -0.2, 0.5])
    X = np.array(
        [
            [point, point, point, point],  # everything at one point
            [[0.0, 0, 0], [1, 0, 0], [0.5, 0, 0], [0.2, 1, 0]],  # k on the edge: first triangle flat
            [[0.0, 0, 0], [0, 0, 0], [0.5, 1, 0], [0.2, -1, 0]],  # zero-length hinge edge
        ]
    )
    edge, face, hinge = np.array([[0, 1]]), np.array([[0, 1, 2]]), np.array([[0, 1, 2, 3]])
    with np.errstate(all="raise"):
        results = [
            geo.edge_length_gradients(X, edge)[1],
            geo.edge_length_hessians(X, edge),
            geo.triangle_area_gradients(X, face)[1],
            geo.triangle_area_hessians(X, face),
            geo.dihedral_angle_gradients(X, hinge)[1],
            geo.dihedral_angle_hessians(X, hinge),
        ]
    for result in results:
        assert np.isfinite(result).all()
    # Where the element has collapsed entirely its derivatives are zero.
    assert all(np.abs(result[0]).max() == 0.0 for result in results)
    # A flat triangle's area has no curvature left (its normal is undefined).
    assert np.abs(results[3][1]).max() == 0.0
    np.testing.assert_array_equal(results[1][2], 0.0)
