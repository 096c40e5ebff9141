r"""Bezier curves in shape space: de Casteljau's algorithm with geodesics for straight lines.

Brandt et al. 2016, section 7.

For control shapes :math:`P_0, \dots, P_k` and a parameter :math:`t`, de Casteljau replaces each
pair of successive points by the point at :math:`t` on the segment between them, ``k`` times. In
shape space the segments are discrete geodesics: level one takes the geodesics between successive
control shapes (computed once for all :math:`t`), every further level the geodesics between the
previous level's points of the same :math:`t`, so a cubic costs three geodesics once and three per
inner curve shape (the curve's ends are the first and last control shapes). The point at
:math:`t` on a discrete geodesic of ``M`` shapes is its shape :math:`t (M - 1)` when that is an
integer, otherwise the linear blend of the two nearest shapes (an error of the order of the
discretization, at most a quarter of a segment's chord deviation).

All geodesics of one level are computed together (:func:`~mocapclean.geodesic.geodesic.geodesics`)
in one reduced space spanned from all control shapes
(:func:`~mocapclean.geodesic.subspace.geodesic_subspace`): every auxiliary geodesic's ends lie on
earlier geodesics, hence in that space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocapclean.energy import DEFAULT_MATERIAL, MeshTopology, ShellsMaterial
from mocapclean.errors import InputError

__all__ = ["BezierResult", "bezier_curve"]


@dataclass(frozen=True)
class BezierResult:
    """A Bezier curve in shape space.

    Attributes
    ----------
    points : (N, n, 3) float64 array
        The curve; its first and last shapes are the first and last control shapes (its interior
        shapes rigidly placed if asked, ``placed``).
    geodesics : int
        Number of geodesics computed.
    converged : bool
        Whether every geodesic met the stopping rule.
    dim : int
        Reduced dimension.
    """

    points: np.ndarray
    geodesics: int
    converged: bool
    dim: int


def _at(curves: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points at parameters ``t`` ``(G,)`` on discrete curves ``(G, M, n, 3)`` (uniform parameter)."""
    M = curves.shape[1]
    s = t * (M - 1)
    i = np.clip(np.floor(s).astype(np.int64), 0, M - 2)
    f = (s - i)[:, None, None]
    g = np.arange(len(curves))
    return (1.0 - f) * curves[g, i] + f * curves[g, i + 1]


def bezier_curve(
    controls: np.ndarray,
    *,
    topology: MeshTopology,
    material: ShellsMaterial = DEFAULT_MATERIAL,
    shapes: int,
    auxiliary_shapes: int | None = None,
    size: int = 20,
    placed: bool = False,
    **options,
) -> BezierResult:
    """The Bezier curve in shape space of ``controls`` with ``shapes`` shapes at uniform parameters.

    Parameters
    ----------
    controls : (K, n, 3) float64 array, K >= 2
        Control shapes (K = 4: a cubic).
    topology : MeshTopology
    material : ShellsMaterial, optional
        Of the shells whose energy measures the geodesics.
    shapes : int
        Shapes of the curve (at least 2), at ``t = j / (shapes - 1)``.
    auxiliary_shapes : int, optional
        Shapes of every geodesic computed (default ``shapes``, as in the paper); fewer is faster.
    size : int
        Dimension of the shared reduced space.
    placed : bool
        Move every interior shape of the curve by a rigid motion of least kinetic energy, weighted by
        how little each vertex moves over the controls
        (:func:`~mocapclean.geodesic.placement.placed_curve`, with the first control's vertex
        masses; what ``mocapclean bezier`` writes). The averagings leave each shape's rigid
        placement free: unplaced (default), it is wherever the solvers' iterations drifted.
    **options
        Passed to :func:`~mocapclean.geodesic.geodesic.geodesics` (``averaging``, ``insert``,
        ``tau``, ``tolerance``, ``max_steps``, ``newton_iterations``, ``energy``, ``ghost_vertices``).

    Returns
    -------
    BezierResult
    """
    from mocapclean.geodesic.geodesic import geodesics, resolved_energy
    from mocapclean.geodesic.subspace import geodesic_subspace

    controls = np.asarray(controls, dtype=np.float64)
    if controls.ndim != 3 or len(controls) < 2:
        raise InputError(f"a Bezier curve needs control shapes (K >= 2, n, 3), got {controls.shape}")
    if shapes < 2:
        raise InputError(f"a Bezier curve needs at least 2 shapes, got {shapes}")
    M = shapes if auxiliary_shapes is None else int(auxiliary_shapes)
    if M < 2:
        raise InputError(f"auxiliary geodesics need at least 2 shapes, got {M}")
    basis = geodesic_subspace(
        controls, topology, size=size, averaging=options.get("averaging", "asymmetric"), material=material
    )
    # One ghost mesh (when the solves use one) for all levels.
    options["energy"] = resolved_energy(options.get("energy", "auto"), topology.n_vertices)
    if options["energy"] == "ghost" and not options.get("full_order", False):
        from mocapclean.config import DEFAULT_GHOST_VERTICES
        from mocapclean.reduce.ghost import ghost_mesh

        options["ghost"] = ghost_mesh(
            basis.reference, topology, target_vertices=options.get("ghost_vertices", DEFAULT_GHOST_VERTICES)
        )
    # The curve's ends are the first and last control shapes: only the inner parameters are solved.
    t = np.arange(1, shapes - 1) / (shapes - 1)
    if not len(t):
        return BezierResult(controls[[0, -1]].copy(), 0, True, basis.dim)
    K = len(controls)
    first = geodesics(
        controls[:-1], controls[1:], topology=topology, shapes=M, basis=basis, material=material, **options
    )
    count, converged = K - 1, bool(first.converged.all())
    # points[a, j]: level point a at parameter t_j, (K - 1, N - 2, n, 3).
    points = np.stack([_at(np.repeat(first.points[a][None], len(t), axis=0), t) for a in range(K - 1)])
    for _level in range(2, K):
        a = len(points) - 1
        # One geodesic per pair of successive points and per t: a * (N - 2) geodesics in one batch.
        starts = points[:-1].reshape((-1,) + points.shape[2:])
        ends = points[1:].reshape((-1,) + points.shape[2:])
        result = geodesics(starts, ends, topology=topology, shapes=M, basis=basis, material=material, **options)
        count += len(starts)
        converged &= bool(result.converged.all())
        points = _at(result.points, np.tile(t, a)).reshape((a, len(t)) + points.shape[2:])
    curve = np.concatenate([controls[:1], points[0], controls[-1:]])
    if placed:
        from mocapclean.energy.geometry import vertex_masses
        from mocapclean.geodesic.placement import placed_curve

        curve = placed_curve(curve, vertex_masses(controls[0], topology.faces), controls)
    return BezierResult(curve, count, converged, basis.dim)
