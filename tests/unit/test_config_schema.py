"""The config package's parts: its sections are plain frozen dataclasses checked by their annotations
(groundstation/config/rules.py), a refusal said in our one line (and the first one in the schema's
order), the ring radius (Newton on its cubic, checked against brentq and the older bisection)."""

import dataclasses
import math

import pytest

from groundstation.config import ControllerConfig, build_config, load_config, ring_radius_m
from groundstation.core.errors import ConfigError


def _bisection_ring_radius_m(n, k1, k2, a):
    """The hand-written bisection ring_radius_m used before brentq (the reference values)."""
    chords = [2 * math.sin(math.pi * j / n) for j in range(1, n)]

    def f(r):
        return k1 * r * r - 0.5 * k2 * sum((a / (c * r) ** 2 - 1) * c * r for c in chords)

    lo, hi = 1e-9, 1.0
    while f(hi) < 0:
        hi *= 2
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("k1, k2, a", [(1.0, 1.0, 1.0), (2.0, 0.5, 4.0), (0.3, 3.0, 0.25)])
def test_the_ring_radius_matches_the_old_bisection_for_3_to_100_uavs(k1, k2, a):
    for n in range(3, 101):
        assert abs(ring_radius_m(n, k1, k2, a) - _bisection_ring_radius_m(n, k1, k2, a)) < 1e-9, n
    assert ring_radius_m(1, k1, k2, a) == 0.0


@pytest.mark.parametrize("k1, k2, a", [(1.0, 1.0, 1.0), (2.0, 0.5, 4.0), (0.3, 3.0, 0.25), (0.01, 100.0, 1e-6)])
def test_the_ring_radius_without_scipy_is_brentqs_root_within_its_tolerance(k1, k2, a):
    brentq = pytest.importorskip("scipy.optimize").brentq  # what ring_radius_m used until it dropped scipy

    for n in [*range(2, 120), 500, 2000]:
        chords = [2 * math.sin(math.pi * j / n) for j in range(1, n)]
        inv, tot = sum(1 / c for c in chords), sum(chords)
        ref = brentq(lambda r: k1 * r * r - 0.5 * k2 * (a * inv / r - r * tot), 1e-9, 1e3, xtol=1e-13)
        assert abs(ring_radius_m(n, k1, k2, a) - ref) <= 1e-13 + 4 * 2.2e-16 * ref, n


def test_config_objects_are_still_dataclasses_and_replace_validates_again():
    cfg = load_config()
    assert dataclasses.asdict(cfg.bench)["min_echo_ratio"] == cfg.bench.min_echo_ratio
    assert "lambda_" in [f.name for f in dataclasses.fields(ControllerConfig)]
    faster = dataclasses.replace(cfg, scheduler=dataclasses.replace(cfg.scheduler, rate_hz=50))
    assert faster.scheduler.rate_hz == 50.0 and isinstance(faster.scheduler.rate_hz, float)
    with pytest.raises(ValueError):  # as pydantic's ValidationError was
        dataclasses.replace(cfg.scheduler, rate_hz=-1.0)
    with pytest.raises(TypeError):
        cfg.uavs["cf9"] = cfg.uavs["cf1"]  # the fleet is read-only too


def test_to_dict_builds_the_same_config_again():
    cfg = load_config("lab-s2", overrides=["controller.a=2"])
    again = build_config(cfg.to_dict())
    assert dataclasses.replace(again, sources=cfg.sources) == cfg
    assert cfg.to_dict()["controller"]["lambda"] == cfg.controller.lambda_


@pytest.mark.parametrize("key", ["sources", "lambda_"])
def test_a_python_field_name_is_not_a_yaml_key(tmp_path, key):
    f = tmp_path / "u.yaml"
    section = "controller" if key == "lambda_" else None
    f.write_text(f"version: 1\n{section}:\n  {key}: 1.0\n" if section else f"version: 1\n{key}: [a]\n")
    with pytest.raises(ConfigError) as e:
        load_config(file=f)
    where = f"{section}.{key}" if section else key
    assert str(e.value).startswith(f"{f}: unknown key {where} (valid keys here: ")
    assert "sources" not in str(e.value).split("valid keys here")[1]


@pytest.mark.parametrize(
    "override, message",
    [
        ("bench.min_echo_ratio=-0.1", "bench.min_echo_ratio: -0.1 must be between 0 and 1"),
        ("preflight.min_protocol_version=-1", "preflight.min_protocol_version: -1 must be >= 0"),
        ("sim.seed=1.0", "sim.seed: 1.0 must be an integer"),
        ("controller.planar=1", "controller.planar: 1 must be true or false"),
        ("target.topic=3", "target.topic: 3 must be a string"),
        ("controller.feedback=3", "controller.feedback: 3 must be a string"),
        ("controller.feedback=own", "controller.feedback: 'own' is not one of ['reference', 'measured']"),
        ("target.odom_origin_in_world=[1, 2]", "must have 3 elements [x_m, y_m, yaw_deg]"),
        ("uavs.cf1.initial_pos_m=[0, x, 0, 0]", "uavs.cf1.initial_pos_m[1]: 'x' must be a number"),
        ("uavs.cf1.initial_pos_m=!!set {1, 2, 3}", "must be a list"),
        ("failure.at_s=-1", "failure.at_s: -1 must be >= 0"),
        ("target.start_yaw_deg=null", "target.start_yaw_deg: None must be a number"),
        ("controller={k1: 0, zz: 1}", "unknown key controller.zz (valid keys here: a, altitude_m, deviation_alarm_m"),
        ("controller={k1: 0, k2: 0}", "controller.k1: 0 must be > 0"),
        ("mock.uavs={cf1: {faults: {latency_ms: -3, zz: 1}}}", "mock.uavs.cf1.faults.latency_ms: -3 must be >= 0"),
        ("mock.uavs={cf1: {faults: {zz: 1, latency_ms: -3}}}", "unknown key mock.uavs.cf1.faults.zz (valid keys"),
        ("mock.events=[{t_s: 1, uav: null, fault: loss, value: 2}]", "mock.events[0].value: 2 must be between 0 and 1"),
        (
            "uav_types={1: {battery_warn_v: 3.6, battery_critical_v: 3.3}}",
            "uav_types: 1 is not a valid key: must be a string",
        ),
        ("controller={b: 2, 1: 3}", "controller.1: 1 is not valid (Keys should be strings)"),
        ("controller.k1=1" + "0" * 400, "0 must be a number"),  # an int too large for a float
        ("safety.fence.min_m=[0, 0, 0, x]", "safety.fence.min_m[3]: 'x' must be a number"),  # elements first
        ("controller.a=[1, 2]", "controller.a: [1, 2] must be a number > 0 or auto"),
        ("controller.setpoint=!!binary cG9zaXRpb24=", "b'position' is not one of ['position', 'full_state']"),
        ("target.start_pos_m=[.inf, 2]", "target.start_pos_m[0]: inf must be finite"),
    ],
)
def test_refusals_are_said_in_one_line_naming_key_value_and_the_first_bad_one(override, message):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    text = str(e.value)
    assert text.startswith(f"--set {override}: ") and message in text and "\n" not in text


def test_null_is_taken_where_the_key_is_optional():
    cfg = load_config(overrides=["target.odom_origin_in_world=null", "failure.at_s=null", "target.source=null"])
    assert cfg.target.odom_origin_in_world is None and cfg.failure.at_s is None


def test_code_builds_sections_from_field_names_and_keeps_mappings_read_only():
    cfg = load_config()
    again = dataclasses.replace(cfg, controller=dataclasses.asdict(cfg.controller), uavs=dict(cfg.uavs))
    assert again == cfg and type(again.uavs).__name__ == "mappingproxy"
    with pytest.raises(ValueError, match="seed: True must be an integer"):
        dataclasses.replace(cfg.sim, seed=True)
