"""Per-vertex QA values of a cleaned mesh: displacement and local deformation energy per frame.

These are the heat maps of the QA report (EXR channels, the QA layer's primvars): rows are frames,
columns are vertices in the order of the mesh's points. The local energy of a vertex is its share of
the segment energy ``E(x_i, x_i+1)`` of the Discrete Shells energy: every edge, triangle and hinge
term is split equally among its vertices, so a row sums to the frame's segment energy of the report.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from mocapclean.energy import KINDS, MeshTopology, rest_targets

__all__ = ["VertexValues", "vertex_values", "local_energies", "heat_colors"]

#: Frames per chunk: a chunk's rest targets (tens of values per element and frame) stay small.
CHUNK = 32


@dataclass(frozen=True, eq=False)
class VertexValues:
    """Per-frame, per-vertex QA values of one mesh.

    Attributes
    ----------
    displacement : (T, n) float32
        ``|output - input|`` per vertex.
    energy_in, energy_out : (T, n) float32
        Local share of ``E(x_i, x_i+1)`` of the input and of the output; NaN on the last frame
        (no next frame), and everywhere when energies were not asked for.
    """

    displacement: np.ndarray
    energy_in: np.ndarray
    energy_out: np.ndarray


def local_energies(points: np.ndarray, topology: MeshTopology) -> np.ndarray:
    """Per-vertex shares of the segment energies ``E(x_i, x_i+1)`` of a curve.

    Parameters
    ----------
    points : (K, n, 3) float array, K >= 2
    topology : MeshTopology

    Returns
    -------
    (K - 1, n) float64
        Row ``i`` sums to ``E(x_i, x_i+1)`` (up to rounding).
    """
    elements = topology.elements
    targets = rest_targets(np.asarray(points, dtype=np.float64), elements)
    terms = []
    for kind in KINDS:
        feature = kind.target(targets)
        terms.append(kind.stiffness(targets)[:-1] * kind.residual(feature[1:], feature[:-1]) ** 2)
    return (_share_matrix(topology) @ np.concatenate(terms, axis=1).T).T


def _share_matrix(topology: MeshTopology) -> sp.csr_matrix:
    """``(n, elements)`` matrix giving each vertex an equal share of the terms of its elements."""
    elements = topology.elements
    rows, columns, shares, offset = [], [], [], 0
    for index in (kind.index(elements) for kind in KINDS):
        k, p = index.shape
        rows.append(index.ravel())
        columns.append(np.repeat(np.arange(offset, offset + k), p))
        shares.append(np.full(k * p, 1.0 / p))
        offset += k
    return sp.csr_matrix(
        (np.concatenate(shares), (np.concatenate(rows), np.concatenate(columns))), shape=(topology.n_vertices, offset)
    )


def vertex_values(
    read_input: Callable[[int, int], np.ndarray],
    read_output: Callable[[int, int], np.ndarray],
    n_frames: int,
    topology: MeshTopology,
    *,
    energies: bool = True,
    progress=None,
) -> VertexValues:
    """Displacement and local energies of every frame and vertex, read chunk by chunk.

    Parameters
    ----------
    read_input, read_output : callable
        ``read(start, stop)`` gives frames ``start .. stop - 1`` ``(stop - start, n, 3)`` of the
        input and of the cleaned output.
    n_frames : int
        Frames of the mesh (``T >= 1``).
    topology : MeshTopology
    energies : bool
        Compute the local energies (``False``: NaN, for ``--qa none``).
    progress : callable, optional
        Called with ``(frames done, n_frames)`` after each chunk.

    Returns
    -------
    VertexValues
    """
    n = topology.n_vertices
    displacement = np.empty((n_frames, n), dtype=np.float32)
    energy = {side: np.full((n_frames, n), np.nan, dtype=np.float32) for side in ("in", "out")}
    for start in range(0, n_frames, CHUNK):
        stop = min(start + CHUNK, n_frames)
        # One frame more: the last segment of the chunk ends in the next chunk's first frame.
        end = min(stop + 1, n_frames)
        frames = {
            "in": np.asarray(read_input(start, end), dtype=np.float64),
            "out": np.asarray(read_output(start, end), dtype=np.float64),
        }
        displacement[start:stop] = np.linalg.norm(frames["out"][: stop - start] - frames["in"][: stop - start], axis=2)
        if energies and end - start >= 2:
            for side, points in frames.items():
                local = local_energies(points, topology)
                energy[side][start : start + len(local)] = local
        if progress is not None:
            progress(stop, n_frames)
    return VertexValues(displacement, energy["in"], energy["out"])


#: Heat-map colours from 0 (dark blue) through cyan, yellow to the maximum (red).
_STOPS = np.array([[0.05, 0.05, 0.35], [0.0, 0.6, 0.85], [0.95, 0.9, 0.2], [0.85, 0.1, 0.05]])


def heat_colors(values: np.ndarray, maximum: float) -> np.ndarray:
    """Colours ``(..., 3)`` float32 in [0, 1] of ``values`` on a scale from 0 to ``maximum``.

    ``maximum <= 0`` (nothing moved) maps everything to the colour of 0.
    """
    scaled = (
        np.clip(np.asarray(values, dtype=np.float64) / maximum, 0.0, 1.0) if maximum > 0 else np.zeros(np.shape(values))
    )
    position = scaled * (len(_STOPS) - 1)
    low = np.minimum(position.astype(np.int64), len(_STOPS) - 2)
    blend = (position - low)[..., None]
    return ((1.0 - blend) * _STOPS[low] + blend * _STOPS[low + 1]).astype(np.float32)
