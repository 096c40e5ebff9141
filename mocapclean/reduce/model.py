"""The per-asset reduced model: subspace, ghost mesh and (optionally) cubature, and its asset file.

The heavy work (thin SVD of all frames, edge collapse, cubature fit) is done once per asset by
:meth:`ReducedModel.from_curve`; :meth:`ReducedModel.solver_for` then builds the cheap per-window
:class:`~mocapclean.reduce.solver.ReducedSolver` (the window's augmentation vectors and element
Jacobians). An asset file is one ``.npz`` of plain arrays (no pickle) with the mesh topology's
fingerprint, the parameters and the tool version; :meth:`ReducedModel.load_asset` refuses a file
whose topology does not match the cache.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from dataclasses import dataclass, field

import numpy as np

from mocapclean.config import DEFAULT_GHOST_VERTICES
from mocapclean.energy import DEFAULT_MATERIAL, KINDS, MeshTopology, ShellsMaterial
from mocapclean.errors import InputError
from mocapclean.reduce.cubature import DEFAULT_CUBATURE_MAX_ELEMENTS, Cubature, fit_cubature, reduced_force_columns
from mocapclean.reduce.ghost import GhostMesh, ghost_mesh
from mocapclean.reduce.problem import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE, unit_length
from mocapclean.reduce.solver import ReducedSolver
from mocapclean.reduce.subspace import DEFAULT_VARIANCE, Subspace, augmentation, flow_tangents, pca_subspace

__all__ = ["ReducedModel", "ASSET_FORMAT"]

#: Version of the asset file layout.
ASSET_FORMAT = 1
#: The cubature's arrays in an asset file (``cubature_{name}``), in the order of :class:`Cubature`'s fields.
_CUBATURE_FIELDS = tuple(kind.name for kind in KINDS) + tuple(kind.weights for kind in KINDS)
#: Prefix of the arrays of :attr:`ReducedModel.derived` in an asset file.
_DERIVED = "derived_"

#: Relative training-force residual of the cubature fit, and its number of training energies: the
#: loosest tolerance and fewest samples at which the cubature flow stays as close to the full-order
#: flow as the whole ghost's (docs/method.md).
DEFAULT_CUBATURE_TOLERANCE = 3e-3
DEFAULT_CUBATURE_SAMPLES = 32

#: Curves with fewer frames than this get the flow tangents (9) in their basis (paper, section 6).
COARSE_CURVE = 20


def _tool_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mocapclean")
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True, eq=False)
class ReducedModel:
    """Subspace and evaluation mesh of one asset (a mesh topology).

    Attributes
    ----------
    topology : MeshTopology
        The fine mesh.
    subspace : Subspace
    ghost : GhostMesh
    cubature : Cubature or None
        Cubature elements of the ghost mesh (``energy='cubature'``), or None to evaluate the
        energy on the whole ghost mesh.
    augment : bool
        Whether solvers add each frame's own displacement to the basis.
    parameters : dict
        The build parameters (stored in the asset file).
    material : ShellsMaterial
    derived : dict
        What the cleaning derived from the captures besides the model (rigid reference, noise
        model, strengths chosen; :func:`mocapclean.clean.derive_asset`): arrays and JSON values,
        opaque here and kept by the asset file; empty for a model of the subspace alone.
    """

    topology: MeshTopology
    subspace: Subspace
    ghost: GhostMesh
    cubature: Cubature | None
    augment: bool = True
    parameters: dict = field(default_factory=dict)
    material: ShellsMaterial = DEFAULT_MATERIAL
    derived: dict = field(default_factory=dict)

    @classmethod
    def from_curve(
        cls,
        points: np.ndarray,
        topology: MeshTopology,
        *,
        ghost_vertices: int = DEFAULT_GHOST_VERTICES,
        basis_size: int | None = None,
        variance: float = DEFAULT_VARIANCE,
        energy: str = "cubature",
        augment: bool = True,
        closed: bool = False,
        cubature_tolerance: float = DEFAULT_CUBATURE_TOLERANCE,
        cubature_max_elements: int = DEFAULT_CUBATURE_MAX_ELEMENTS,
        cubature_samples: int = DEFAULT_CUBATURE_SAMPLES,
        seed: int = 0,
        material: ShellsMaterial = DEFAULT_MATERIAL,
    ) -> ReducedModel:
        """Build the model of an asset from one or several of its captures (frames stacked).

        Parameters
        ----------
        points : (T, n, 3) float array
            Frames of the asset's captures (stacked along the first axis).
        topology : MeshTopology
        ghost_vertices : int
            Target size of the ghost mesh (meshes not larger are used as they are).
        basis_size : int, optional
            Shared basis size ``d``; default from ``variance``, clamped to ``DEFAULT_SUBSPACE_RANGE``.
        variance : float
            Explained fraction of the squared displacements for the automatic size.
        energy : {'cubature', 'ghost'}
            Evaluate the reduced energy on cubature elements of the ghost mesh fitted to the
            ghost's reduced forces (default: as accurate against full order, and much faster per
            step; docs/method.md) or on the whole ghost mesh (the paper).
        augment : bool
            Per-frame augmentation of the basis (off for curves whose frames change, e.g. geodesics).
        closed : bool
            Whether the curve is closed (for the flow tangents of coarse curves).
        cubature_tolerance, cubature_max_elements : float, int
            Relative training-force residual and element cap per kind of the cubature fit.
        cubature_samples : int
            Number of training energies (neighbour pairs and perturbed shapes in the subspace).
        seed : int
            Of the training perturbations (the build is deterministic).
        material : ShellsMaterial, optional

        Returns
        -------
        ReducedModel
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 3 or points.shape[1:] != (topology.n_vertices, 3):
            raise InputError(f"frames of shape {points.shape} do not match a mesh of {topology.n_vertices} vertices")
        if energy not in ("ghost", "cubature"):
            raise InputError(f"energy must be 'ghost' or 'cubature', not {energy!r}")
        extra = (
            flow_tangents(points, topology, closed=closed, material=material) if len(points) < COARSE_CURVE else None
        )
        subspace = pca_subspace(points, basis_size=basis_size, variance=variance, extra=extra)
        ghost = ghost_mesh(subspace.reference, topology, target_vertices=ghost_vertices)
        parameters = dict(
            ghost_vertices=int(ghost_vertices),
            basis_size=basis_size,
            variance=float(variance),
            energy="ghost",
            augment=bool(augment),
            closed=bool(closed),
            frames=int(len(points)),
        )
        model = cls(topology, subspace, ghost, None, bool(augment), parameters, material)
        if energy == "cubature":
            model = model.with_cubature(
                points,
                tolerance=cubature_tolerance,
                max_elements=cubature_max_elements,
                samples=cubature_samples,
                seed=seed,
            )
        return model

    def with_cubature(
        self,
        points: np.ndarray,
        *,
        tolerance: float = DEFAULT_CUBATURE_TOLERANCE,
        max_elements: int = DEFAULT_CUBATURE_MAX_ELEMENTS,
        samples: int = DEFAULT_CUBATURE_SAMPLES,
        seed: int = 0,
    ) -> ReducedModel:
        """This model with cubature elements of its ghost fitted to frames ``(T, n, 3)`` of the asset.

        Parameters
        ----------
        points : (T, n, 3) float array
            Frames in the frame of the subspace (e.g. the registered sample the subspace came from).
        tolerance, max_elements : float, int
            Relative training-force residual and element cap per kind of the fit.
        samples : int
            Number of training energies (neighbour pairs and perturbed shapes in the subspace).
        seed : int
            Of the training perturbations (the build is deterministic).

        Returns
        -------
        ReducedModel
        """
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 3 or points.shape[1:] != (self.topology.n_vertices, 3):
            raise InputError(
                f"frames of shape {points.shape} do not match a mesh of {self.topology.n_vertices} vertices"
            )
        cubature = _fit(
            points,
            self.subspace,
            self.ghost,
            augment=self.augment,
            samples=samples,
            seed=seed,
            tolerance=tolerance,
            max_elements=max_elements,
            material=self.material,
        )
        parameters = dict(
            self.parameters,
            energy="cubature",
            cubature_tolerance=float(tolerance),
            cubature_max_elements=int(max_elements),
            cubature_samples=int(samples),
            seed=int(seed),
        )
        return dataclasses.replace(self, cubature=cubature, parameters=parameters)

    @property
    def evaluation(self):
        """Elements of the evaluation mesh and the fine index of each of its vertices."""
        elements = self.ghost.topology.elements
        if self.cubature is None:
            return elements, self.ghost.vertices
        subset, used = self.cubature.elements(elements)
        return subset, self.ghost.vertices[used]

    def solver_for(
        self,
        points: np.ndarray,
        *,
        method: str = "newton",
        tolerance: float = DEFAULT_TOLERANCE,
        max_iterations: int = DEFAULT_MAX_ITERATIONS,
    ) -> ReducedSolver:
        """The solver of a window of frames ``(T, n, 3)`` (each frame exactly representable with augmentation)."""
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 3 or points.shape[1:] != (self.topology.n_vertices, 3):
            raise InputError(
                f"frames of shape {points.shape} do not match the asset's mesh of {self.topology.n_vertices} vertices"
            )
        elements, vertices = self.evaluation
        aug = augmentation(self.subspace, points) if self.augment else None
        loose = self.topology.unreferenced
        return ReducedSolver(
            elements,
            vertices,
            self.subspace.reference,
            self.subspace.basis,
            aug,
            material=self.material,
            method=method,
            tolerance=tolerance,
            max_iterations=max_iterations,
            unit=unit_length(self.subspace.reference),
            held=(loose, points[:, loose]) if loose.size else None,
        )

    # -- asset files --------------------------------------------------------------------------

    def save_asset(self, path: str | os.PathLike) -> None:
        """Write the model to an ``.npz`` asset file, atomically."""
        from mocapclean.io.atomic import atomic_output

        meta = dict(
            format=ASSET_FORMAT,
            fingerprint=self.topology.fingerprint(),
            n_vertices=self.topology.n_vertices,
            version=_tool_version(),
            parameters=self.parameters,
            explained=self.subspace.explained,
            material=dict(
                k_length=self.material.k_length,
                k_area=self.material.k_area,
                k_bending=self.material.k_bending,
                floor=self.material.floor,
            ),
            cubature_errors=None if self.cubature is None else self.cubature.errors,
            derived={k: v for k, v in self.derived.items() if not isinstance(v, np.ndarray)},
        )
        arrays = dict(
            meta=np.array(json.dumps(meta)),
            reference=self.subspace.reference,
            basis=self.subspace.basis,
            singular_values=self.subspace.singular_values,
            ghost_vertices=self.ghost.vertices,
            ghost_faces=self.ghost.topology.faces,
        )
        if self.cubature is not None:
            for name in _CUBATURE_FIELDS:
                arrays[f"cubature_{name}"] = getattr(self.cubature, name)
        arrays.update({f"{_DERIVED}{k}": v for k, v in self.derived.items() if isinstance(v, np.ndarray)})
        with atomic_output(path) as tmp:
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)

    @classmethod
    def load_asset(cls, path: str | os.PathLike, topology: MeshTopology) -> ReducedModel:
        """Read an asset file (a path, or a binary file object already read) for a cache of mesh ``topology``.

        Raises
        ------
        InputError
            An unreadable file, an unknown format, or a topology that does not match the cache's.
        """
        from mocapclean.io.checks import require_input_file

        if isinstance(path, (str, os.PathLike)):
            require_input_file(path)
        if not zipfile.is_zipfile(path):
            raise InputError(
                f"{path}: not a readable mocapclean asset file (not a .npz archive written by mocapclean prepare)"
            )
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise InputError(f"{path}: not a readable mocapclean asset file ({error})") from None
        if "meta" not in arrays:
            raise InputError(f"{path}: not a mocapclean asset file (no metadata)")
        meta = json.loads(str(arrays["meta"]))
        if meta.get("format") != ASSET_FORMAT:
            raise InputError(f"{path}: asset format {meta.get('format')} is not supported (expected {ASSET_FORMAT})")
        if meta["fingerprint"] != topology.fingerprint():
            raise InputError(
                f"{path}: the asset was prepared for another mesh (topology {meta['fingerprint']}, "
                f"{meta['n_vertices']} vertices); this cache's mesh is {topology.fingerprint()} with "
                f"{topology.n_vertices} vertices: run mocapclean prepare on captures of this mesh"
            )
        subspace = Subspace(arrays["reference"], arrays["basis"], arrays["singular_values"], float(meta["explained"]))
        ghost_vertices = arrays["ghost_vertices"]
        ghost = GhostMesh(ghost_vertices, MeshTopology.from_triangles(arrays["ghost_faces"], len(ghost_vertices)))
        cubature = None
        if "cubature_edges" in arrays:
            cubature = Cubature(
                *(arrays[f"cubature_{name}"] for name in _CUBATURE_FIELDS),
                errors=meta["cubature_errors"],
            )
        params = meta["parameters"]
        derived = {
            **meta.get("derived", {}),
            **{name[len(_DERIVED) :]: a for name, a in arrays.items() if name.startswith(_DERIVED)},
        }
        return cls(
            topology,
            subspace,
            ghost,
            cubature,
            bool(params["augment"]),
            params,
            ShellsMaterial(**meta["material"]),
            derived,
        )


def _fit(points, subspace, ghost, *, augment, samples, seed, tolerance, max_elements, material) -> Cubature:
    """Cubature of the ghost's reduced forces on energies between the capture's own frames.

    Training energies: rest shape a frame, deformed shape a nearby frame (1 to 3 frames on) moved
    by a random reduced displacement (shared basis and the frame's augmentation) of the size of a
    typical frame-to-frame step, so the fit
    sees the forces of the averages the flow solves, and of the shapes its iterates pass through.
    """
    rng = np.random.default_rng(seed)
    T = len(points)
    v = ghost.vertices
    # Fitted in the unit the solver measures in (solver_for), whose balance of terms it must reproduce.
    unit = unit_length(subspace.reference)
    ghost_points = points[:, v] / unit
    d = subspace.dim
    U = subspace.basis.reshape(-1, 3, d)[v].reshape(-1, d)
    rest = rng.integers(0, T, samples)
    other = np.clip(rest + rng.choice([-3, -2, -1, 1, 2, 3], samples), 0, T - 1)
    steps = np.linalg.norm(np.diff(points, axis=0).reshape(max(T - 1, 1), -1), axis=1) if T > 1 else np.ones(1)
    step = (float(np.median(steps)) if T > 1 else 1e-3 * float(np.linalg.norm(np.ptp(points[0], axis=0)))) / unit
    aug = augmentation(subspace, points[other])[:, v] if augment else None
    direction = rng.standard_normal((samples, d + (aug is not None)))
    direction *= (step / np.linalg.norm(direction, axis=1))[:, None]
    deformed = ghost_points[other] + (direction[:, :d] @ U.T).reshape(samples, -1, 3)
    if aug is not None:
        # Along the frame's own direction too: on a noisy capture that is where the noise is, and
        # a fit that never moved along it would leave the energy's stiffness there untrained.
        deformed += direction[:, d, None, None] * aug
    columns = reduced_force_columns(ghost_points[rest], deformed, ghost.topology.elements, U, aug, material)
    return fit_cubature(columns, tolerance=tolerance, max_elements=max_elements)
