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
    controls = bend(
        V, [0.0, np.pi / 3, np.pi / 3, 0.0], direction=np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    )
    curve = bezier_curve(controls, topology=topology, shapes=5, auxiliary_shapes=3, size=12)
    assert curve.geodesics == 3 + 3 * 3  # three per inner shape: the ends are the end controls
    assert np.allclose(curve.points[[0, -1]], controls[[0, -1]])
    # The curve is pulled towards the inner controls but does not reach them (a Bezier curve's hull).
    tip = curve.points[:, :, :2].reshape(5, -1, 2)[:, V[:, 2].argmax()]
    assert np.linalg.norm(tip[2]) > 0.1 and np.linalg.norm(tip[2]) < np.linalg.norm(controls[1, V[:, 2].argmax(), :2])


def test_the_benchmark_cubic_geodesics_converge_quickly():
    # The benchmark's cubic (452-vertex block, auxiliary geodesics of 8 shapes, a 20-vector space).
    # The first level's two geodesics: 2 + 4 iterations with the adaptive Levenberg-Marquardt
    # damping, 2 + 27 undamped (the steps chase the space's flat directions). One of the 60
    # second-level geodesics, which the guarded iteration once left stalled at 3e-5 per degree of
    # freedom (converged through the symmetric geodesic in 17 at that level, 41 with exact Newton
    # steps): 12 + 10 now, no rescue.
    from mocapclean.geodesic.bezier import _at
    from mocapclean.geodesic.geodesic import geodesics
    from mocapclean.geodesic.subspace import geodesic_subspace

    V, F = box_mesh()
    topology = MeshTopology.from_triangles(F, len(V))
    directions = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 1.0, 0]])
    controls = bend(V, [np.pi / 3, 0.0, np.pi / 4, np.pi / 3], direction=directions)
    basis = geodesic_subspace(controls, topology, size=20)
    first = geodesics(controls[:2], controls[1:3], topology=topology, shapes=8, basis=basis)
    assert first.converged.all() and sum(first.steps) <= 10
    t = np.array([8 / 31, 8 / 31])
    ends = _at(first.points, t)
    result = geodesics(ends[:1], ends[1:], topology=topology, shapes=8, basis=basis)
    assert result.converged.all() and result.steps[-1] <= 15
