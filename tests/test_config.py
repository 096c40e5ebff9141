"""CleanConfig: precedence, TOML loading, validation messages, option parsers, sample configs."""

import json
from pathlib import Path

import pytest

from mocapclean.config import CleanConfig, load_config, parse_frames, parse_pin_frames, resolve_config
from mocapclean.errors import ConfigError, InputError

#: knobs that share one comment: (name above + name)
_GROUPS = {"windowoverlap", "subspace_minsubspace_max", "subspace_maxsubspace_variance", "solver_tolsolver_max_iter"}

SAMPLES = Path(__file__).resolve().parents[1] / "sample_configs"


def _write(tmp_path, text):
    path = tmp_path / "shot.toml"
    path.write_text(text)
    return path


def test_defaults_are_valid_and_round_trip_through_the_dict():
    config = CleanConfig()
    data = config.to_dict()
    assert json.loads(json.dumps(data)) == data
    assert resolve_config(CleanConfig(), data, {}) == config
    assert config.qa_thresholds() == {"max_displacement": 0.05, "max_unconverged": 0, "max_jitter_ratio": 1.0}


def test_command_line_overrides_file_which_overrides_defaults(tmp_path):
    path = _write(tmp_path, "steps = 50\ntau = 1\nrestore = 0.2\n")
    config = resolve_config(CleanConfig(), load_config(path), {"tau": 0.5, "restore": None}, config_path=path)
    assert (config.steps, config.tau, config.restore) == (50, 0.5, 0.2)
    assert isinstance(config.tau, float)
    assert config.window == CleanConfig().window


def test_defaults_may_be_a_partial_mapping():
    assert resolve_config({"steps": 3}, {}, {}).steps == 3


def test_unknown_key_in_a_file_names_the_file_and_suggests_the_closest_key(tmp_path):
    path = _write(tmp_path, "tua = 0.5\n")
    with pytest.raises(ConfigError, match=r"shot\.toml.*unknown key 'tua'; did you mean 'tau'\?"):
        load_config(path)
    with pytest.raises(ConfigError, match=r"config file 'x\.toml': unknown key 'tua'; did you mean 'tau'"):
        resolve_config(CleanConfig(), {"tua": 0.5}, {}, config_path="x.toml")


def test_unknown_key_without_a_close_match_lists_the_valid_keys():
    with pytest.raises(ConfigError, match=r"command line: unknown key 'zzzzzz'; valid keys: steps, tau"):
        resolve_config(CleanConfig(), {}, {"zzzzzz": 1})


def test_tables_are_unknown_keys(tmp_path):
    with pytest.raises(ConfigError, match="unknown key 'flow'"):
        load_config(_write(tmp_path, "[flow]\nsteps = 3\n"))


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="missing.toml.*cannot be read"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="shot.toml.*not valid TOML"):
        load_config(_write(tmp_path, "steps = = 3\n"))


def test_config_errors_are_input_errors():
    assert issubclass(ConfigError, InputError)


@pytest.mark.parametrize(
    "key,value,allowed",
    [
        ("steps", -1, "0 <= steps <= 10000"),
        ("tau", 0, "0 < tau <= 1"),
        ("tau", 1.5, "0 < tau <= 1"),
        ("fused_steps", 0, "1 <= fused_steps <= 16"),
        ("fused_steps", 17, "1 <= fused_steps <= 16"),
        ("cubature_elements", 0, "cubature_elements >= 1"),
        ("restore", -0.1, "0 <= restore <= 1"),
        ("restore", 1.1, "0 <= restore <= 1"),
        ("pin_restore", 2.0, "0 <= pin_restore <= 1"),
        ("rigid_strength", -1.0, "0 <= rigid_strength <= 1000"),
        ("window", 3, "window >= 4"),
        ("overlap", -1, "overlap >= 0"),
        ("jobs", 0, "jobs >= 1"),
        ("ghost_vertices", 3, "ghost_vertices >= 4"),
        ("subspace_min", 0, "subspace_min >= 1"),
        ("subspace_max", 0, "subspace_max >= 1"),
        ("subspace_variance", 0.0, "0 < subspace_variance <= 1"),
        ("subspace_variance", 1.01, "0 < subspace_variance <= 1"),
        ("solver_tol", 0.0, "solver_tol > 0"),
        ("solver_max_iter", 0, "1 <= solver_max_iter <= 10000"),
        ("qa_max_displacement", 0.0, "qa_max_displacement > 0"),
        ("qa_max_unconverged", -1, "qa_max_unconverged >= 0"),
        ("qa_max_jitter_ratio", 0.0, "qa_max_jitter_ratio > 0"),
    ],
)
def test_out_of_range_values_name_key_value_source_and_range(key, value, allowed):
    with pytest.raises(ConfigError) as info:
        resolve_config(CleanConfig(), {key: value}, {}, config_path="shot.toml")
    message = str(info.value)
    assert f"{key} = {value!r} (from config file 'shot.toml') is out of range: allowed {allowed}" in message


@pytest.mark.parametrize(
    "key,value,expected",
    [
        ("steps", 2.5, "must be an integer"),
        ("steps", True, "must be an integer"),
        ("fused_steps", 1.5, "must be an integer"),
        ("tau", "fast", "must be a finite number"),
        ("tau", float("nan"), "must be a finite number"),
        ("restore", float("inf"), "must be a finite number"),
        ("sublayer_source", "yes", "must be true or false"),
        ("averaging", "mean", "choose one of asymmetric, symmetric"),
        ("weights", "equal", "choose one of uniform, length"),
        ("rigid", "remove", "choose one of keep, smooth"),
        ("reduced_energy", "exact", "choose one of cubature, ghost"),
        ("frames", [1, 2, 3], 'must be "START:END" or \\[START, END\\]'),
        ("frames", [1, "b"], "must be finite numbers"),
        ("pin_frames", [1, 2.5], "must be a list of frame numbers"),
        ("pin_frames", 7, "must be a list of frame numbers"),
        ("pin_frames", [3, -1], "allowed frame numbers >= 0"),
    ],
)
def test_wrong_types_and_choices_are_rejected(key, value, expected):
    with pytest.raises(ConfigError, match=expected) as info:
        resolve_config(CleanConfig(), {}, {key: value})
    assert key in str(info.value) and "command line" in str(info.value)


def test_overlap_must_be_below_window_naming_both_sources(tmp_path):
    with pytest.raises(
        ConfigError, match=r"overlap = 64 \(from defaults\) is out of range for window = 50 \(from command line\)"
    ):
        resolve_config(CleanConfig(), {}, {"window": 50})


def test_subspace_bounds_must_be_ordered():
    with pytest.raises(
        ConfigError, match="subspace_min = 40 .* subspace_max = 30 .*allowed subspace_min <= subspace_max"
    ):
        resolve_config(CleanConfig(), {"subspace_min": 40}, {})


def test_direct_construction_validates_and_normalises():
    with pytest.raises(ConfigError, match="tau = 0 is out of range"):
        CleanConfig(tau=0)
    with pytest.raises(ConfigError, match="allowed 0 <= overlap < window"):
        CleanConfig(window=10, overlap=10)
    config = CleanConfig(pin_frames=[5, 1, 5], frames=[1, 10])
    assert config.pin_frames == ((1, 1), (5, 5)) and config.frames == (1.0, 10.0)
    with pytest.raises(AttributeError):
        config.tau = 0.5


@pytest.mark.parametrize(
    "text,expected",
    [
        ("1001:1100", (1001.0, 1100.0)),
        ("1001:", (1001.0, None)),
        (":1100", (None, 1100.0)),
        ("12.5:40", (12.5, 40.0)),
        ("-5:5", (-5.0, 5.0)),
    ],
)
def test_parse_frames(text, expected):
    assert parse_frames(text) == expected


@pytest.mark.parametrize(
    "text,expected",
    [
        ("1001", "expected START:END"),
        ("1:2:3", "expected START:END"),
        ("a:10", "must be numbers"),
        ("10:1", "START <= END"),
    ],
)
def test_parse_frames_rejects(text, expected):
    with pytest.raises(ConfigError, match=expected):
        parse_frames(text)


def test_frames_option_string_from_the_command_line():
    assert resolve_config(CleanConfig(), {}, {"frames": "10:20"}).frames == (10.0, 20.0)
    with pytest.raises(ConfigError, match=r"frames '10-20' \(from command line\): expected START:END"):
        resolve_config(CleanConfig(), {}, {"frames": "10-20"})


@pytest.mark.parametrize(
    "text,expected",
    [
        ("1,5,10-12", ((1, 1), (5, 5), (10, 12))),
        (" 7 , 3-3 ,7", ((3, 3), (7, 7))),
        ("", ()),
        ("4 - 6", ((4, 6),)),
        ("1-3,4,2-2,9-10000000", ((1, 4), (9, 10000000))),
    ],
)
def test_parse_pin_frames(text, expected):
    assert parse_pin_frames(text) == expected


@pytest.mark.parametrize(
    "text,expected",
    [
        ("1,,2", "'' is not a frame number"),
        ("1,a", "'a' is not a frame number"),
        ("-3", "'-3' is not a frame number"),
        ("9-2", "range '9-2' ends before it starts"),
    ],
)
def test_parse_pin_frames_rejects(text, expected):
    with pytest.raises(ConfigError, match=expected):
        parse_pin_frames(text)


def test_pin_frames_from_a_file_string_names_the_file(tmp_path):
    path = _write(tmp_path, 'pin_frames = "1,x"\n')
    with pytest.raises(ConfigError, match=r"pin_frames '1,x' \(from config file '.*shot\.toml'\)"):
        resolve_config(CleanConfig(), load_config(path), {}, config_path=path)
    assert resolve_config(CleanConfig(), {"pin_frames": "2-4"}, {}).pin_frames == ((2, 4),)


@pytest.mark.parametrize("name", ["mocap_denoise", "transition_smoothing", "strong_fairing"])
def test_sample_configs_load_resolve_and_set_every_knob(name):
    path = SAMPLES / f"{name}.toml"
    data = load_config(path)
    config = resolve_config(CleanConfig(), data, {}, config_path=path)
    assert set(data) == set(CleanConfig().to_dict()) - {"frames", "sublayer_source"}
    # It says when to use it, and every knob has a comment right above it (or shares one with
    # the knob above it, as window/overlap do).
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    assert "Use it" in "\n".join(lines[:6])
    for above, line in zip(lines, lines[1:]):
        if not line.startswith("#"):
            assert above.startswith("#") or above.split("=")[0].strip() + line.split("=")[0].strip() in _GROUPS, line
    assert config.to_dict()["steps"] == data["steps"]


def test_sample_configs_differ_as_intended():
    def load(name):
        return resolve_config(CleanConfig(), load_config(SAMPLES / f"{name}.toml"), {})

    denoise, transition, fairing = load("mocap_denoise"), load("transition_smoothing"), load("strong_fairing")
    assert denoise.restore == "auto" and denoise.rigid == "smooth" and denoise.denoise == "auto"
    assert transition.restore == 0 and transition.rigid == "keep" and transition.denoise == "off"
    assert fairing.restore == 0 and fairing.steps > transition.steps > denoise.steps
    # Steps above 1/2 do not damp frame-to-frame oscillation (see test_flow).
    assert max(denoise.tau, transition.tau, fairing.tau) <= 0.5
