r"""Cubature elements of a geodesic's reduced space, fitted once per geodesic (An et al. 2008).

In the reduced space of :mod:`mocapclean.geodesic.subspace` the per-element forces are strongly
correlated, so a few hundred weighted elements reproduce the reduced force of all of them, and an
evaluation of the curve's residual costs that many elements instead of the mesh's tens of
thousands. The weights are fitted by :func:`mocapclean.reduce.cubature.fit_cubature` (greedy NNLS
per element kind) to the reduced forces :math:`\partial_2 E(x_a, x_b)` of training pairs like
those the solver meets: ``x_b`` a shape near the geodesic and ``x_a`` one a segment away from it,
for the segments of every refinement level.

Training shapes. The geodesic is far from the chord between its ends (on the finger the middle
shape lies a third of the chord's length off it, mostly along the rotation vectors), so shapes
come from the rotation-aware blend :math:`x(t) = c(t) + (1 - t) R_{t\omega}(x_0 - c_0) + t
R_{(t - 1)\omega}(x_1 - c_1)` (``omega`` the rotation vector of the best rigid fit, ``c`` the
interpolated centroids) projected onto the reduced space, each pair moved off it by one random
reduced displacement (the solver's iterates pass off the path) and the deformed shape by a further
small one (the pair's shapes do not lie on one path either). Every sample is scaled to unit force
norm, so the short segments of the finest level, whose forces are the weakest, weigh as much as
the long coarse ones.
"""

from __future__ import annotations

import numpy as np

from mocapclean.energy import DEFAULT_MATERIAL, MeshTopology, ShellsMaterial
from mocapclean.energy import geometry as geo
from mocapclean.geodesic.blend import blend_path
from mocapclean.reduce.cubature import DEFAULT_CUBATURE_MAX_ELEMENTS, Cubature, fit_cubature, reduced_force_columns
from mocapclean.reduce.model import DEFAULT_CUBATURE_TOLERANCE
from mocapclean.reduce.subspace import Subspace

__all__ = ["geodesic_cubature", "blend_path"]


def geodesic_cubature(
    firsts: np.ndarray,
    lasts: np.ndarray,
    basis: Subspace,
    topology: MeshTopology,
    *,
    spacings: np.ndarray,
    samples: int = 32,
    offset: float = 0.1,
    jitter: float = 0.01,
    tolerance: float = DEFAULT_CUBATURE_TOLERANCE,
    max_elements: int = DEFAULT_CUBATURE_MAX_ELEMENTS,
    batch: int = 50,
    seed: int = 0,
    material: ShellsMaterial = DEFAULT_MATERIAL,
) -> Cubature:
    """Cubature of the reduced forces of the geodesics from ``firsts[g]`` to ``lasts[g]``.

    Parameters
    ----------
    firsts, lasts : (G, n, 3) float64 arrays
        End shapes of the geodesics, in the reduced space of ``basis``.
    basis : Subspace
    topology : MeshTopology
    spacings : (L,) float64 array
        Segment lengths (fractions of the parameter range) of the refinement levels.
    samples : int
        Training pairs per geodesic and spacing.
    offset : float
        Largest random displacement of a pair off the path, relative to the distance of the ends
        in the reduced space.
    jitter : float
        Size of the deformed shape's further displacement, relative to the ends' distance times the
        pair's spacing.
    tolerance, max_elements, batch : float, int, int
        Of :func:`~mocapclean.reduce.cubature.fit_cubature`: relative residual of the (normalized)
        training forces, most elements per kind and elements added per greedy round.
    seed : int
        Of the random centres and displacements.
    material : ShellsMaterial, optional

    Returns
    -------
    Cubature
        Positions in ``topology.elements`` and weights.
    """
    rng = np.random.default_rng(seed)
    U, d = basis.basis, basis.dim
    spacings = np.asarray(spacings, dtype=np.float64)
    rests, deformed = [], []
    for first, last in zip(np.asarray(firsts, dtype=np.float64), np.asarray(lasts, dtype=np.float64)):
        h = np.repeat(spacings, samples)
        centre = rng.uniform(0.0, 1.0, h.size)
        # The neighbour a segment before or after the centre, inside the curve.
        side = np.where(centre - h < 0.0, 1.0, np.where(centre + h > 1.0, -1.0, rng.choice([-1.0, 1.0], h.size)))
        masses = geo.vertex_masses(first, topology.faces)
        path = blend_path(first, last, np.concatenate([centre, centre + side * h]), masses)
        q = basis.encode(path)
        chord = np.linalg.norm((last - first).reshape(-1) @ U)
        shift = _directions(rng, h.size, d) * (offset * chord * rng.uniform(0.0, 1.0, h.size))[:, None]
        wobble = _directions(rng, h.size, d) * (jitter * chord * h)[:, None]
        q_deformed, q_rest = q[: h.size] + shift + wobble, q[h.size :] + shift
        deformed.append(q_deformed)
        rests.append(q_rest)

    rests, deformed = np.concatenate(rests), np.concatenate(deformed)
    columns = reduced_force_columns(
        basis.decode(rests), basis.decode(deformed), topology.elements, U, material=material
    )
    # Rows are (sample, coordinate): scale every sample's rows to unit total force.
    S = len(rests)
    norms = np.linalg.norm(sum(c.sum(axis=1) for c in columns.values()).reshape(S, d), axis=1)
    scale = np.repeat(1.0 / np.where(norms > 0.0, norms, 1.0), d)[:, None]
    return fit_cubature(
        {kind: scale * c for kind, c in columns.items()}, tolerance=tolerance, max_elements=max_elements, batch=batch
    )


def _directions(rng: np.random.Generator, count: int, d: int) -> np.ndarray:
    """``count`` random unit vectors of ``R^d``."""
    v = rng.standard_normal((count, d))
    return v / np.linalg.norm(v, axis=1, keepdims=True)
