"""A deterministic sample capture for the demo, the tests and the benchmarks.

The mesh is the cow that pymeshlab ships with its tests (2,904 vertices, 5,804 triangles). It is
animated like a creature moving (a sideways bend of the body and a twist along its length, a
gentle rigid sway and a slow walk forward, all smooth in time) and then corrupted the way a 4D
capture is: spatially smooth per-frame surface jitter, a little white noise, whole-body jitter
of the rigid placement, and a few spike frames with much stronger noise.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse
from scipy.spatial.transform import Rotation

from mocapclean.config import DEFAULT_FPS
from mocapclean.errors import MissingExtraError

__all__ = ["BENCH_NOISE_KINDS", "NOISE_KINDS", "SampleCapture", "corrupt", "sample_mesh", "sample_capture"]

_COW = Path("tests", "sample_meshes", "cow.obj")


@dataclass(frozen=True, eq=False)
class SampleCapture:
    """A synthetic capture and its ground truth.

    Attributes
    ----------
    clean : (T, n, 3) float64
        The smooth motion (ground truth).
    noisy : (T, n, 3) float64
        The same motion with capture-like noise: what a cleaner gets as input.
    faces : (m, 3) int64
        Triangles.
    fps : float
        Frames per second.
    spike_frames : tuple of int
        Frames (indices) with strong noise.
    bbox_diagonal : float
        Bounding-box diagonal of the rest mesh; the noise levels are fractions of it.
    """

    clean: np.ndarray
    noisy: np.ndarray
    faces: np.ndarray
    fps: float
    spike_frames: tuple[int, ...]
    bbox_diagonal: float


def sample_mesh():
    """The cow mesh shipped with pymeshlab.

    Returns
    -------
    points : (2904, 3) float64
    faces : (5804, 3) int64
    """
    spec = importlib.util.find_spec("pymeshlab")
    path = (
        None if spec is None or not spec.submodule_search_locations else Path(spec.submodule_search_locations[0]) / _COW
    )
    if path is None or not path.is_file():
        raise MissingExtraError("the sample capture (its cow mesh)", "dev", "pymeshlab")
    return _read_obj(path.read_text())


def _read_obj(text):
    lines = text.splitlines()
    points = np.array(" ".join(line[2:] for line in lines if line.startswith("v ")).split(), dtype=np.float64)
    # OBJ corners may be v/vt/vn; only the vertex index matters, and OBJ counts from 1.
    corners = " ".join(line[2:] for line in lines if line.startswith("f ")).split()
    faces = np.array([corner.split("/")[0] for corner in corners], dtype=np.int64) - 1
    return points.reshape(-1, 3), faces.reshape(-1, 3)


def sample_capture(n_frames=96, *, seed=0, noise=0.004, rigid_noise=0.002, spikes=2, fps=DEFAULT_FPS):
    """Animate the sample mesh and corrupt it with capture-like noise.

    Parameters
    ----------
    n_frames : int, optional
        Number of frames (>= 1).
    seed : int, optional
        Seed of the noise; the same seed gives the same arrays.
    noise : float, optional
        RMS of the per-vertex surface jitter as a fraction of the bounding-box diagonal
        (spatially smooth, plus white noise of a tenth of it).
    rigid_noise : float, optional
        Whole-body jitter: RMS translation as a fraction of the diagonal, and the same number
        of radians of rotation.
    spikes : int, optional
        Number of interior frames with five times the surface jitter.
    fps : float, optional
        Frames per second of the motion.

    Returns
    -------
    SampleCapture
    """
    n_frames, spikes = int(n_frames), int(spikes)
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    if not 0 <= spikes <= max(0, n_frames - 2):
        raise ValueError(f"spikes must be between 0 and n_frames - 2 = {max(0, n_frames - 2)}, got {spikes}")
    if noise < 0 or rigid_noise < 0 or fps <= 0:
        raise ValueError("noise and rigid_noise must be >= 0 and fps > 0")
    points, faces = sample_mesh()
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    clean = _animate(points, np.arange(n_frames) / fps, diagonal)
    rng = np.random.default_rng(seed)
    spike_frames = (
        tuple(sorted(rng.choice(np.arange(1, n_frames - 1), size=spikes, replace=False).tolist())) if spikes else ()
    )
    noisy = _corrupt(clean, faces, rng, noise * diagonal, rigid_noise, spike_frames, diagonal)
    return SampleCapture(clean, noisy, faces, float(fps), spike_frames, diagonal)


def _rotate_about(points, axis, angles):
    """Rotate points (..., n, 3) about a unit axis through the origin, each by its angle (T, n)."""
    cos, sin = np.cos(angles)[..., None], np.sin(angles)[..., None]
    along = (points @ axis)[..., None] * axis
    return points * cos + np.cross(axis, points) * sin + along * (1.0 - cos)


def _animate(points, seconds, diagonal):
    centre = points.mean(axis=0)
    centred = points - centre
    # Principal axes: length of the body, then height, then width (the cow's PCA order).
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    length, up = axes[0], axes[1]
    s = centred @ length
    s = s / np.abs(s).max()
    t = seconds[:, None]
    # A twist along the body and a sideways bend (head and tail swing to the same side).
    frames = _rotate_about(centred, length, 0.25 * np.sin(2 * np.pi * 0.35 * t + 1.0) * s)
    frames = _rotate_about(frames, up, 0.35 * np.sin(2 * np.pi * 0.5 * t) * s)
    # Gentle rigid sway about the vertical, a slow walk forward and a little bob.
    sway = Rotation.from_rotvec(0.08 * np.sin(2 * np.pi * 0.25 * seconds)[:, None] * up).as_matrix()
    walk = 0.3 * diagonal * seconds / max(seconds[-1], 1.0)
    bob = 0.01 * diagonal * np.sin(2 * np.pi * seconds)
    travel = centre + walk[:, None] * length + bob[:, None] * up
    return frames @ np.swapaxes(sway, 1, 2) + travel[:, None, :]


def _corrupt(clean, faces, rng, amplitude, rigid_noise, spike_frames, diagonal):
    n_frames, n, _ = clean.shape
    # Spatially smooth jitter, rescaled to the requested RMS.
    field = _regional(faces, n, n_frames, rng)
    field *= amplitude / np.sqrt(np.mean(np.sum(field**2, axis=2)))
    gain = np.ones(n_frames)
    gain[list(spike_frames)] = 5.0
    jitter = gain[:, None, None] * field + rng.normal(scale=0.1 * amplitude / np.sqrt(3.0), size=clean.shape)
    # Whole-body jitter: a small random rotation about the centroid and a translation per frame.
    centroids = clean.mean(axis=1, keepdims=True)
    shake = Rotation.from_rotvec(rng.normal(scale=rigid_noise / np.sqrt(3.0), size=(n_frames, 3))).as_matrix()
    shaken = (clean + jitter - centroids) @ np.swapaxes(shake, 1, 2) + centroids
    return shaken + rng.normal(scale=rigid_noise * diagonal / np.sqrt(3.0), size=(n_frames, 1, 3))


#: Noise kinds of :func:`corrupt`: per-vertex white jitter, spatially smooth regional jitter,
#: single-frame pops (regional jitter on a few frames only) and whole-body shake.
NOISE_KINDS = ("white", "regional", "pops", "shake")

#: The kinds of the benchmark matrix (``bench/bench_matrix.py``): :data:`NOISE_KINDS` and the
#: splice of two takes, ``corners``. Kept apart so that what iterates over :data:`NOISE_KINDS`
#: (the tests of cleaning noisy captures) keeps its meaning.
BENCH_NOISE_KINDS = NOISE_KINDS + ("corners",)

#: Frames over which a splice of ``corners`` blends the second take's offset in.
SPLICE_BLEND = 4


def corrupt(clean, faces, kind, level, *, seed=0):
    """One kind of capture noise on a clean motion, at ``level`` of the rest frame's diagonal.

    Parameters
    ----------
    clean : (T, n, 3) float array
    faces : (m, 3) int array
    kind : {'white', 'regional', 'pops', 'shake', 'corners'}
        ``white``: independent per vertex and frame, RMS ``level`` per vertex; ``regional``:
        white noise diffused over the mesh, RMS ``level``; ``pops``: regional jitter of RMS
        ``level`` on one frame in twelve (at least one, never the ends), nothing elsewhere;
        ``shake``: a random rigid motion per frame, ``level`` in translation and radians.
        ``corners`` (of :data:`BENCH_NOISE_KINDS`): two takes concatenated, the way an editor's
        splice leaves them. Up to a splice frame ``k`` (drawn from the middle half of the
        capture) the motion is the clean one; from ``k`` on it is the second take, placed off
        by a rigid transform (a rotation of ``level`` radians about a random axis through each
        frame's centroid and a translation of ``level`` of the diagonal in a random direction)
        which the splice blends in linearly over :data:`SPLICE_BLEND` frames: no jump in
        position, but the velocity changes at frames ``k`` and ``k + SPLICE_BLEND`` by a
        quarter of the offset per frame (two corners in every vertex's path). The frames up to
        ``k`` carry no noise, and the held offset after the blend is, like any rigid placement,
        not to be told from the motion by a smoother: it measures how a cleaner treats the
        corners and what it does around them.
    level : float
        Fraction of the first frame's bounding-box diagonal.
    seed : int

    Returns
    -------
    (T, n, 3) float64
    """
    clean = np.asarray(clean, dtype=np.float64)
    if kind not in BENCH_NOISE_KINDS:
        raise ValueError(f"kind must be one of {', '.join(BENCH_NOISE_KINDS)}, not {kind!r}")
    rng = np.random.default_rng(seed)
    T, n, _ = clean.shape
    diagonal = float(np.linalg.norm(np.ptp(clean[0], axis=0)))
    amplitude = level * diagonal
    if kind == "corners":
        first = T // 4
        splice = int(rng.integers(first, max(first, (3 * T) // 4 - SPLICE_BLEND) + 1))
        blend = np.clip((np.arange(T) - splice) / SPLICE_BLEND, 0.0, 1.0)
        axis, direction = rng.normal(size=(2, 3))
        axis, direction = axis / np.linalg.norm(axis), direction / np.linalg.norm(direction)
        turn = Rotation.from_rotvec(level * blend[:, None] * axis).as_matrix()
        centroids = clean.mean(axis=1, keepdims=True)
        moved = (clean - centroids) @ np.swapaxes(turn, 1, 2) + centroids
        return moved + (amplitude * blend)[:, None, None] * direction
    if kind == "white":
        return clean + rng.normal(scale=amplitude / np.sqrt(3.0), size=clean.shape)
    if kind == "shake":
        centroids = clean.mean(axis=1, keepdims=True)
        shake = Rotation.from_rotvec(rng.normal(scale=level / np.sqrt(3.0), size=(T, 3))).as_matrix()
        moved = (clean - centroids) @ np.swapaxes(shake, 1, 2) + centroids
        return moved + rng.normal(scale=amplitude / np.sqrt(3.0), size=(T, 1, 3))
    field = _regional(faces, n, T, rng)
    if kind == "pops":
        popped = np.zeros(T, dtype=bool)
        count = max(1, T // 12)
        popped[rng.choice(np.arange(1, T - 1), size=min(count, T - 2), replace=False)] = True
        field[~popped] = 0.0
        field[popped] *= amplitude / np.sqrt(np.mean(np.sum(field[popped] ** 2, axis=2)))
        return clean + field
    return clean + field * amplitude / np.sqrt(np.mean(np.sum(field**2, axis=2)))


def _regional(faces, n, n_frames, rng):
    """White noise diffused over the mesh ``(T, n, 3)`` (capture noise is correlated over a patch)."""
    faces = np.asarray(faces)
    rows = faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    cols = faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    adjacency = scipy.sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
    adjacency.data[:] = 1.0
    averaging = scipy.sparse.diags(1.0 / np.maximum(adjacency.sum(axis=1).A1, 1.0)) @ adjacency
    field = rng.normal(size=(n, n_frames * 3))
    for _ in range(8):
        field = 0.5 * field + 0.5 * (averaging @ field)
    return field.reshape(n, n_frames, 3).transpose(1, 0, 2)
