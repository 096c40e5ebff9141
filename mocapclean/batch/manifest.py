"""The batch manifest: assets to prepare once and shots to clean with them (TOML).

A manifest has four tables (see ``sample_configs/batch_manifest.toml``); relative paths are
relative to the manifest's directory::

    [batch]                # optional
    work = "work"          # chunk layers, asset files and the summary go here (default "work")
    chunk_frames = 48      # samples per Clean task (default 48)
    handles = "default"    # context samples each side of a chunk: a number or "default" (the flow's reach)
    summary = "work/summary.json"   # default WORK/summary.json

    [defaults]             # keys every shot takes unless it sets them
    config = "mocap_denoise.toml"   # a clean config (keys of CleanConfig)
    solver = "reduced"
    parameters = { steps = 8 }      # CleanConfig keys over the config file

    [assets.hero]          # one table per asset, prepared once (mocapclean prepare)
    captures = ["captures/hero_rom.usdc"]
    prim = "/World/hero/body"
    ghost_vertices = 1250  # optional: ghost_vertices, basis_size, energy, output
                           # (default WORK/assets/NAME.npz), config (default [defaults]'s:
                           # the clean config its noise model is derived for)

    [[shots]]              # one table per shot
    name = "sh010"         # default the input's stem; unique
    input = "shots/sh010.usdc"
    prims = ["/World/hero/body"]
    asset = "hero"         # needed by the reduced solver (chunks share its model)
    output = "out/sh010.usdc"
    frames = "1001:1100"   # optional; default the whole shot
    config = "..."         # optional: overrides [defaults]; so do solver and parameters

Every mistake is a :class:`~mocapclean.errors.ConfigError` of one line naming the manifest, the
table and the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
import tomllib
from pathlib import Path

from mocapclean.cli.prepare import PrepareConfig
from mocapclean.config import DEFAULT_GHOST_VERTICES, SOLVER_ALIASES, SOLVERS, CleanConfig, load_config, resolve_config
from mocapclean.errors import ConfigError

__all__ = ["Asset", "Manifest", "Shot", "load_manifest"]

#: Allowed keys of each table.
_KEYS = {
    "top": ("batch", "defaults", "assets", "shots"),
    "batch": ("work", "chunk_frames", "handles", "summary"),
    "defaults": ("config", "solver", "parameters"),
    "asset": ("captures", "prim", "ghost_vertices", "basis_size", "energy", "output", "config"),
    "shot": ("name", "input", "prims", "asset", "output", "frames", "config", "solver", "parameters"),
}
#: Shot and asset names: they name files and Open Job Description steps (at most 64 characters).
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,48}")
_ENERGIES = ("cubature", "ghost")


@dataclasses.dataclass(frozen=True)
class Asset:
    """An asset to prepare once: a named ``mocapclean prepare``.

    Attributes
    ----------
    name : str
    prepare : mocapclean.cli.prepare.PrepareConfig
        Captures, prim, the asset file (``output``) and the preparation parameters.
    """

    name: str
    prepare: PrepareConfig

    @property
    def output(self) -> Path:
        """The asset file (``.npz``)."""
        return self.prepare.output

    def prepare_args(self) -> list[str]:
        """The arguments of ``mocapclean`` that prepare the asset."""
        p = self.prepare
        basis = [] if p.basis_size is None else ["--basis-size", str(p.basis_size)]
        config = [] if p.config_path is None else ["--config", str(p.config_path)]
        return [
            "prepare",
            *map(str, p.inputs),
            "--prim",
            p.prim,
            "-o",
            str(p.output),
            "--ghost-vertices",
            str(p.ghost_vertices),
            "--energy",
            str(p.energy),
            *basis,
            *config,
        ]


@dataclasses.dataclass(frozen=True)
class Shot:
    """A shot to clean in chunks and assemble.

    Attributes
    ----------
    name : str
    input : pathlib.Path
    prims : tuple of str
        Meshes to clean; empty for every cleanable mesh.
    asset : str or None
        Name of the asset whose model the shot uses (reduced solver).
    output : pathlib.Path
        The assembled layer; its report is ``output`` with ``.report.json``.
    config : CleanConfig
        Effective parameters, ``frames`` included.
    solver : {'reduced', 'full-order'}
    """

    name: str
    input: Path
    prims: tuple[str, ...]
    asset: str | None
    output: Path
    config: CleanConfig
    solver: str

    @property
    def report(self) -> Path:
        """The shot's merged report."""
        return self.output.with_suffix(".report.json")


@dataclasses.dataclass(frozen=True)
class Manifest:
    """A validated manifest.

    Attributes
    ----------
    path : pathlib.Path
    work : pathlib.Path
    chunk_frames : int
    handles : int or None
        None for each shot's :func:`mocapclean.chunks.reach`.
    summary : pathlib.Path
    assets : dict of str to Asset
    shots : tuple of Shot
    """

    path: Path
    work: Path
    chunk_frames: int
    handles: int | None
    summary: Path
    assets: dict
    shots: tuple

    def chunk_dir(self, shot: Shot) -> Path:
        """Where the chunk layers of ``shot`` go."""
        return self.work / "chunks" / shot.name


def load_manifest(path) -> Manifest:
    """Read and validate a batch manifest.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Manifest

    Raises
    ------
    ConfigError
        An unreadable or invalid manifest, naming the table and key.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as error:
        raise ConfigError(f"{path}: cannot be read: {error.strerror}") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise ConfigError(f"{path}: not a valid TOML manifest: {error}") from None
    where = str(path)
    _check_keys(data, "top", where)
    base = path.parent
    batch = _table(data, "batch", where)
    _check_keys(batch, "batch", f"{where}: [batch]")
    work = _path(base, batch.get("work", "work"), f"{where}: [batch] work")
    chunk_frames = _integer(batch.get("chunk_frames", 48), 3, f"{where}: [batch] chunk_frames")
    handles = batch.get("handles", "default")
    if handles != "default":
        handles = _integer(handles, 0, f"{where}: [batch] handles")
    summary = (
        _path(base, batch["summary"], f"{where}: [batch] summary") if "summary" in batch else work / "summary.json"
    )

    defaults = _table(data, "defaults", where)
    _check_keys(defaults, "defaults", f"{where}: [defaults]")
    assets = {}
    for name, table in _table(data, "assets", where).items():
        assets[name] = _asset(name, table, defaults, base, work, f"{where}: [assets.{name}]")
    shots_data = data.get("shots", [])
    if not isinstance(shots_data, list) or not shots_data or not all(isinstance(s, dict) for s in shots_data):
        raise ConfigError(f"{where}: needs at least one [[shots]] table")
    shots = tuple(_shot(i, table, defaults, assets, base, where) for i, table in enumerate(shots_data))
    _check_unique(shots, assets, where)
    return Manifest(path, work, chunk_frames, None if handles == "default" else handles, summary, assets, shots)


def _asset(name: str, table, defaults: dict, base: Path, work: Path, where: str) -> Asset:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    if not _NAME.fullmatch(name):
        raise ConfigError(
            f"{where}: the name {name!r} must be 1-48 letters, digits, '.', '_' or '-' (it names files and farm steps)"
        )
    _check_keys(table, "asset", where)
    captures = table.get("captures")
    if not isinstance(captures, list) or not captures or not all(isinstance(c, str) for c in captures):
        raise ConfigError(f"{where}: captures must be a non-empty list of paths")
    prim = _string(table, "prim", where, required=True)
    energy = table.get("energy", "cubature")
    if energy not in _ENERGIES:
        raise ConfigError(f"{where}: energy = {energy!r} is not allowed: choose one of {', '.join(_ENERGIES)}")
    basis = table.get("basis_size")
    output = _path(base, table["output"], f"{where} output") if "output" in table else work / "assets" / f"{name}.npz"
    if output.suffix.lower() != ".npz":
        raise ConfigError(f"{where}: output {output} must be a .npz file")
    config_text = table.get("config", defaults.get("config"))
    return Asset(
        name,
        PrepareConfig(
            tuple(_path(base, c, f"{where} captures") for c in captures),
            prim,
            output,
            _integer(table.get("ghost_vertices", DEFAULT_GHOST_VERTICES), 4, f"{where} ghost_vertices"),
            None if basis is None else _integer(basis, 1, f"{where} basis_size"),
            energy,
            None if config_text is None else _path(base, config_text, f"{where} config"),
        ),
    )


def _shot(index: int, table: dict, defaults: dict, assets: dict, base: Path, manifest: str) -> Shot:
    label = f"{manifest}: shots[{index}]" + (f" ({table['name']})" if isinstance(table.get("name"), str) else "")
    _check_keys(table, "shot", label)
    input_path = _path(base, _string(table, "input", label, required=True), f"{label} input")
    name = _string(table, "name", label) or input_path.stem
    if not _NAME.fullmatch(name):
        raise ConfigError(
            f"{label}: name {name!r} must be 1-48 letters, digits, '.', '_' or '-' (it names files and farm steps)"
        )
    output = _path(base, _string(table, "output", label, required=True), f"{label} output")
    prims = table.get("prims", [])
    if not isinstance(prims, list) or not all(isinstance(p, str) and p.startswith("/") for p in prims):
        raise ConfigError(f"{label}: prims must be a list of absolute prim paths")
    solver = table.get("solver", defaults.get("solver", "reduced"))
    solver = SOLVER_ALIASES.get(solver, solver) if isinstance(solver, str) else solver
    if solver not in SOLVERS:
        raise ConfigError(f"{label}: solver = {solver!r} is not allowed: choose one of {', '.join(SOLVERS)}")
    asset = table.get("asset")
    if asset is not None and asset not in assets:
        raise ConfigError(f"{label}: asset {asset!r} is not in [assets] ({', '.join(assets) or 'none'})")
    if solver == "reduced" and asset is None:
        raise ConfigError(f"{label}: the reduced solver needs an asset, so that all chunks of the shot share one model")
    if solver == "full-order" and asset is not None:
        raise ConfigError(f"{label}: an asset holds a reduced model; it cannot be used with the full-order solver")
    config_text = table.get("config", defaults.get("config"))
    config_path = None if config_text is None else _path(base, config_text, f"{label} config")
    parameters = {**_table(defaults, "parameters", f"{manifest}: [defaults]"), **_table(table, "parameters", label)}
    from_file = load_config(config_path) if config_path is not None else {}
    try:
        config = resolve_config(
            CleanConfig(),
            {**from_file, **parameters},
            {"frames": table.get("frames")},
            config_path=f"{config_path or manifest} with the parameters of {label}",
        )
    except ConfigError as error:
        raise ConfigError(f"{label}: {error}") from None
    return Shot(name, input_path, tuple(prims), asset, output, config, solver)


def _check_unique(shots, assets, where: str) -> None:
    names, outputs = set(), {}
    for shot in shots:
        if shot.name in names:
            raise ConfigError(f"{where}: two shots are named {shot.name!r}: give each shot its own name")
        names.add(shot.name)
        for path, what in ((shot.output, "output"), (shot.report, "report")):
            key = path.resolve()
            if key in outputs:
                raise ConfigError(f"{where}: shot {shot.name}: {what} {path} is also {outputs[key]}")
            outputs[key] = f"the {what} of shot {shot.name}"
    for asset in assets.values():
        key = asset.output.resolve()
        if key in outputs:
            raise ConfigError(f"{where}: asset {asset.name}: output {asset.output} is also {outputs[key]}")
        outputs[key] = f"the file of asset {asset.name}"
    inputs = {shot.input.resolve(): f"the input of shot {shot.name}" for shot in shots}
    inputs.update({c.resolve(): f"a capture of asset {a.name}" for a in assets.values() for c in a.prepare.inputs})
    for key, what in outputs.items():
        if key in inputs:
            raise ConfigError(f"{where}: {what} would overwrite {inputs[key]} ({key})")


def _check_keys(table: dict, kind: str, where: str) -> None:
    for key in table:
        if key not in _KEYS[kind]:
            close = difflib.get_close_matches(str(key), _KEYS[kind], n=1)
            hint = f"; did you mean '{close[0]}'?" if close else f"; valid keys: {', '.join(_KEYS[kind])}"
            raise ConfigError(f"{where}: unknown key '{key}'{hint}")


def _table(data: dict, key: str, where: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: {key} must be a table")
    return value


def _string(table: dict, key: str, where: str, *, required: bool = False) -> str | None:
    value = table.get(key)
    if value is None and required:
        raise ConfigError(f"{where}: {key} is missing")
    if value is not None and (not isinstance(value, str) or not value.strip()):
        raise ConfigError(f"{where}: {key} = {value!r} must be a non-empty string")
    return value


def _integer(value, low: int, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{where} = {value!r} must be an integer >= {low}")
    return value


def _path(base: Path, value, where: str) -> Path:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where} = {value!r} must be a path")
    return base / value
