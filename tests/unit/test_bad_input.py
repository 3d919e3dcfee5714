"""Bad input (issue 8 §3), pure and fast: config YAML, CLI arguments, rosbridge odometry JSON and
MCAP files. Every case must end in our own clear error (ConfigError, MessageError, RecordingError,
exit 2 with one line) or a result, never another exception or a hang. The socket-level cases (CRTP
packets, rosbridge frames, unreachable URIs) are in tests/integration/test_bad_input_sockets.py."""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from groundstation.apps.cli import build_parser, main
from groundstation.config import Config, config_dir, load_config, read_yaml, ring_radius_m
from groundstation.core.controller import ControlParams, control
from groundstation.core.errors import ConfigError, RecordingError
from groundstation.record.reader import read_log
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.trace import TickRecord
from groundstation.record.writer import open_recorder
from gs_drivers.rosbridge.ros_json import MessageError, OdomSample, odom_sample_from_ros, odom_to_ros

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _leaves(d, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict) and v:
            yield from _leaves(v, prefix + (k,))
        else:
            yield prefix + (k,)


DEFAULT = read_yaml(config_dir() / "default.yaml")
LEAVES = sorted(p for p in _leaves(DEFAULT) if p[0] not in ("version",))
SECTIONS = sorted(
    k for k, v in DEFAULT.items() if isinstance(v, dict) and k not in ("uavs", "uav_types", "uav_defaults")
)


def _nest(path, value):
    out = value
    for k in reversed(path):
        out = {k: out}
    return out


def load_text(text: str) -> Config:
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "user.yaml"
        f.write_text(text)
        return load_config(file=f)


def load_doc(doc) -> Config:
    return load_text(yaml.safe_dump(doc))


# --- config YAML ----------------------------------------------------------------------------------


@FAST
@given(section=st.sampled_from(SECTIONS), key=st.from_regex(r"[a-z][a-z_]{0,12}", fullmatch=True))
def test_an_unknown_key_in_any_section_is_refused_naming_the_key(section, key):
    if key in DEFAULT[section]:
        return
    with pytest.raises(ConfigError) as e:
        load_doc({"version": 1, section: {key: 1}})
    assert f"{section}.{key}" in str(e.value) and "user.yaml" in str(e.value)


WRONG = st.one_of(
    st.text(max_size=8),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
    st.booleans(),
    st.none(),
    st.floats(allow_nan=True),
    st.integers(min_value=-(10**30), max_value=10**30),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(LEAVES), value=WRONG)
@example(path=("controller", "a"), value=None)  # CI found it: null slipped past a number-or-auto check
def test_any_value_of_any_type_at_any_key_loads_or_is_refused_with_a_config_error(path, value):
    try:
        cfg = load_doc({"version": 1, **_nest(path, value)})
    except ConfigError as exc:
        assert str(exc).count("\n") == 0 or "Traceback" not in str(exc)
    else:
        assert isinstance(cfg, Config)


@FAST
@given(
    key=st.sampled_from(["k1", "k2", "lambda", "a", "mass", "altitude_m", "position_gain_1_s"]),
    value=st.one_of(st.floats(max_value=0.0, allow_nan=False), st.just(float("nan")), st.just(float("-inf"))),
)
def test_a_negative_zero_or_nan_gain_is_refused_with_its_key_and_value(key, value):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[f"controller.{key}={json.dumps(value) if math.isfinite(value) else '.nan'}"])
    assert f"controller.{key}" in str(e.value)


@FAST
@given(name=st.from_regex(r"cf[0-9]{1,2}", fullmatch=True), section=st.sampled_from(["uavs", "controller"]))
def test_a_key_written_twice_is_refused_naming_the_key_and_the_file(name, section):
    if section == "uavs":
        text = f"version: 1\nuavs:\n  {name}: {{initial_pos_m: [0, 0, 0]}}\n  {name}: {{initial_pos_m: [1, 0, 0]}}\n"
        key = name
    else:
        text = "version: 1\ncontroller:\n  k1: 1.0\n  k1: 2.0\n"
        key = "k1"
    with pytest.raises(ConfigError) as e:
        load_text(text)
    assert f"duplicate key {key!r}" in str(e.value) and "user.yaml" in str(e.value)


def test_a_yaml_merge_key_may_still_be_overridden_explicitly():
    cfg = load_text("version: 1\ncontroller: {<<: {k1: 2.0}, k1: 3.0}\n")
    assert cfg.controller.k1 == 3.0


def _loads_only_if_empty_else_refused_by_name(data: bytes) -> None:
    """A config file of random content: an empty YAML document (nothing, blanks, a comment) loads
    the defaults; anything else is a ConfigError naming the file and, for a mapping, its bad key."""
    try:
        doc = yaml.safe_load(data.decode())
    except (UnicodeDecodeError, yaml.YAMLError):
        doc = data  # unreadable: refused as such
    if isinstance(doc, dict):
        assume(not set(doc) <= set(DEFAULT))  # a real config, not random input
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "user.yaml"
        f.write_bytes(data)
        if doc is None:
            assert load_config(file=f).to_dict() == load_config().to_dict()
            return
        with pytest.raises(ConfigError) as e:
            load_config(file=f)
    assert "user.yaml" in str(e.value), e.value
    if isinstance(doc, dict):
        message = str(e.value).replace(str(f), "")  # the key, not a digit of the temporary folder
        assert any(str(k) in message for k in doc), e.value


@FAST
@given(st.text(max_size=200))
@example("")
@example("# only a comment\n")
@example("{a: 1, b: 2}")
@example("{7: 1, 8: 2}")
@example("- 1\n- 2\n")
@example("version: 1\nversion: 1\n")
def test_random_text_as_a_config_file_loads_or_is_refused_with_a_config_error(text):
    _loads_only_if_empty_else_refused_by_name(text.encode())


@FAST
@given(st.binary(max_size=100))
@example(b"\xff\xfe")
@example(b"\x00: 1")
@example(b"!")  # libyaml reads it as an empty string, PyYAML as null (the empty document)
def test_random_bytes_as_a_config_file_are_refused_with_a_config_error(data):
    _loads_only_if_empty_else_refused_by_name(data)


def test_unknown_keys_of_mixed_types_are_refused_naming_one_of_them():
    # Regression: the hand-written schema sorted the unknown keys, and a string and a number
    # (`zz`, `7`) raised TypeError instead of a ConfigError.
    with pytest.raises(ConfigError) as e:
        load_text("version: 1\nzz: 1\n7: 2\n")
    assert "user.yaml: 7: 7 is not valid" in str(e.value) or "unknown key zz" in str(e.value)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 8])
def test_the_ring_radius_is_the_papers_equilibrium_spacing(n):
    # The paper's law itself (core.controller.control, k1 = k2 = a = 1, every pair) is at rest on a
    # regular ring of that radius, and only there: 1 % wider pulls every UAV in, 1 % narrower pushes out.
    def radial_u_m_s2(r):
        ang = 2 * np.pi * np.arange(n) / n
        pos = np.stack([r * np.cos(ang), r * np.sin(ang), np.full(n, 0.5)], axis=1)
        zero = np.zeros(3)
        u = control(pos, np.zeros_like(pos), np.ones(n, bool), zero, zero, zero, ControlParams(1.0, 1.0, 1.5, 1.0))
        return np.sum(u.u_m_s2[:, :2] * pos[:, :2], axis=1) / r

    r = ring_radius_m(n, 1.0, 1.0, 1.0)
    assert np.allclose(radial_u_m_s2(r), 0.0, atol=1e-9)
    assert np.all(radial_u_m_s2(1.01 * r) < 0) and np.all(radial_u_m_s2(0.99 * r) > 0)


@FAST
@given(width=st.floats(0.3, 3.0), n=st.integers(2, 8))
def test_a_fence_narrower_than_the_formation_ring_is_refused(width, n):
    over = [
        "safety.fence.auto_grow=false",
        f"safety.fence.min_m=[-{width / 2}, -{width / 2}, 0.2]",
        f"safety.fence.max_m=[{width / 2}, {width / 2}, 1.5]",
    ]
    try:
        cfg = load_config(uavs=n, overrides=over)
    except ConfigError as exc:
        if "starting positions" in str(exc) or "initial_pos_m" in str(exc):
            return
        assert "smaller than the formation" in str(exc) and "safety.fence" in str(exc)
        assert 2 * ring_radius_m(n, 1.0, 1.0, 1.0) >= width - 1e-9
    else:
        assert 2 * ring_radius_m(len(cfg.uavs), 1.0, 1.0, 1.0) < width


def test_a_yaml_python_tag_in_a_set_override_cannot_run_code():
    # The file case is tests/unit/test_config.py; `--set` values are YAML too.
    with pytest.raises(ConfigError):
        load_config(overrides=["controller.k1=!!python/object/apply:os.system ['echo pwned']"])


@pytest.mark.parametrize(
    "tag",
    [
        "!!python/object/apply:os.system ['true']",
        "!!python/name:os.system",
        "!!python/object/new:subprocess.Popen [['true']]",
    ],
)
def test_no_python_tag_is_constructed_in_a_config_file(tag):
    with pytest.raises(ConfigError):
        load_text(f"version: 1\ncontroller:\n  k1: {tag}\n")


# --- CLI arguments --------------------------------------------------------------------------------

WORDS = [
    "sim",
    "fly",
    "mock",
    "bench",
    "replay",
    "--uavs",
    "--duration",
    "--fail-at",
    "--fail-mode",
    "--set",
    "--scenario",
    "--config",
    "--out",
    "--viz",
    "--seed",
    "-v",
    "--rerun",
    "--web",
    "--no-filter",
    "--",
    "-",
    "x=1",
    "controller.k1=-1",
    "nope",
    "-1",
    "1e9",
    "nan",
    "lab-s2",
    "motors",
    "=",
    "--help-me",
]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.sampled_from(WORDS), st.text(max_size=10)), max_size=6))
def test_random_arguments_either_parse_or_exit_2_with_one_line(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            build_parser().parse_args(argv)
        except SystemExit as exc:
            assert exc.code in (0, 2)
            if exc.code == 2:
                lines = err.getvalue().strip().splitlines()
                assert len(lines) == 1 and lines[0].startswith("gs: error:"), err.getvalue()


SIM_BAD = st.one_of(
    st.tuples(st.just("--uavs"), st.integers(-3, 0).map(str)),
    st.tuples(st.just("--duration"), st.sampled_from(["-1", "nan", "inf", "-inf", "1e400"])),
    st.tuples(st.just("--fail-at"), st.sampled_from(["-5", "nan"])),
    st.tuples(st.just("--fail-uav"), st.text(min_size=1, max_size=6).filter(lambda s: not s.startswith("-"))),
    st.tuples(st.just("--scenario"), st.from_regex(r"[a-z./-]{1,12}", fullmatch=True)),
    st.tuples(st.just("--config"), st.sampled_from(["/nonexistent.yaml", "/", "/dev/null/x"])),
    st.tuples(st.just("--set"), st.text(max_size=20).filter(lambda s: not s.startswith("-"))),
)


_SIM_FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


# Most values are refused (0.1-0.2 s each); an accepted one is a whole short `gs sim` with its log
# and figures. The default run tries 40 values, `-m slow` 300.
@settings(max_examples=40, **_SIM_FUZZ)
@given(bad=SIM_BAD)
def test_bad_values_on_gs_sim_end_in_one_error_line_and_exit_2_never_a_traceback(bad, tmp_path):
    _gs_sim_with(bad, tmp_path)


@pytest.mark.slow
@settings(max_examples=300, **_SIM_FUZZ)
@given(bad=SIM_BAD)
def test_many_bad_values_on_gs_sim_end_in_one_error_line_and_exit_2_never_a_traceback(bad, tmp_path):
    _gs_sim_with(bad, tmp_path)


def _gs_sim_with(bad, tmp_path) -> None:
    err = io.StringIO()
    argv = ["sim", "--quiet", "--duration", "0.5", "--out", str(tmp_path / "o"), *bad]
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    text = err.getvalue()
    assert "Traceback" not in text
    assert code in (0, 1, 2)
    if code == 2:
        errors = [ln for ln in text.splitlines() if ln.startswith("gs: error:")]
        assert len(errors) == 1, text


@pytest.mark.parametrize("argv", [["replay", "/nonexistent/log.mcap"], ["replay", "/"], ["replay", "/dev/null"]])
def test_gs_replay_of_a_missing_or_non_mcap_file_exits_2_with_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gs: error:")


# --- rosbridge odometry JSON ----------------------------------------------------------------------

JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.floats()
    | st.integers(min_value=-(10**400), max_value=10**400)
    | st.text(max_size=5),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
    max_leaves=20,
)
GOOD = odom_to_ros(OdomSample(1.5, 0.1, 0.2, 0.3, 0.1, 0.0, 0.05))


def _mutate(doc, path, value):
    doc = json.loads(json.dumps(doc))
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def _msg_paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _msg_paths(v, prefix + (k,))


MSG_PATHS = sorted(_msg_paths(GOOD))


@settings(max_examples=300, deadline=None)
@given(msg=JSON)
def test_random_json_as_odometry_is_a_sample_or_a_message_error(msg):
    try:
        odom_sample_from_ros(msg)
    except MessageError as exc:
        assert exc.reason in ("bad_msg", "bad_stamp", "not_finite")


@settings(max_examples=300, deadline=None)
@given(path=st.sampled_from(MSG_PATHS), value=JSON)
def test_any_field_of_a_good_odometry_replaced_by_anything_is_a_sample_or_a_message_error(path, value):
    try:
        s = odom_sample_from_ros(_mutate(GOOD, path, value))
    except MessageError as exc:
        assert exc.reason in ("bad_msg", "bad_stamp", "not_finite")
    else:
        assert all(math.isfinite(v) for v in (s.x_m, s.y_m, s.yaw_rad, s.vx_m_s, s.vy_m_s, s.omega_rad_s, s.stamp_s))


def test_a_number_too_big_for_a_float_is_a_message_error_not_an_overflow():
    for path in [("pose", "pose", "position", "x"), ("header", "stamp", "sec"), ("pose", "pose", "orientation", "w")]:
        with pytest.raises(MessageError):
            odom_sample_from_ros(_mutate(GOOD, path, 10**400))


# --- MCAP files -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory):
    """A small complete flight log (3 UAVs, 60 ticks, small chunks so there are several)."""
    cfg = load_config(overrides=["recording.chunk_size_bytes=4096", "recording.viewer_topics=false"])
    path = tmp_path_factory.mktemp("mcap") / "log.mcap"
    rec = open_recorder(path, cfg, names_for(3))
    for item in synthetic_records(3, 60):
        (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    rec.close()
    data = path.read_bytes()
    read_log(path)  # the intact log reads
    return data


def _read(data: bytes):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "log.mcap"
        p.write_bytes(data)
        t0 = time.monotonic()
        try:
            arrays, _, _ = read_log(p)
            result = len(arrays.t_s)
        except RecordingError:
            result = None
        assert time.monotonic() - t0 < 5.0  # never a hang
        return result


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0))
def test_a_log_truncated_anywhere_reads_what_is_complete_or_raises_recording_error(log_bytes, frac):
    n = _read(log_bytes[: int(len(log_bytes) * frac)])
    assert n is None or 0 <= n <= 60


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_log_with_corrupted_bytes_reads_or_raises_recording_error(log_bytes, data):
    buf = bytearray(log_bytes)
    for _ in range(data.draw(st.integers(1, 8))):
        at = data.draw(st.integers(8, len(buf) - 1))
        buf[at : at + 4] = data.draw(st.binary(min_size=1, max_size=4))
    n = _read(bytes(buf[: len(log_bytes)]))
    assert n is None or n >= 0
