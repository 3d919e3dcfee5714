"""Configuration: YAML files parsed once into frozen, validated objects.

Layers, later wins: `config/default.yaml` (every key, documented) → a scenario
(`config/scenarios/NAME.yaml`) → a user file (`--config`) → `--set key=value` overrides → `--uavs N`.
Each layer is a partial mapping deep-merged into the one before; `uavs` is replaced whole, since
merging two fleets by name would silently fly UAVs nobody asked for. Unknown keys and bad values raise
`ConfigError` naming the key, the value and the file it came from. Loading uses `yaml.safe_load`
only, so a config cannot execute code.
"""

from __future__ import annotations

import collections.abc
import copy
import dataclasses
import enum
import math
import os
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from groundstation.core.errors import ConfigError
from groundstation.core.types import FailMode, SetpointKind

CONFIG_VERSION = 1
REPLACED_WHOLE = frozenset({"uavs"})


class Origin(str):
    """The layers a config came from (its str), plus which layer set each key (for error messages)."""

    def __new__(cls, text: str, keys: Mapping[str, str] | None = None):
        obj = super().__new__(cls, text)
        obj.keys = dict(keys or {})
        return obj

    def of(self, path: str) -> str:
        """The file (or --set) that set `path`, or the closest enclosing key that was set."""
        path = re.sub(r"\[\d+\]", "", path).strip(".")
        parts = path.split(".")
        for k in range(len(parts), 0, -1):
            hit = self.keys.get(".".join(parts[:k]))
            if hit:
                return hit
        # A section nobody set directly: the latest layer that set anything below it.
        below = [v for k, v in self.keys.items() if k.startswith(path + ".")]
        return below[-1] if below else str(self)


def _of(source, path: str) -> str:
    return source.of(path) if isinstance(source, Origin) else str(source)


def _leaves(data, prefix=""):
    if isinstance(data, Mapping) and data:
        for k, v in data.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    else:
        yield prefix


def _record(keys: dict, data: Mapping, origin: str) -> None:
    for top in REPLACED_WHOLE & set(data):
        for k in [k for k in keys if k == top or k.startswith(top + ".")]:
            del keys[k]
    for leaf in _leaves(data):
        keys[leaf] = origin


def config_dir() -> Path:
    """The shipped config folder (override with GS_CONFIG_DIR): inside an installed wheel it is
    groundstation/defaults/; in a source checkout (editable install) the top-level config/."""
    env = os.environ.get("GS_CONFIG_DIR")
    if env:
        return Path(env)
    package = Path(__file__).resolve().parents[1]
    shipped = package / "defaults"
    return shipped if shipped.is_dir() else package.parent / "config"


# --- value checks: each returns an error message or None -------------------------------------


def positive(v):
    return None if v > 0 else "must be > 0"


def nonneg(v):
    return None if v >= 0 else "must be >= 0"


def auto_or(check, what: str):
    """`auto`, or a number (not a bool) that passes `check`."""

    def ok(v):
        number = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return None if v == "auto" or (number and check(v) is None) else f"must be {what} or auto"

    return ok


def probability(v):
    return None if 0 <= v <= 1 else "must be between 0 and 1"


def vec3(v):
    return None if len(v) == 3 else "must have 3 elements [x, y, z]"


def vec2(v):
    return None if len(v) == 2 else "must have 2 elements [x, y]"


def _key(name: str, **meta):
    """A config field whose YAML key differs from its Python name (e.g. `lambda`)."""
    return field(metadata={"key": name, **meta})


def _check(fn):
    return field(metadata={"check": fn})


# --- sections ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerConfig:
    k1: float = _check(positive)
    k2: float = _check(positive)
    lambda_: float = _key("lambda", check=positive)
    # a number, or `auto` (resolved when the config is built, from the number of UAVs: auto_a_m2)
    a: Any = _check(auto_or(positive, "a number > 0"))
    mass: float = _check(positive)
    altitude_m: float = _check(positive)
    max_speed_m_s: float = _check(nonneg)  # 0 disables the limit
    max_accel_m_s2: float = _check(nonneg)  # 0 disables the limit
    planar: bool  # potential on x-y distances, z a PD loop to the altitude (see controller.py)
    neighbour_radius_m: Any = _check(auto_or(nonneg, "a number >= 0"))  # see controller.py
    feedback: str = field(metadata={"choices": ("reference", "measured")})
    setpoint: SetpointKind
    position_gain_1_s: float = _check(positive)  # the firmware's xy position P gain, for `measured`
    deviation_alarm_m: float = _check(positive)
    reseed_on_deviation: bool


@dataclass(frozen=True)
class SchedulerConfig:
    rate_hz: float = _check(positive)


@dataclass(frozen=True)
class MissionConfig:
    duration_s: float = _check(nonneg)
    takeoff_duration_s: float = _check(positive)
    takeoff_timeout_s: float = _check(positive)
    land_duration_s: float = _check(positive)
    land_timeout_s: float = _check(positive)
    connect_timeout_s: float = _check(positive)
    fly_with_missing: bool  # fly the UAVs that connected when some do not


@dataclass(frozen=True)
class FailureConfig:
    at_s: float | None
    uav: str | None
    mode: FailMode


@dataclass(frozen=True)
class DetectionConfig:
    stale_s: float = _check(positive)
    altitude_drop_m: float = _check(positive)
    descent_m_s: float = _check(positive)  # a tracking UAV sinking faster than this has failed
    landed_z_m: float = _check(positive)


@dataclass(frozen=True)
class FenceConfig:
    min_m: tuple[float, ...] = _check(vec3)  # box corner [x, y, z]; z: the lowest setpoint allowed
    max_m: tuple[float, ...] = _check(vec3)
    margin_m: float = _check(nonneg)  # an estimate this far outside the box: that UAV lands, failed
    auto_grow: bool  # grow x-y to hold every starting position (with a 1 m border)


@dataclass(frozen=True)
class SafetyConfig:
    collision_distance_m: float = _check(positive)
    min_separation_m: float = _check(positive)
    collision_response: str = field(metadata={"choices": ("hold", "land_all")})
    max_step_m: float = _check(nonneg)  # largest change of a UAV's position setpoint per tick (0: off)
    estimate_jump_m: float = _check(positive)  # an estimate moving more than this in one tick: estimator fault
    battery_debounce_s: float = _check(nonneg)  # below battery_critical_v this long: land, leave the formation
    avoid_failed_uavs: bool  # failed/landing UAVs still in the air stay obstacles for the formation
    lost_obstacle_s: float = _check(nonneg)  # a UAV we cannot hear stays an obstacle this long after its last sample
    fence: FenceConfig


@dataclass(frozen=True)
class PreflightConfig:
    enabled: bool
    min_protocol_version: int = _check(nonneg)
    require_flow_deck: bool
    max_kalman_var_m2: float = _check(positive)  # cflib's reset_estimator waits for < 1e-3
    timeout_s: float = _check(positive)  # how long to wait for the estimator to converge
    force: tuple[str, ...]  # UAVs flown even when a check fails (named in the log)


@dataclass(frozen=True)
class BenchConfig:
    """`gs bench`: what it measures (motors off) and the thresholds a UAV must meet."""

    duration_s: float = _check(positive)  # measuring window when --duration is not given
    echo_rate_hz: float = _check(positive)  # echo requests per UAV per second
    setpoint_rate_hz: float = _check(positive)  # zero-thrust round-trip setpoints per UAV per second
    answer_timeout_s: float = _check(positive)  # an echo unanswered this long counts as lost
    max_latency_ms: float = _check(positive)  # echo round trip, median
    max_latency_p99_ms: float = _check(positive)
    min_echo_ratio: float = _check(probability)  # echo answers / requests
    min_log_rate_ratio: float = _check(probability)  # log packets received / expected
    max_roundtrip_ms: float = _check(positive)  # setpoint sent -> read back in ctrltarget, median
    max_roundtrip_p99_ms: float = _check(positive)
    min_setpoint_seen_ratio: float = _check(probability)  # setpoints read back / sent
    preflight: bool  # also require the pre-flight checks (link, protocol, Flow deck, battery, estimator, can fly)


@dataclass(frozen=True)
class RadioConfig:
    """Packet budget per Crazyradio (groundstation.apps.radio_budget; printed by gs fly before takeoff)."""

    budget_packets_per_s: float = _check(positive)  # up + down packets one Crazyradio carries with cflib
    link_process: bool  # cflib's links in a child process (drivers/cflib/linkproc.py), off the tick's GIL
    start_method: str | None = field(
        metadata={"choices": (None, "spawn", "fork", "forkserver")}
    )  # null: the platform's


@dataclass(frozen=True)
class MetricsConfig:
    centroid_tol_m: float = _check(positive)
    rate_tol_m_s: float = _check(positive)
    hold_s: float = _check(positive)


@dataclass(frozen=True)
class SimConfig:
    model: str = field(metadata={"choices": ("ideal", "crazyflie")})
    seed: int
    substep_s: float = _check(positive)
    world_frame_reset: bool  # set kalman.initialX/Y/Z at reset (world frame) vs local frame
    est_noise_pos_m: float = _check(nonneg)
    est_noise_vel_m_s: float = _check(nonneg)
    est_drift_m_sqrt_s: float = _check(nonneg)  # random-walk strength of the Flow-deck xy drift
    pos_gain_xy_1_s: float = _check(positive)
    pos_gain_z_1_s: float = _check(positive)
    vel_gain_xy_1_s: float = _check(positive)
    vel_gain_z_1_s: float = _check(positive)
    max_vel_xy_m_s: float = _check(positive)
    max_vel_z_m_s: float = _check(positive)
    max_tilt_deg: float = _check(positive)
    attitude_tau_s: float = _check(positive)
    battery_full_v: float = _check(positive)
    battery_empty_v: float = _check(positive)
    battery_drain_v_per_min: float = _check(nonneg)
    watchdog_level_s: float = _check(positive)
    watchdog_cutoff_s: float = _check(positive)


@dataclass(frozen=True)
class FaultsConfig:
    """Faults of a simulated Crazyflie (gs mock / the mock radio). Per-UAV overrides merge over these."""

    loss: float = _check(probability)  # probability that a packet (either way) is dropped
    latency_ms: float = _check(nonneg)  # extra one-way latency
    silent: bool  # the link says nothing and hears nothing
    refuse: bool  # the link refuses to connect
    battery_drain_v_per_min: float = _check(nonneg)  # extra drain on top of sim.battery_drain_v_per_min
    motor_failure: bool  # motors stop: the UAV drops
    drift_m_s: float = _check(nonneg)  # extra xy estimator drift speed
    land: bool  # the UAV lands by itself and ignores streamed setpoints from then on
    flow_deck_missing: bool  # deck.bcFlow2 reads 0 (pre-flight check fails)
    estimate_nan: bool  # the state estimate turns NaN (estimator failure)
    flyaway_m_s: float = _check(nonneg)  # the UAV ignores setpoints and flies off at this speed (0: off)


@dataclass(frozen=True)
class MockEventConfig:
    """A timed fault: at t_s (seconds after the mock started, or after tracking started for gs fly),
    set `fault` (a FaultsConfig key) to `value` on `uav` (null: every UAV)."""

    t_s: float = _check(nonneg)
    uav: str | None
    fault: str
    value: Any


@dataclass(frozen=True)
class MockConfig:
    host: str
    base_port: int = _check(nonneg)  # UAV k listens on base_port + k (19850 upwards); 0: free ports
    faults: FaultsConfig
    uavs: Mapping[str, Any]  # name -> {faults: {...partial FaultsConfig...}}
    events: tuple[MockEventConfig, ...]
    process_min_uavs: int = _check(nonneg)  # this many simulated UAVs or more: served from a child process

    def faults_for(self, name: str) -> FaultsConfig:
        over = (self.uavs.get(name) or {}).get("faults") or {}
        return dataclasses.replace(self.faults, **over)


@dataclass(frozen=True)
class RecordingConfig:
    """Flight recording: the MCAP log (see groundstation/record/mcap_log.py)."""

    enabled: bool
    compression: str = field(metadata={"choices": ("zstd", "lz4", "none")})
    chunk_size_bytes: int = _check(positive)  # uncompressed bytes before a chunk is closed
    flush_interval_s: float = _check(positive)  # close the open chunk at least this often (crash loss bound)
    queue_max_records: int = _check(positive)  # ticks + events buffered for the writer thread
    viewer_topics: bool  # also write Foxglove geometry and per-UAV status topics
    viewer_rate_hz: float = _check(positive)  # ... at most this often (mission time)


@dataclass(frozen=True)
class ReplayConfig:
    """`gs replay` post-processing (filled in by the recording issue)."""

    filter_order: int = _check(positive)
    cutoff_hz: float = _check(positive)


def xy_yaw(v):
    return None if len(v) == 3 else "must have 3 elements [x_m, y_m, yaw_deg]"


@dataclass(frozen=True)
class TargetEstimatorConfig:
    """How target p, v, a are estimated from odometry (groundstation/core/target_estimator.py)."""

    method: str = field(metadata={"choices": ("unicycle", "centripetal", "fd_vel_avg", "fd_vel", "fd_pos")})
    pair_average: bool  # average each twist sample with the one before (cancels the TB3 20/50 ms beat)
    alpha: float = _check(probability)  # alpha-beta filter on forward speed: speed gain
    beta: float = _check(probability)  # ... acceleration gain
    max_extrapolate_s: float = _check(nonneg)  # a query is advanced along the arc at most this far
    gap_reset_s: float = _check(positive)  # stamps further apart than this restart the derivatives
    clock_jump_s: float = _check(positive)  # robot clock steps larger than this reset clock sync
    clock_sync_window: int = _check(positive)  # samples in the sliding minimum of (receive - stamp)


@dataclass(frozen=True)
class TargetSimEventConfig:
    """A timed fault of the simulated rosbridge server, t_s after the robot's drive started."""

    t_s: float = _check(nonneg)
    fault: str = field(metadata={"choices": ("stall", "disconnect", "clock_jump", "reorder", "malformed")})
    value: float  # stall: s of silence; disconnect: s the server refuses; clock_jump: s; reorder/malformed: count


@dataclass(frozen=True)
class TargetSimServerConfig:
    """The simulated Turtlebot3 behind a rosbridge-compatible websocket (drivers/sim/turtlebot/server.py)."""

    host: str
    port: int = _check(nonneg)  # 0: an ephemeral port
    flavor: str = field(metadata={"choices": ("ros2", "ros1")})
    noise: str = field(metadata={"choices": ("tb3", "ideal")})
    odom_rate_hz: float = _check(positive)
    extra_latency_ms: float = _check(nonneg)
    clock_offset_s: float  # robot clock minus station wall clock
    drive: str = field(metadata={"choices": ("cmd_vel", "profile", "idle")})
    cmd_vel_timeout_s: float = _check(nonneg)  # 0: the last command holds forever (ROS 2 TB3)
    events: tuple[TargetSimEventConfig, ...]


@dataclass(frozen=True)
class TargetConfig:
    source: str | None  # null: the command's simulated robot
    start_pos_m: tuple[float, ...] = _check(vec2)
    start_yaw_deg: float
    profile: Any  # a built-in profile's name, or a list of [v_m_s, omega_rad_s, duration_s]
    loop: bool
    max_speed_m_s: float = _check(positive)
    max_omega_rad_s: float = _check(positive)
    stale_hold_s: float = _check(positive)  # target data older than this: hold the formation in place
    stale_land_s: float = _check(positive)  # ... older than this: land every UAV
    topic: str  # nav_msgs/Odometry topic
    odom_type: str
    odom_origin_in_world: tuple[float, ...] | None = _check(xy_yaw)  # [x_m, y_m, yaw_deg]; null: start pose
    twist_frame: str = field(metadata={"choices": ("body", "odom")})
    drive: str = field(metadata={"choices": ("cmd_vel", "none")})
    cmd_vel_topic: str
    cmd_vel_type: str = field(metadata={"choices": ("geometry_msgs/Twist", "geometry_msgs/TwistStamped")})
    cmd_vel_rate_hz: float = _check(positive)
    connect_timeout_s: float = _check(positive)
    estimator: TargetEstimatorConfig
    sim_server: TargetSimServerConfig


@dataclass(frozen=True)
class UavTypeConfig:
    battery_warn_v: float = _check(positive)
    battery_critical_v: float = _check(positive)


@dataclass(frozen=True)
class UavConfig:
    name: str
    initial_pos_m: tuple[float, ...] = _check(vec3)
    initial_yaw_deg: float
    uri: str | None
    type: str


@dataclass(frozen=True)
class SwarmConfig:
    grid_spacing_m: float = _check(positive)


@dataclass(frozen=True)
class Config:
    version: int
    name: str
    description: str
    swarm: SwarmConfig
    uav_defaults: Mapping[str, Any]  # keys applied to every UAV before its own (all → type → UAV)
    uav_types: Mapping[str, UavTypeConfig]
    uavs: Mapping[str, UavConfig]
    controller: ControllerConfig
    scheduler: SchedulerConfig
    mission: MissionConfig
    failure: FailureConfig
    detection: DetectionConfig
    safety: SafetyConfig
    preflight: PreflightConfig
    bench: BenchConfig
    radio: RadioConfig
    metrics: MetricsConfig
    sim: SimConfig
    target: TargetConfig
    mock: MockConfig
    recording: RecordingConfig
    replay: ReplayConfig
    sources: tuple[str, ...] = ()  # the files behind it, first to last (not a YAML key)

    @property
    def uav_names(self) -> tuple[str, ...]:
        return tuple(self.uavs)

    def uav_type(self, name: str) -> UavTypeConfig:
        return self.uav_types[self.uavs[name].type]

    def to_dict(self) -> dict:
        """The plain mapping this config was built from (for logs and summaries)."""
        return _to_plain(self)


# --- parsing -----------------------------------------------------------------------------------


def _yaml_key(f: dataclasses.Field) -> str:
    return f.metadata.get("key", f.name)


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(tp, value, path: str, source: str):
    """Convert a YAML value to the annotated type, or raise ConfigError naming key/value/file."""

    def bad(msg):
        return ConfigError(f"{_of(source, path)}: {path}: {value!r} {msg}")

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, path, source)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path, source)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        valid = [m.value for m in tp]
        if value not in valid:
            raise bad(f"is not one of {valid}")
        return tp(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise bad("must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("must be an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("must be a number")
        if not math.isfinite(value):
            raise bad("must be finite")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad("must be a string")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise bad("must be a list")
        (elem, _) = typing.get_args(tp)
        return tuple(_convert(elem, v, f"{path}[{i}]", source) for i, v in enumerate(value))
    if origin in (Mapping, dict, collections.abc.Mapping):
        if not isinstance(value, Mapping):
            raise bad("must be a mapping")
        _, vt = typing.get_args(tp)
        return types.MappingProxyType({k: _convert(vt, v, f"{path}.{k}", source) for k, v in value.items()})
    raise bad(f"has an unsupported type {_type_name(tp)}")  # pragma: no cover - schema bug


def _build(cls, data, path: str, source: str):
    if not isinstance(data, Mapping):
        raise ConfigError(f"{_of(source, path)}: {path or '<top>'}: {data!r} must be a mapping")
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.name != "sources"]
    valid = {_yaml_key(f): f for f in fields}
    unknown = sorted(set(data) - set(valid))
    if unknown:
        where = f"{path}." if path else ""
        raise ConfigError(
            f"{_of(source, where + str(unknown[0]))}: unknown key {where}{unknown[0]!s} (valid keys here: {', '.join(sorted(valid))})"
        )
    kwargs = {}
    for key, f in valid.items():
        sub = f"{path}.{key}" if path else key
        if key not in data:
            raise ConfigError(f"{_of(source, sub)}: missing key {sub}")
        value = _convert(hints[f.name], data[key], sub, source)
        check = f.metadata.get("check")
        optional = type(None) in typing.get_args(hints[f.name])  # null is the documented "off" there
        if check is not None and not (value is None and optional):
            msg = check(value)
            if msg:
                raise ConfigError(f"{_of(source, sub)}: {sub}: {data[key]!r} {msg}")
        choices = f.metadata.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{_of(source, sub)}: {sub}: {value!r} is not one of {list(choices)}")
        kwargs[f.name] = value
    return cls(**kwargs)


def _to_plain(obj):
    if dataclasses.is_dataclass(obj):
        return {_yaml_key(f): _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.name != "sources"}
    if isinstance(obj, Mapping):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, enum.Enum):
        return obj.value
    return obj


def deep_merge(base: dict, overlay: Mapping) -> dict:
    """Merge `overlay` into a copy of `base`; mappings merge, everything else (and `uavs`) replaces."""
    out = copy.deepcopy(base)
    for k, v in overlay.items():
        if k in out and isinstance(out[k], dict) and isinstance(v, Mapping) and k not in REPLACED_WHOLE:
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


class _DuplicateKey(Exception):
    def __init__(self, key, line: int):
        super().__init__(key, line)
        self.key, self.line = key, line


class _UniqueKeyLoader(yaml.SafeLoader):
    """`yaml.SafeLoader` that refuses a mapping with the same key twice (safe_load keeps the last
    one silently, so `cf2:` written twice would fly one UAV nobody meant)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # `<<:` merges may be overridden by explicit keys
                key = self.construct_object(key_node, deep=True)
                try:
                    if key in seen:
                        raise _DuplicateKey(key, key_node.start_mark.line + 1)
                    seen.add(key)
                except TypeError:  # unhashable: SafeLoader reports it below
                    pass
        return super().construct_mapping(node, deep=deep)


def read_yaml(path: Path) -> dict:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not valid YAML: not UTF-8 text ({exc.reason})") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as exc:
        raise ConfigError(f"{path}: duplicate key {exc.key!r} (line {exc.line}); each key may appear once") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    version = data.get("version", CONFIG_VERSION)
    if version != CONFIG_VERSION:
        raise ConfigError(f"{path}: version: {version!r} is not supported (this gs reads version {CONFIG_VERSION})")
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    """`a.b.c=value` → (['a','b','c'], YAML-parsed value)."""
    if "=" not in text:
        raise ConfigError(f"--set: {text!r} must look like key=value")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"--set: {key!r} is not a dotted key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set: {key}: {raw!r} is not a YAML value: {exc}") from None
    return parts, value


def apply_override(data: dict, parts: list[str], value) -> dict:
    out = copy.deepcopy(data)
    node = out
    for p in parts[:-1]:
        if p not in node or not isinstance(node[p], dict):
            node[p] = {} if p not in node else node[p]
            if not isinstance(node[p], dict):
                raise ConfigError(f"--set: {'.'.join(parts)}: {p!r} is not a section")
        node = node[p]
    node[parts[-1]] = value
    return out


def scenario_names() -> list[str]:
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml"))


def scenario_path(name: str) -> Path:
    path = config_dir() / "scenarios" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"scenario {name!r} does not exist (available: {', '.join(scenario_names())})")
    return path


def generate_uavs(existing: Mapping[str, Mapping], n: int, spacing_m: float, around_xy) -> dict:
    """Keep the first `n` UAVs of the config; add more on a grid beside them (`cf<k>`)."""
    names = list(existing)[:n]
    out = {k: dict(existing[k]) for k in names}
    taken = [tuple(v.get("initial_pos_m", (0, 0, 0))[:2]) for v in out.values()]
    side = max(1, math.ceil(math.sqrt(n)))
    x0 = around_xy[0] - spacing_m * (side - 1) / 2
    y0 = around_xy[1] - spacing_m * (side - 1) / 2 - spacing_m * (side + 1)
    k, idx = 0, len(out) + 1
    while len(out) < n:
        x = x0 + spacing_m * (k % side)
        y = y0 + spacing_m * (k // side)
        k += 1
        if any(math.hypot(x - tx, y - ty) < spacing_m * 0.99 for tx, ty in taken):
            continue
        while f"cf{idx}" in out or f"cf{idx}" in existing and f"cf{idx}" not in names:
            idx += 1
        out[f"cf{idx}"] = {"initial_pos_m": [round(x, 3), round(y, 3), 0.0]}
        taken.append((x, y))
        idx += 1
    return out


def load_config(
    scenario: str | None = None, file: str | Path | None = None, overrides: list[str] = (), uavs: int | None = None
) -> Config:
    """Build the one Config a run uses from the layers described in the module docstring."""
    default = config_dir() / "default.yaml"
    sources = [str(default)]
    keys: dict[str, str] = {}
    data = read_yaml(default)
    _record(keys, data, str(default))
    if scenario:
        path = scenario_path(scenario)
        layer = read_yaml(path)
        data = deep_merge(data, layer)
        _record(keys, layer, str(path))
        sources.append(str(path))
    if file:
        layer = read_yaml(Path(file))
        data = deep_merge(data, layer)
        _record(keys, layer, str(file))
        sources.append(str(file))
    for text in overrides:
        parts, value = parse_override(text)
        data = apply_override(data, parts, value)
        _record(keys, _nest(parts, value), f"--set {text}")
    if overrides:
        sources.append("--set")
    if uavs is not None:
        if uavs < 1:
            raise ConfigError(f"--uavs: {uavs!r} must be >= 1")
        spacing = data.get("swarm", {}).get("grid_spacing_m", 0.6)
        start = data.get("target", {}).get("start_pos_m", [0.0, 0.0])
        data["uavs"] = generate_uavs(data.get("uavs") or {}, uavs, spacing, start)
    return build_config(data, Origin(" + ".join(sources), keys), tuple(sources))


def _nest(parts: list[str], value) -> dict:
    out = value
    for p in reversed(parts):
        out = {p: out}
    return out


def build_config(data: Mapping, source: str = "<config>", sources: tuple[str, ...] = ()) -> Config:
    data = dict(data)
    raw_uavs = data.get("uavs")
    if not isinstance(raw_uavs, Mapping) or not raw_uavs:
        raise ConfigError(
            f"{_of(source, 'uavs')}: uavs: {raw_uavs!r} must be a non-empty mapping of UAV name → settings"
        )
    defaults = data.get("uav_defaults") or {}
    if not isinstance(defaults, Mapping):
        raise ConfigError(f"{_of(source, 'uav_defaults')}: uav_defaults: {defaults!r} must be a mapping")
    merged = {}
    for name, spec in raw_uavs.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise ConfigError(f"{_of(source, 'uavs')}: uavs: {name!r} is not a valid UAV name (letters, digits, _)")
        if spec is None:
            spec = {}
        if not isinstance(spec, Mapping):
            raise ConfigError(f"{_of(source, f'uavs.{name}')}: uavs.{name}: {spec!r} must be a mapping")
        merged[name] = {"name": name, **defaults, **spec}
    data["uavs"] = merged
    cfg = _build(Config, data, "", source)
    cfg = dataclasses.replace(cfg, sources=sources)
    a_m2 = auto_a_m2(len(cfg.uavs)) if cfg.controller.a == "auto" else float(cfg.controller.a)
    cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, a=a_m2))  # a number from here on
    _cross_checks(cfg, source)
    return cfg


AUTO_A_UAVS_PER_M2 = 25  # `controller.a: auto`: the paper's 1 m² up to 25 UAVs, then N / 25 m²


def auto_a_m2(n_uavs: int) -> float:
    """`controller.a: auto`. The formation's spacing shrinks as N grows (every UAV is pulled to the
    target, the neighbours push back), and grows with √a. Measured (`gs sim --uavs N --duration
    120`, default world): a = max(1, N / 25) m² keeps the closest pair at 0.52-0.54 m over the run
    for N = 25, 49 and 100, where a = 1 m² lets 100 UAVs pack to the collision distance."""
    return max(1.0, n_uavs / AUTO_A_UAVS_PER_M2)


def ring_radius_m(n_uavs: int, k1: float, k2: float, a: float) -> float:
    """Radius of the paper's equilibrium ring (eq. 14) for N UAVs evenly around a still target:
    k1 R² = (k2 / 2) Σ_j (a / r_j² - 1) r_j with r_j = 2 R sin(π j / N). Both sides are monotonic
    in R, so the root is unique; 0 for a single UAV."""
    if n_uavs < 2:
        return 0.0
    chords = [2 * math.sin(math.pi * j / n_uavs) for j in range(1, n_uavs)]

    def f(r):
        return k1 * r * r - 0.5 * k2 * sum((a / (c * r) ** 2 - 1) * c * r for c in chords)

    lo, hi = 1e-9, 1.0
    while f(hi) < 0:
        hi *= 2
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def _check_ring_fits_fence(cfg: Config, source: str) -> None:
    """The equilibrium ring must fit inside the fence's x-y extent (as grown by `auto_grow`, like
    safety.Fence does), or the fence would clamp the formation into itself."""
    c, fz = cfg.controller, cfg.safety.fence
    radius = ring_radius_m(len(cfg.uavs), c.k1, c.k2, c.a)
    lo, hi = list(fz.min_m[:2]), list(fz.max_m[:2])
    if fz.auto_grow and cfg.uavs:
        for ax in (0, 1):
            lo[ax] = min(lo[ax], min(u.initial_pos_m[ax] for u in cfg.uavs.values()) - 1.0)
            hi[ax] = max(hi[ax], max(u.initial_pos_m[ax] for u in cfg.uavs.values()) + 1.0)
    extent = min(high - low for low, high in zip(lo, hi))
    if 2 * radius >= extent:
        raise ConfigError(
            f"{_of(source, 'safety.fence')}: safety.fence: x-y extent {extent:.2f} m is smaller than the "
            f"formation: {len(cfg.uavs)} UAVs settle on a ring of radius {radius:.2f} m "
            f"(controller.k1 {c.k1}, k2 {c.k2}, a {c.a}); widen the fence or lower controller.a"
        )


def _cross_checks(cfg: Config, source: str) -> None:
    if cfg.version != CONFIG_VERSION:
        raise ConfigError(
            f"{_of(source, 'version')}: version: {cfg.version!r} is not supported (this gs reads version {CONFIG_VERSION})"
        )
    for name, u in cfg.uavs.items():
        if u.type not in cfg.uav_types:
            raise ConfigError(
                f"{_of(source, f'uavs.{name}.type')}: uavs.{name}.type: {u.type!r} is not one of {sorted(cfg.uav_types)}"
            )
    for tname, t in cfg.uav_types.items():
        if t.battery_critical_v >= t.battery_warn_v:
            raise ConfigError(
                f"{_of(source, f'uav_types.{tname}.battery_critical_v')}: uav_types.{tname}.battery_critical_v: {t.battery_critical_v!r} "
                f"must be below battery_warn_v ({t.battery_warn_v})"
            )
    fz = cfg.safety.fence
    if any(a >= b for a, b in zip(fz.min_m, fz.max_m)):
        raise ConfigError(
            f"{_of(source, 'safety.fence')}: safety.fence: min_m {list(fz.min_m)} must be below max_m {list(fz.max_m)}"
        )
    if not fz.min_m[2] < cfg.controller.altitude_m < fz.max_m[2]:
        raise ConfigError(
            f"{_of(source, 'controller.altitude_m')}: controller.altitude_m: {cfg.controller.altitude_m!r} "
            f"must lie inside the fence's z range ({fz.min_m[2]}, {fz.max_m[2]})"
        )
    _check_ring_fits_fence(cfg, source)
    for name in cfg.preflight.force:
        if name not in cfg.uavs:
            raise ConfigError(
                f"{_of(source, 'preflight.force')}: preflight.force: {name!r} is not one of {list(cfg.uavs)}"
            )
    f = cfg.failure
    if f.uav is not None and f.uav not in cfg.uavs:
        raise ConfigError(f"{_of(source, 'failure.uav')}: failure.uav: {f.uav!r} is not one of {list(cfg.uavs)}")
    if f.at_s is not None and f.at_s < 0:
        raise ConfigError(f"{_of(source, 'failure.at_s')}: failure.at_s: {f.at_s!r} must be >= 0")
    pos = [(n, u.initial_pos_m) for n, u in cfg.uavs.items()]
    for i, (ni, pi) in enumerate(pos):
        for nj, pj in pos[i + 1 :]:
            d = math.dist(pi, pj)
            if d < cfg.safety.collision_distance_m:
                raise ConfigError(
                    f"{_of(source, f'uavs.{nj}.initial_pos_m')}: uavs.{nj}.initial_pos_m: {list(pj)!r} is {d:.2f} m from {ni}; "
                    f"starting positions must be >= safety.collision_distance_m "
                    f"({cfg.safety.collision_distance_m}) apart"
                )
    _check_mock(cfg.mock, cfg, source)
    if cfg.sim.watchdog_cutoff_s <= cfg.sim.watchdog_level_s:
        raise ConfigError(
            f"{_of(source, 'sim.watchdog_cutoff_s')}: sim.watchdog_cutoff_s: {cfg.sim.watchdog_cutoff_s!r} must exceed "
            f"sim.watchdog_level_s ({cfg.sim.watchdog_level_s})"
        )
    from groundstation.core.profiles import resolve_profile  # local: profiles imports config's error only

    resolve_profile(cfg.target, source)
    if cfg.target.stale_land_s <= cfg.target.stale_hold_s:
        raise ConfigError(
            f"{_of(source, 'target.stale_land_s')}: target.stale_land_s: {cfg.target.stale_land_s!r} must exceed "
            f"target.stale_hold_s ({cfg.target.stale_hold_s})"
        )


def _check_mock(m: MockConfig, cfg: Config, source: str) -> None:
    fault_keys = {f.name: f for f in dataclasses.fields(FaultsConfig)}
    hints = typing.get_type_hints(FaultsConfig)
    for name, spec in m.uavs.items():
        if not isinstance(spec, Mapping) or set(spec) - {"faults"}:
            raise ConfigError(
                f"{_of(source, f'mock.uavs.{name}')}: mock.uavs.{name}: {spec!r} must be a mapping with one key, faults"
            )
        faults = spec.get("faults") or {}
        if not isinstance(faults, Mapping):
            raise ConfigError(
                f"{_of(source, f'mock.uavs.{name}.faults')}: mock.uavs.{name}.faults: {faults!r} must be a mapping"
            )
        for k, v in faults.items():
            if k not in fault_keys:
                raise ConfigError(
                    f"{_of(source, f'mock.uavs.{name}.faults.{k}')}: unknown key mock.uavs.{name}.faults.{k} "
                    f"(valid keys here: {', '.join(sorted(fault_keys))})"
                )
            value = _convert(hints[k], v, f"mock.uavs.{name}.faults.{k}", source)
            check = fault_keys[k].metadata.get("check")
            if check and check(value):
                raise ConfigError(
                    f"{_of(source, f'mock.uavs.{name}.faults.{k}')}: mock.uavs.{name}.faults.{k}: {v!r} {check(value)}"
                )
    for i, ev in enumerate(m.events):
        where = f"mock.events[{i}]"
        if ev.fault not in fault_keys:
            raise ConfigError(f"{_of(source, where)}: {where}.fault: {ev.fault!r} is not one of {sorted(fault_keys)}")
        if ev.uav is not None and ev.uav not in cfg.uavs and not ev.uav.startswith("cf"):
            raise ConfigError(f"{_of(source, where)}: {where}.uav: {ev.uav!r} is not one of {list(cfg.uavs)}")
        value = _convert(hints[ev.fault], ev.value, f"{where}.value", source)
        check = fault_keys[ev.fault].metadata.get("check")
        if check and check(value):
            raise ConfigError(f"{_of(source, where)}: {where}.value: {ev.value!r} {check(value)}")
