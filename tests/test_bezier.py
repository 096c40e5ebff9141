"""Bezier curves in shape space by de Casteljau's algorithm with geodesics."""

import numpy as np

from mocapclean.energy import MeshTopology
from mocapclean.geodesic.bezier import bezier_curve
from mocapclean.geodesic.geodesic import geodesic
from tests.shapes import bend, box_mesh


def _block():
    V, F = box_mesh(segments=(2, 2, 6), size=(1.0, 1.0, 3.0))
    return V, MeshTopology.from_triangles(F, len(V))


def test_two_controls_give_the_geodesic():
    V, topology = _block()
    controls = bend(V, [np.pi / 4, -np.pi / 8], direction=0)
    curve = bezier_curve(controls, topology=topology, shapes=5, size=14)
    line = geodesic(controls[0], controls[1], topology=topology, shapes=5, basis=None)
    assert curve.converged and curve.geodesics == 1
    assert np.allclose(curve.points[[0, -1]], controls)
    # Same ends, same basis (built from the two controls), same flow: the same curve (up to rounding of t (M - 1)).
    assert np.abs(curve.points - line.points[0]).max() < 1e-6 * np.ptp(V)


def test_two_shapes_are_the_end_controls():
    V, topology = _block()
    controls = bend(V, [0.0, np.pi / 3, np.pi / 3, 0.0], direction=0)
    curve = bezier_curve(controls, topology=topology, shapes=2, auxiliary_shapes=3, size=12)
    assert curve.geodesics == 0 and curve.converged and np.array_equal(curve.points, controls[[0, -1]])


def test_cubic_interpolates_the_ends_and_is_smooth():
    V, topology = _block()
    controls = bend(V, [0.0, np.pi / 3, np.pi / 3, 0.0], direction=np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]]))
    curve = bezier_curve(controls, topology=topology, shapes=5, auxiliary_shapes=3, size=12)
    assert curve.geodesics == 3 + 3 * 3  # three per inner shape: the ends are the end controls
    assert np.allclose(curve.points[[0, -1]], controls[[0, -1]])
    # The curve is pulled towards the inner controls but does not reach them (a Bezier curve's hull).
    tip = curve.points[:, :, :2].reshape(5, -1, 2)[:, V[:, 2].argmax()]
    assert np.linalg.norm(tip[2]) > 0.1 and np.linalg.norm(tip[2]) < np.linalg.norm(controls[1, V[:, 2].argmax(), :2])


def test_a_stalling_geodesic_converges_through_the_symmetric_one():
    # One of the 60 second-level geodesics of the benchmark's cubic (452-vertex block, auxiliary
    # geodesics of 8 shapes): at 8 shapes the guarded iteration stalls at 3e-5 per degree of
    # freedom after 7 iterations. Through the symmetric geodesic (7 iterations) the asymmetric
    # solve converges in 3: 17 at that level. Exact Newton steps from the level's start, the
    # rescue before, stalled at 1.3e-7 after 31 and converged from the stall in 3 more: 41.
    from mocapclean.geodesic.bezier import _at
    from mocapclean.geodesic.geodesic import geodesics
    from mocapclean.geodesic.subspace import geodesic_subspace

    V, F = box_mesh()
    topology = MeshTopology.from_triangles(F, len(V))
    directions = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    controls = bend(V, [np.pi / 3, 0.0, np.pi / 4, np.pi / 3], direction=directions)
    basis = geodesic_subspace(controls, topology, size=20)
    first = geodesics(controls[:2], controls[1:3], topology=topology, shapes=8, basis=basis)
    t = np.array([8 / 31, 8 / 31])
    ends = _at(first.points, t)
    result = geodesics(ends[:1], ends[1:], topology=topology, shapes=8, basis=basis)
    assert result.converged.all() and result.steps[-1] <= 25
