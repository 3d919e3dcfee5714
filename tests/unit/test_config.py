"""Config: one frozen, validated object; errors name the key, the value and the file."""

import dataclasses
import re

import pytest

from groundstation.config import load_config, parse_override
from groundstation.core.errors import ConfigError
from groundstation.core.types import FailMode


def test_the_default_config_loads_into_frozen_objects():
    cfg = load_config()
    assert cfg.controller.lambda_ == 1.5 and cfg.scheduler.rate_hz == 20.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.controller.k1 = 3.0


def test_an_unknown_key_names_itself_the_valid_keys_and_the_file(tmp_path):
    f = tmp_path / "lab.yaml"
    f.write_text("version: 1\ncontroller:\n  k3: 2.0\n")
    with pytest.raises(ConfigError) as e:
        load_config(file=f)
    msg = str(e.value)
    assert "controller.k3" in msg and str(f) in msg and "k1" in msg and "lambda" in msg


@pytest.mark.parametrize(
    "override,needle",
    [
        ("controller.k2=0", "controller.k2: 0 must be > 0"),
        ("controller.k1=fast", "controller.k1: 'fast' must be a number"),
        ("scheduler.rate_hz=.nan", "must be finite"),
        ("failure.mode=explode", "failure.mode: 'explode' is not one of"),
        ("mock.faults.loss=1.5", "mock.faults.loss: 1.5 must be between 0 and 1"),
        ("uavs.cf1.initial_pos_m=[0, 0]", "must have 3 elements"),
        ("uavs.cf2.initial_pos_m=[-0.6, -0.85, 0]", "starting positions must be >= safety.collision_distance_m"),
        ("uav_types.cf21.battery_critical_v=3.9", "must be below battery_warn_v"),
        ("version=2", "version"),
    ],
)
def test_a_bad_value_is_refused_with_its_key_and_value(override, needle):
    with pytest.raises(ConfigError, match=None) as e:
        load_config(overrides=[override])
    assert needle in str(e.value)


def test_set_values_are_parsed_as_yaml():
    assert parse_override("a.b=[1, 2]") == (["a", "b"], [1, 2])
    assert parse_override("x=true") == (["x"], True)
    with pytest.raises(ConfigError):
        parse_override("novalue")


def test_layers_apply_in_order_and_a_scenario_replaces_the_fleet_whole():
    cfg = load_config("matlab-s1", overrides=["controller.k1=2.0", "failure.mode=motors"])
    assert cfg.uav_names == ("cf1", "cf2", "cf3")
    assert cfg.controller.k1 == 2.0 and cfg.failure.mode is FailMode.MOTORS
    assert cfg.sim.model == "ideal"


def test_uavs_n_keeps_the_first_n_and_generates_the_rest_apart():
    cfg = load_config(uavs=2)
    assert cfg.uav_names == ("cf1", "cf2")
    big = load_config(uavs=12)
    assert len(big.uavs) == 12
    pos = [u.initial_pos_m for u in big.uavs.values()]
    import math

    assert min(math.dist(p, q) for i, p in enumerate(pos) for q in pos[i + 1 :]) >= 0.3


def test_uav_defaults_apply_before_each_uav_own_keys(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(
        "version: 1\nuav_defaults: {initial_yaw_deg: 90.0}\n"
        "uavs:\n  a: {initial_pos_m: [0, 0, 0]}\n  b: {initial_pos_m: [1, 0, 0], initial_yaw_deg: 10.0}\n"
    )
    cfg = load_config(file=f)
    assert cfg.uavs["a"].initial_yaw_deg == 90.0 and cfg.uavs["b"].initial_yaw_deg == 10.0


def test_yaml_tags_cannot_execute_code(tmp_path):
    f = tmp_path / "evil.yaml"
    f.write_text("version: 1\nname: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(file=f)


def test_an_error_names_the_layer_that_set_the_bad_key(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("version: 1\ncontroller: {k2: -3}\n")
    with pytest.raises(ConfigError) as e:
        load_config("lab-s2", file=f)
    assert str(e.value).startswith(f"{f}: controller.k2: -3")
    with pytest.raises(ConfigError) as e:
        load_config("lab-s2", overrides=["scheduler.rate_hz=0"])
    assert str(e.value).startswith("--set scheduler.rate_hz=0: scheduler.rate_hz: 0")


def test_the_lab_example_config_flies_radio_uris_over_rosbridge():
    from groundstation.config import config_dir

    cfg = load_config(file=config_dir() / "lab-example.yaml")
    assert all(u.uri.startswith("radio://0/80/2M/") for u in cfg.uavs.values())
    assert cfg.target.source.startswith("ws://")


@pytest.mark.parametrize("uavs, want", [(None, 1.0), (25, 1.0), (50, 2.0), (100, 4.0)])
def test_controller_a_auto_is_the_papers_value_for_small_teams_and_grows_with_large_swarms(uavs, want):
    cfg = load_config(uavs=uavs)
    assert cfg.controller.a == want and isinstance(cfg.controller.a, float)


def test_controller_a_given_as_a_number_is_kept_and_a_bad_one_is_named():
    assert load_config(overrides=["controller.a=2"], uavs=100).controller.a == 2.0
    with pytest.raises(ConfigError, match=r"controller\.a: 'big' must be a number > 0 or auto"):
        load_config(overrides=["controller.a=big"])


@pytest.mark.parametrize("key", ["controller.a", "controller.neighbour_radius_m"])
@pytest.mark.parametrize("raw", ["null", ".inf", ".nan", "true", "[1]"])
def test_number_or_auto_keys_refuse_null_and_non_finite_values_by_name(key, raw):
    # null used to slip past the check (it is "off" for Optional keys, but these are not Optional)
    # and crashed later with a TypeError; found by the any-value-at-any-key property test
    with pytest.raises(ConfigError, match=rf"{re.escape(key)}: .* must be a number .* or auto"):
        load_config(overrides=[f"{key}={raw}"])


@pytest.mark.parametrize(
    "text",
    [
        "version: 1\nname: x\ncontroller: {k1: 1.5, lambda: .inf, a: auto}\nuavs:\n  cf1: {initial_pos_m: [0, 0, 1e-3]}\n",
        "version: 1\n\nuavs:\n  cf1: {}\n  cf1: {}\n",  # a duplicate key, on line 5
        "version: 1\ncontroller: {<<: {k1: 2.0}, k1: 3.0}\nyes_no: [yes, no, on, off, ~, 0o17, 0x1f, 1_000]\n",
        "version: 1\nname: [unclosed\n",  # a syntax error
        "version: 1\n\tname: tab\n",
        "version: 1\nname: !!python/object/apply:os.system ['echo pwned']\n",
        "!\n",  # libyaml: an empty string, PyYAML: null (the empty document, which loads the defaults)
        "- a list\n",
    ],
)
def test_libyaml_reads_every_file_as_pyyaml_does_and_says_the_same_errors(tmp_path, monkeypatch, text):
    from groundstation.config import loading

    f = tmp_path / "c.yaml"
    f.write_text(text)

    def read():
        try:
            return loading.read_yaml(f)
        except ConfigError as e:
            return f"error: {e}"

    fast = read()
    monkeypatch.setattr(loading, "_FastUniqueKeyLoader", None)
    assert repr(fast) == repr(read())
