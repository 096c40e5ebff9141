"""The parameters of ``mocapclean clean``: defaults, TOML config files and command-line overrides.

Precedence: a command-line option overrides the config file, which overrides the defaults of
:class:`CleanConfig`. A config file is flat TOML whose keys are the field names of
:class:`CleanConfig` (see ``sample_configs/``); an unknown key or an out-of-range value is a
:class:`~mocapclean.errors.ConfigError` that names the file (or option), the key, the value
and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from mocapclean.errors import ConfigError, InputError

__all__ = [
    "CleanConfig",
    "load_config",
    "resolve_config",
    "parse_frames",
    "parse_pin_frames",
    "DEFAULT_GHOST_VERTICES",
    "DEFAULT_CUBATURE_MAX_ELEMENTS",
    "DEFAULT_WINDOW",
    "DEFAULT_OVERLAP",
    "DEFAULT_SUBSPACE_RANGE",
    "DEFAULT_FPS",
    "SOLVERS",
    "SOLVER_ALIASES",
    "QA_LEVELS",
    "QA_LEVEL_ALIASES",
    "ENERGIES",
    "ENERGY_ALIASES",
    "canonical_choice",
]

# Defaults that the commands' options and the library's keyword arguments share with CleanConfig:
# one definition each, imported where they are used (sample_configs/*.toml restate them for readers).
#: Target vertices of the ghost mesh that evaluates the reduced energy (the paper's size, Table 1).
DEFAULT_GHOST_VERTICES = 1250
#: Cap on the cubature elements chosen per element kind.
DEFAULT_CUBATURE_MAX_ELEMENTS = 400
#: Frames per processing window, and frames shared by consecutive windows.
DEFAULT_WINDOW = 240
DEFAULT_OVERLAP = 64
#: Bounds (inclusive) on the dimension of the PCA subspace.
DEFAULT_SUBSPACE_RANGE = (10, 30)
#: Playback rate (frames per second) assumed where neither a file nor the caller gives one.
DEFAULT_FPS = 24.0
#: Solvers of ``clean`` (``--solver``, a batch shot's ``solver``): the reduced-order solver of
#: section 6 (the default), or the full-order Newton solver on every vertex coordinate.
SOLVERS = ("reduced", "full-order")
# Earlier spellings of a choice stay accepted (hidden from help) through one alias table per option.
#: Earlier spellings of the solvers.
SOLVER_ALIASES = {"full": "full-order"}
#: QA levels of ``clean`` (``--qa-level``, ``clean_curve(qa=...)``): the metrics of all frames, the
#: energies and gradients of a sample of the frames (every 8th), or only displacement and convergence.
QA_LEVELS = ("all", "sampled", "none")
#: Earlier spellings of the QA levels.
QA_LEVEL_ALIASES = {"full": "all", "fast": "sampled"}
#: Elements the reduced solves of ``geodesic`` and ``bezier`` evaluate (``--energy``): all elements
#: of the fine mesh, a ghost mesh, or cubature elements; ``auto`` picks by the mesh's size.
ENERGIES = ("auto", "fine", "ghost", "cubature")
#: Earlier spellings of the energies.
ENERGY_ALIASES = {"full": "fine"}


def canonical_choice(name: str, value: str, choices: tuple, aliases: dict) -> str:
    """``value``, or the choice that its earlier spelling in ``aliases`` names.

    Raises
    ------
    InputError
        ``value`` is neither one of ``choices`` nor an alias of one (the message names ``name``).
    """
    value = aliases.get(value, value)
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(choices)}, not {value!r}")
    return value


@dataclass(frozen=True)
class CleanConfig:
    """Every knob of ``mocapclean clean``, validated.

    Attributes
    ----------
    steps : int
        Flow iterations (>= 0); more steps smooth more.
    tau : float
        Step size of the flow in (0, 1]: the weight moved from a shape to its two neighbours.
    fused_steps : int
        Steps solved as one (>= 1): each frame's one elastic average takes the examples and the
        composed weights of that many steps (:func:`mocapclean.flow.flow.fused_weights`). Fewer
        solves for about the same smoothing with uniform weights; with length weights two fused
        steps roughened a real capture (docs/method.md).
    restore : float or 'auto'
        Restoring force rho in [0, 1] pulling every frame toward its (denoised) input (0 = free
        flow, 1 = no change); ``'auto'`` chooses it per mesh from the capture's noise
        (:func:`mocapclean.flow.denoise.choose_restore`).
    pin_frames : tuple of (int, int)
        Inclusive ranges ``(first, last)`` of frame numbers (keyframes) whose restoring force is
        ``pin_restore`` instead; sorted and merged, never expanded (``0-10000000`` is one range).
    pin_restore : float
        Restoring force of pinned frames in [0, 1] (1 = kept exactly).
    averaging : {'asymmetric', 'symmetric'}
        Shape averaging with one energy term (paper eq. 10, faster) or both (eq. 1).
    weights : {'uniform', 'length'}
        Neighbour weights of the flow: equal, or proportional to segment lengths (keeps the
        timing of the motion, paper section 4).
    rigid : {'keep', 'smooth'}
        Keep the rigid motion of every frame, or smooth the rigid trajectory separately.
    rigid_strength : float or 'auto'
        Standard deviation in frames (>= 0) of the Gaussian that smooths the rigid trajectory;
        ``'auto'`` chooses it per mesh from the trajectory's noise.
    denoise : {'auto', 'off'}
        Take the noise that the capture's principal components tell apart out of the frames the
        flow averages, and let single-frame pops be replaced by their neighbours' average
        (:mod:`mocapclean.flow.denoise`); ``'off'`` averages the frames as they are.
    window : int
        Frames per processing window (>= 4): a capture is read and flowed window by window, so
        this bounds the memory; see :mod:`mocapclean.flow.windows`.
    overlap : int
        Frames shared by consecutive windows (0 <= overlap < window); a capture longer than a
        window needs an overlap above twice the flow's reach, at least 3.
    jobs : int
        Worker processes for windows (>= 1).
    ghost_vertices : int
        Vertices of the coarse (ghost) mesh used to evaluate the energy (>= 4).
    cubature_elements : int
        Most cubature elements per element kind (edges, faces, hinges; >= 1): fewer evaluate
        faster and fit the training forces less closely.
    reduced_energy : {'cubature', 'ghost'}
        Evaluate the reduced energy on cubature elements fitted to the ghost mesh (fast) or on
        the whole ghost mesh (the paper's scheme).
    subspace_min : int
        Smallest dimension of the PCA subspace (>= 1, <= ``subspace_max``).
    subspace_max : int
        Largest dimension of the PCA subspace (>= ``subspace_min``).
    subspace_variance : float
        Fraction in (0, 1] of the variance of the capture the subspace must explain.
    solver_tol : float
        Convergence tolerance (> 0) of the averaging solvers: a frame has converged when its
        Newton step moves no vertex further than ``solver_tol`` times the bounding-box diagonal.
    solver_max_iter : int
        Iterations (>= 1) of the averaging solver before a frame counts as not converged.
    qa_max_displacement : float
        QA threshold (> 0): largest allowed displacement of a vertex, relative to the
        bounding-box diagonal of its frame.
    qa_max_unconverged : int
        QA threshold (>= 0): frames per mesh allowed not to converge.
    qa_max_jitter_ratio : float
        QA threshold (> 0): largest allowed ratio of the output's positional jitter (RMS second
        difference over all frames) to the input's; 1 fails a shot whose jitter rose.
    frames : tuple of (float or None), or None
        Inclusive range ``(start, end)`` of time codes to clean; None ends are open.
    sublayer_source : bool
        Whether the output layer sublayers the source.
    """

    # As sample_configs/mocap_denoise.toml (which allows qa_max_displacement 0.08): strengths
    # chosen from each capture's noise.
    steps: int = 8
    tau: float = 0.5
    fused_steps: int = 1
    restore: float | str = "auto"
    pin_frames: tuple[tuple[int, int], ...] = ()
    pin_restore: float = 1.0
    averaging: str = "asymmetric"
    weights: str = "length"
    rigid: str = "smooth"
    rigid_strength: float | str = "auto"
    denoise: str = "auto"
    window: int = DEFAULT_WINDOW
    overlap: int = DEFAULT_OVERLAP
    jobs: int = 1
    ghost_vertices: int = DEFAULT_GHOST_VERTICES
    cubature_elements: int = DEFAULT_CUBATURE_MAX_ELEMENTS
    reduced_energy: str = "cubature"
    subspace_min: int = DEFAULT_SUBSPACE_RANGE[0]
    subspace_max: int = DEFAULT_SUBSPACE_RANGE[1]
    subspace_variance: float = 0.999
    solver_tol: float = 1e-5
    solver_max_iter: int = 100
    qa_max_displacement: float = 0.05
    qa_max_unconverged: int = 0
    qa_max_jitter_ratio: float = 1.0
    frames: tuple[float | None, float | None] | None = None
    sublayer_source: bool = False

    def __post_init__(self):
        for field in dataclasses.fields(self):
            # Normalise in place (lists to tuples, ints to floats) on the frozen instance.
            object.__setattr__(self, field.name, _check(field.name, getattr(self, field.name)))
        _check_together({field.name: getattr(self, field.name) for field in dataclasses.fields(self)})

    def to_dict(self) -> dict:
        """The parameters as JSON-ready plain types (lists for tuples), for reports and provenance."""
        return {
            name: [list(item) if isinstance(item, tuple) else item for item in value]
            if isinstance(value, tuple)
            else value
            for name, value in dataclasses.asdict(self).items()
        }

    def qa_thresholds(self) -> dict:
        """The QA thresholds in the form :func:`mocapclean.report.json.summarize_quality` takes."""
        return {
            "max_displacement": self.qa_max_displacement,
            "max_unconverged": self.qa_max_unconverged,
            "max_jitter_ratio": self.qa_max_jitter_ratio,
        }


_FIELDS = {field.name: field for field in dataclasses.fields(CleanConfig)}

_CHOICES = {
    "averaging": ("asymmetric", "symmetric"),
    "weights": ("uniform", "length"),
    "rigid": ("keep", "smooth"),
    "reduced_energy": ("cubature", "ghost"),
    "denoise": ("auto", "off"),
}
#: Keys that also take "auto" (chosen from the data).
_AUTO = ("restore", "rigid_strength")

#: key -> (lower, lower inclusive, upper, upper inclusive, description of the allowed range)
_RANGES = {
    # Upper bounds keep a typo (steps = 10000000000000000000) from running for ever.
    "steps": (0, True, 10_000, True, "0 <= steps <= 10000"),
    "tau": (0.0, False, 1.0, True, "0 < tau <= 1"),
    "fused_steps": (1, True, 16, True, "1 <= fused_steps <= 16"),
    "restore": (0.0, True, 1.0, True, "0 <= restore <= 1"),
    "pin_restore": (0.0, True, 1.0, True, "0 <= pin_restore <= 1"),
    # A sanity bound: beyond 1000 frames of Gaussian the rigid placement is a straight line anyway.
    "rigid_strength": (0.0, True, 1000.0, True, "0 <= rigid_strength <= 1000 (frames)"),
    "window": (4, True, math.inf, False, "window >= 4"),
    # Any overlap when one window covers the capture; more windows need more (mocapclean.clean._plan).
    "overlap": (0, True, math.inf, False, "overlap >= 0"),
    "jobs": (1, True, math.inf, False, "jobs >= 1"),
    "ghost_vertices": (4, True, math.inf, False, "ghost_vertices >= 4"),
    "cubature_elements": (1, True, math.inf, False, "cubature_elements >= 1"),
    "subspace_min": (1, True, math.inf, False, "subspace_min >= 1"),
    "subspace_max": (1, True, math.inf, False, "subspace_max >= 1"),
    "subspace_variance": (0.0, False, 1.0, True, "0 < subspace_variance <= 1"),
    "solver_tol": (0.0, False, math.inf, False, "solver_tol > 0"),
    "solver_max_iter": (1, True, 10_000, True, "1 <= solver_max_iter <= 10000"),
    "qa_max_displacement": (0.0, False, math.inf, False, "qa_max_displacement > 0"),
    "qa_max_unconverged": (0, True, math.inf, False, "qa_max_unconverged >= 0"),
    "qa_max_jitter_ratio": (0.0, False, math.inf, False, "qa_max_jitter_ratio > 0"),
}


def load_config(path) -> dict:
    """Read a TOML config file into a dict of parameters.

    Parameters
    ----------
    path : str or os.PathLike
        A flat TOML file whose keys are :class:`CleanConfig` fields.

    Returns
    -------
    dict
        The key/value pairs as read (checked by :func:`resolve_config`).

    Raises
    ------
    ConfigError
        When the file cannot be read, is not valid TOML, has tables, or has an unknown key.
    """
    path = Path(path)
    try:
        # utf-8-sig: a byte order mark (as some Windows editors write) is not TOML, but harmless.
        data = tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except OSError as error:
        raise ConfigError(f"config file '{path}': cannot be read: {error.strerror}") from None
    except UnicodeDecodeError as error:
        raise ConfigError(f"config file '{path}': not UTF-8 text (byte {error.start}); TOML files are UTF-8") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"config file '{path}': not valid TOML: {error}") from None
    _check_keys(data, f"config file '{path}'")
    return data


def resolve_config(defaults, toml_dict=None, cli_overrides=None, *, config_path=None) -> CleanConfig:
    """Merge defaults, a config file and command-line options into a validated config.

    Parameters
    ----------
    defaults : CleanConfig or Mapping
        The base parameters (usually ``CleanConfig()``).
    toml_dict : Mapping, optional
        Parameters read by :func:`load_config`; they override ``defaults``.
    cli_overrides : Mapping, optional
        Parameters given on the command line; ``None`` values mean "not given". They
        override the config file. ``frames`` and ``pin_frames`` may be the option strings.
    config_path : str or os.PathLike, optional
        The file ``toml_dict`` came from, named in error messages.

    Returns
    -------
    CleanConfig

    Raises
    ------
    ConfigError
        Naming the source, key, value and allowed range of the first invalid parameter.
    """
    base = defaults.to_dict() if isinstance(defaults, CleanConfig) else dict(defaults)
    file_source = f"config file '{config_path}'" if config_path is not None else "config file"
    layers = [
        ({name: field.default for name, field in _FIELDS.items()}, "built-in defaults"),
        (base, "defaults"),
        (dict(toml_dict or {}), file_source),
        ({k: v for k, v in (cli_overrides or {}).items() if v is not None}, "command line"),
    ]
    merged, origin = {}, {}
    for values, source in layers:
        _check_keys(values, source)
        for key, value in values.items():
            merged[key] = _check(key, value, source)
            origin[key] = source
    _check_together(merged, origin)
    return CleanConfig(**merged)


def parse_frames(text):
    """Parse ``--frames START:END`` (inclusive time codes; either end may be left open).

    Parameters
    ----------
    text : str
        E.g. ``"1001:1100"``, ``"1001:"``, ``":1100"``, ``"12.5:40"``.

    Returns
    -------
    tuple of (float or None)
        ``(start, end)``.
    """
    return _check_frames(text, "")


def _parse_frames(text, where):
    parts = str(text).split(":")
    if len(parts) != 2:
        raise ConfigError(f"frames '{text}'{where}: expected START:END, e.g. 1001:1100 (either end may be empty)")
    try:
        return tuple(float(part) if part.strip() else None for part in parts)
    except ValueError:
        raise ConfigError(
            f"frames '{text}'{where}: START and END must be numbers (time codes), e.g. 1001:1100"
        ) from None


_PIN_ITEM = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_pin_frames(text):
    """Parse ``--pin-frames 1,5,10-20`` (frame numbers and inclusive ranges).

    Parameters
    ----------
    text : str
        Comma-separated non-negative frame numbers or ``A-B`` ranges with ``A <= B``; empty
        for none.

    Returns
    -------
    tuple of (int, int)
        Inclusive ranges, sorted and merged (overlapping or adjacent ones become one).
    """
    return _check_pin_frames(str(text), "")


def _parse_pin_frames(text, where):
    if not text.strip():
        return ()
    ranges = []
    for item in text.split(","):
        match = _PIN_ITEM.match(item)
        if match is None:
            raise ConfigError(
                f"pin_frames '{text}'{where}: '{item.strip()}' is not a frame number or a range A-B, e.g. 1,5,10-20"
            )
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) is not None else first
        if last < first:
            raise ConfigError(f"pin_frames '{text}'{where}: range '{item.strip()}' ends before it starts")
        ranges.append((first, last))
    return _merged(ranges)


def _merged(ranges):
    """Inclusive integer ranges sorted, with overlapping and adjacent ones joined."""
    merged: list[tuple[int, int]] = []
    for first, last in sorted(ranges):
        if merged and first <= merged[-1][1] + 1:
            merged[-1] = (merged[-1][0], max(merged[-1][1], last))
        else:
            merged.append((first, last))
    return tuple(merged)


def _check_keys(values, source):
    for key in values:
        if key not in _FIELDS:
            close = difflib.get_close_matches(str(key), list(_FIELDS), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else f"; valid keys: {', '.join(_FIELDS)}"
            raise ConfigError(f"{source}: unknown key '{key}'{hint}")


def _check(key, value, source=None):
    """Validate and normalise one parameter; raise a ConfigError naming key, value and source."""
    where = "" if source is None else f" (from {source})"
    default = _FIELDS[key].default
    if key == "frames":
        return _check_frames(value, where)
    if key == "pin_frames":
        return _check_pin_frames(value, where)
    if key in _AUTO and value == "auto":
        return value
    if key in _CHOICES:
        if value not in _CHOICES[key]:
            raise ConfigError(f"{key} = {value!r}{where} is not allowed: choose one of {', '.join(_CHOICES[key])}")
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r}{where} must be true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r}{where} must be an integer")
    elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key} = {value!r}{where} must be a finite number")
    low, low_closed, high, high_closed, allowed = _RANGES[key]
    if (value < low or (value == low and not low_closed)) or (value > high or (value == high and not high_closed)):
        raise ConfigError(f"{key} = {value!r}{where} is out of range: allowed {allowed}")
    return value if isinstance(default, int) else float(value)


def _check_frames(value, where):
    if value is None:
        return None
    if isinstance(value, str):
        value = _parse_frames(value, where)
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(f'frames = {value!r}{where} must be "START:END" or [START, END]')
    ends = []
    for end in value:
        if end is not None and (isinstance(end, bool) or not isinstance(end, (int, float)) or not math.isfinite(end)):
            raise ConfigError(f"frames = {value!r}{where}: START and END must be finite numbers")
        ends.append(None if end is None else float(end))
    if ends[0] is not None and ends[1] is not None and ends[0] > ends[1]:
        raise ConfigError(f"frames = {value!r}{where} is out of range: allowed START <= END")
    return tuple(ends)


def _check_pin_frames(value, where):
    if isinstance(value, str):
        return _parse_pin_frames(value, where)
    # Frame numbers, or [first, last] ranges (as to_dict writes them).
    ranges = (
        [tuple(v) if isinstance(v, (list, tuple)) else (v, v) for v in value]
        if isinstance(value, (list, tuple))
        else None
    )
    if ranges is None or any(
        len(r) != 2 or any(isinstance(v, bool) or not isinstance(v, int) for v in r) for r in ranges
    ):
        raise ConfigError(f'pin_frames = {value!r}{where} must be a list of frame numbers or a string like "1,5,10-20"')
    if any(first < 0 or last < first for first, last in ranges):
        raise ConfigError(
            f"pin_frames = {value!r}{where} is out of range: allowed frame numbers >= 0 (ranges first <= last)"
        )
    return _merged(ranges)


def _check_together(values, origin=None):
    """Checks across parameters (window > overlap, subspace_min <= subspace_max)."""

    def name(key):
        return f"{key} = {values[key]!r}" + (f" (from {origin[key]})" if origin else "")

    if values["overlap"] >= values["window"]:
        raise ConfigError(f"{name('overlap')} is out of range for {name('window')}: allowed 0 <= overlap < window")
    if values["subspace_min"] > values["subspace_max"]:
        raise ConfigError(
            f"{name('subspace_min')} is out of range for {name('subspace_max')}: allowed subspace_min <= subspace_max"
        )
