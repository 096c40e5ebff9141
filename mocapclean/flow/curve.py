r"""Quantities of a discrete curve in shape space: the geodesic energy (4) and its gradient (3).

For a curve :math:`(x_0, \dots, x_m)` the discrete geodesic energy (Brandt et al. 2016, eq. (4)) is

.. math::

    \mathcal{E} = \sum_{i=1}^{m} E(x_{i-1}, x_i) + E(x_i, x_{i-1}),

(indices modulo :math:`m + 1` for a closed curve, adding the segment from :math:`x_m` to
:math:`x_0`). Its gradient at an interior frame is the left-hand side of (3),

.. math::

    \partial_1 E(x_i, x_{i-1}) + \partial_2 E(x_{i-1}, x_i) + \partial_1 E(x_i, x_{i+1}) + \partial_2 E(x_{i+1}, x_i),

whose norm per frame is the paper's Figure 7 measure (large at velocity corners). The end frames
of an open curve are fixed, so their gradient is zero.
"""

from __future__ import annotations

import numpy as np

from mocapclean.energy import (
    DEFAULT_MATERIAL,
    ElementSet,
    ShellsMaterial,
    shells_energy,
    shells_gradient,
    shells_rest_gradient,
)

__all__ = ["segment_energies", "geodesic_energy", "geodesic_gradient", "gradient_norms"]


def _validate(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] < 2:
        raise ValueError(f"a curve needs points of shape (T >= 2, n, 3), got {points.shape}")
    return points


def _pairs(points: np.ndarray, closed: bool):
    following = np.roll(points, -1, axis=0) if closed else points[1:]
    return (points if closed else points[:-1]), following


def segment_energies(
    points: np.ndarray, elements: ElementSet, *, closed: bool = False, material: ShellsMaterial = DEFAULT_MATERIAL
) -> np.ndarray:
    """Energies ``E(x_i, x_{i+1})`` of the curve's segments, ``(T - 1,)`` (``(T,)`` if closed)."""
    a, b = _pairs(_validate(points), closed)
    return shells_energy(a, b, elements, material)


def geodesic_energy(
    points: np.ndarray, elements: ElementSet, *, closed: bool = False, material: ShellsMaterial = DEFAULT_MATERIAL
) -> float:
    """The symmetric geodesic energy (4) of a curve ``(T, n, 3)``."""
    a, b = _pairs(_validate(points), closed)
    return float(shells_energy(a, b, elements, material).sum() + shells_energy(b, a, elements, material).sum())


def geodesic_gradient(
    points: np.ndarray, elements: ElementSet, *, closed: bool = False, material: ShellsMaterial = DEFAULT_MATERIAL
) -> np.ndarray:
    """Gradient ``(T, n, 3)`` of (4) by every frame: the left-hand side of (3); zero at fixed ends."""
    points = _validate(points)
    a, b = _pairs(points, closed)
    # Derivatives of every segment's two energies by its first (a) and second (b) shape.
    by_a = shells_rest_gradient(a, b, elements, material) + shells_gradient(b, a, elements, material)
    by_b = shells_gradient(a, b, elements, material) + shells_rest_gradient(b, a, elements, material)
    grad = np.zeros_like(points)
    if closed:
        grad += by_a
        grad += np.roll(by_b, 1, axis=0)
    else:
        grad[:-1] += by_a
        grad[1:] += by_b
        grad[[0, -1]] = 0.0
    return grad


def gradient_norms(
    points: np.ndarray, elements: ElementSet, *, closed: bool = False, material: ShellsMaterial = DEFAULT_MATERIAL
) -> np.ndarray:
    """Per-frame norms ``(T,)`` of the left-hand side of (3) (the paper's Figure 7)."""
    grad = geodesic_gradient(points, elements, closed=closed, material=material)
    return np.sqrt(np.einsum("tnc,tnc->t", grad, grad))
