"""The config's types: one frozen dataclass per YAML section, with the bounds and choices declared
on the fields' annotations. Every scalar is strict (an int is taken where a float is wanted, nothing
else is converted), unknown keys are refused, non-finite numbers too. The checks are compiled from
the annotations by rules.py (plain Python: importing and building these classes costs ~20 ms, where
pydantic cost 0.15-0.3 s of every gs command's start); the objects are plain dataclasses
(`dataclasses.replace` validates again, `asdict`, `fields` work on them). How the YAML layers become
one of these and how errors are said is in loading.py and messages.py.
"""

import dataclasses
import enum
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from groundstation.config.rules import NOT_KEYS, Bounds, Length, OrAuto, section, yaml_key
from groundstation.core.types import FailMode, SetpointKind

CONFIG_VERSION = 1

# --- field types ---------------------------------------------------------------------------------

Bool = bool
Int = int  # a bool or a float is not an int
Float = float  # an int is taken (as a float); a bool or a string is not
Str = str
Positive = Annotated[float, Bounds(gt=0)]
NonNeg = Annotated[float, Bounds(ge=0)]
Probability = Annotated[float, Bounds(ge=0, le=1)]
PositiveInt = Annotated[int, Bounds(gt=0)]
NonNegInt = Annotated[int, Bounds(ge=0)]
Port = Annotated[int, Bounds(ge=0, le=65535)]
PositiveOrAuto = Annotated[Positive | Literal["auto"], OrAuto("a number > 0")]
NonNegOrAuto = Annotated[NonNeg | Literal["auto"], OrAuto("a number >= 0")]
# lists: a YAML list (a tuple from code), not a set or a string; kept as tuples
Vec3 = Annotated[tuple[Float, ...], Length(3, "[x, y, z]")]
Vec2 = Annotated[tuple[Float, ...], Length(2, "[x, y]")]
XyYaw = Annotated[tuple[Float, ...], Length(3, "[x_m, y_m, yaw_deg]")]
Names = tuple[Str, ...]
AnyMap = Mapping[Str, Any]  # kept read-only (a MappingProxyType), as every mapping here


# --- sections ----------------------------------------------------------------------------------


@section
class ControllerConfig:
    k1: Positive
    k2: Positive
    lambda_: Positive = dataclasses.field(metadata={"key": "lambda"})
    # a number, or `auto` (resolved when the config is built, from the number of UAVs: auto_a_m2)
    a: PositiveOrAuto
    mass: Positive
    altitude_m: Positive
    max_speed_m_s: NonNeg  # 0 disables the limit
    max_accel_m_s2: NonNeg  # 0 disables the limit
    planar: Bool  # potential on x-y distances, z a PD loop to the altitude (see controller.py)
    neighbour_radius_m: NonNegOrAuto  # see controller.py
    feedback: Literal["reference", "measured"]
    setpoint: SetpointKind
    onboard: Literal["pid", "mellinger"]  # the Crazyflie's own controller, set at connect (stabilizer.controller)
    position_gain_1_s: Positive  # the firmware's xy position P gain, for `measured`
    deviation_alarm_m: Positive
    reseed_on_deviation: Bool


@section
class WakeOnStateConfig:
    """gs fly on cflib links: tick on the state estimates' arrival (groundstation.core.scheduler)."""

    enabled: Bool
    min_spacing_s: Positive  # never two ticks closer; below 1/rate_hz
    stale_s: Positive  # a UAV whose estimate is older is not waited for
    quorum: Annotated[Positive, Bounds(le=1.0)]  # fraction of the live UAVs whose new estimate fires the tick
    grace_s: Positive  # or this long after the slot's first new estimate
    phase_lock: Bool  # deadlines half a period after the arrivals (PhaseLockParams.centre)


@section
class SchedulerConfig:
    rate_hz: Positive
    wake_on_state: WakeOnStateConfig


@section
class MissionConfig:
    duration_s: NonNeg
    takeoff_duration_s: Positive
    takeoff_timeout_s: Positive
    land_duration_s: Positive
    land_timeout_s: Positive
    connect_timeout_s: Positive
    fly_with_missing: Bool  # fly the UAVs that connected when some do not


@section
class FailureConfig:
    at_s: NonNeg | None
    uav: Str | None
    mode: FailMode


@section
class DetectionConfig:
    stale_s: Positive
    altitude_drop_m: Positive
    descent_m_s: Positive  # a tracking UAV sinking faster than this has failed
    landed_z_m: Positive


@section
class FenceConfig:
    min_m: Vec3  # box corner [x, y, z]; z: the lowest setpoint allowed
    max_m: Vec3
    margin_m: NonNeg  # an estimate this far outside the box: that UAV lands, failed
    auto_grow: Bool  # grow x-y to hold every starting position (with a 1 m border)


@section
class SafetyConfig:
    collision_distance_m: Positive
    min_separation_m: Positive
    collision_response: Literal["hold", "land_all"]
    max_step_m: NonNeg  # largest change of a UAV's position setpoint per tick (0: off)
    estimate_jump_m: Positive  # an estimate moving more than this in one tick: estimator fault
    battery_debounce_s: NonNeg  # below battery_critical_v this long: land, leave the formation
    avoid_failed_uavs: Bool  # failed/landing UAVs still in the air stay obstacles for the formation
    lost_obstacle_s: NonNeg  # a UAV we cannot hear stays an obstacle this long after its last sample
    fence: FenceConfig


@section
class PreflightConfig:
    enabled: Bool
    min_protocol_version: NonNegInt
    require_flow_deck: Bool
    max_kalman_var_m2: Positive  # cflib's reset_estimator waits for < 1e-3
    timeout_s: Positive  # how long to wait for the estimator to converge
    force: Names  # UAVs flown even when a check fails (named in the log)


@section
class BenchConfig:
    """`gs bench`: what it measures (motors off) and the thresholds a UAV must meet."""

    duration_s: Positive  # measuring window when --duration is not given
    echo_rate_hz: Positive  # echo requests per UAV per second
    setpoint_rate_hz: Positive  # zero-thrust round-trip setpoints per UAV per second
    answer_timeout_s: Positive  # an echo unanswered this long counts as lost
    max_latency_ms: Positive  # echo round trip, median
    max_latency_p99_ms: Positive
    min_echo_ratio: Probability  # echo answers / requests
    min_log_rate_ratio: Probability  # log packets received / expected
    max_roundtrip_ms: Positive  # setpoint sent -> read back in ctrltarget, median
    max_roundtrip_p99_ms: Positive
    min_setpoint_seen_ratio: Probability  # setpoints read back / sent
    preflight: Bool  # also require the pre-flight checks (link, protocol, Flow deck, battery, estimator, can fly)


@section
class RadioConfig:
    """Packet budget per Crazyradio (groundstation.apps.radio_budget; printed by gs fly before takeoff)."""

    budget_packets_per_s: Positive  # up + down packets one Crazyradio carries with cflib
    link_process: Bool  # cflib's links in a child process (drivers/cflib/linkproc.py), off the tick's GIL
    start_method: Literal["spawn", "fork", "forkserver"] | None  # how the link process starts; null: the platform's


@section
class MetricsConfig:
    centroid_tol_m: Positive
    rate_tol_m_s: Positive
    hold_s: Positive


@section
class SimConfig:
    model: Literal["ideal", "crazyflie"]
    seed: Int
    substep_s: Positive
    world_frame_reset: Bool  # set kalman.initialX/Y/Z at reset (world frame) vs local frame
    est_noise_pos_m: NonNeg
    est_noise_vel_m_s: NonNeg
    est_drift_m_sqrt_s: NonNeg  # random-walk strength of the Flow-deck xy drift
    pos_gain_xy_1_s: Positive
    pos_gain_z_1_s: Positive
    vel_gain_xy_1_s: Positive
    vel_gain_z_1_s: Positive
    max_vel_xy_m_s: Positive
    max_vel_z_m_s: Positive
    max_tilt_deg: Positive
    attitude_tau_s: Positive
    battery_full_v: Positive
    battery_empty_v: Positive
    battery_drain_v_per_min: NonNeg
    watchdog_level_s: Positive
    watchdog_cutoff_s: Positive
    # The firmware release gs mock / sim:// emulate (CRTP protocol 12: 2026.08, 2026.04; 10: 2025.12,
    # 2025.09; 9: 2025.02; 8: 2024.10) and the platform (cf2 arms itself; cf21bl, bolt need arming).
    firmware: Literal["2026.08", "2026.04", "2025.12", "2025.09", "2025.02", "2024.10"]
    platform: Literal["cf2", "cf21bl", "bolt"]


@section
class FaultsConfig:
    """Faults of a simulated Crazyflie (gs mock / the mock radio). Per-UAV overrides merge over these."""

    loss: Probability  # probability that a packet (either way) is dropped
    latency_ms: NonNeg  # extra one-way latency
    silent: Bool  # the link says nothing and hears nothing
    refuse: Bool  # the link refuses to connect
    battery_drain_v_per_min: NonNeg  # extra drain on top of sim.battery_drain_v_per_min
    motor_failure: Bool  # motors stop: the UAV drops
    drift_m_s: NonNeg  # extra xy estimator drift speed
    land: Bool  # the UAV lands by itself and ignores streamed setpoints from then on
    flow_deck_missing: Bool  # deck.bcFlow2 reads 0 (pre-flight check fails)
    estimate_nan: Bool  # the state estimate turns NaN (estimator failure)
    flyaway_m_s: NonNeg  # the UAV ignores setpoints and flies off at this speed (0: off)


@section
class MockEventConfig:
    """A timed fault: at t_s (seconds after the mock started, or after tracking started for gs fly),
    set `fault` (a FaultsConfig key) to `value` on `uav` (null: every UAV)."""

    t_s: NonNeg
    uav: Str | None
    fault: Str
    value: Any


@section
class MockConfig:
    host: Str
    base_port: NonNegInt  # UAV k listens on base_port + k (19850 upwards); 0: free ports
    faults: FaultsConfig
    uavs: AnyMap  # name -> {faults: {...partial FaultsConfig...}}
    events: tuple[MockEventConfig, ...]
    process_min_uavs: NonNegInt  # this many simulated UAVs or more: served from a child process

    def faults_for(self, name: str) -> FaultsConfig:
        over = (self.uavs.get(name) or {}).get("faults") or {}
        return dataclasses.replace(self.faults, **over)


@section
class RecordingConfig:
    """Flight recording: the MCAP log (see groundstation/record/layout.py)."""

    enabled: Bool
    compression: Literal["zstd", "lz4", "none"]
    chunk_size_bytes: PositiveInt  # uncompressed bytes before a chunk is closed
    flush_interval_s: Positive  # close the open chunk at least this often (crash loss bound)
    queue_max_records: PositiveInt  # ticks + events buffered for the writer thread
    viewer_topics: Bool  # also write Foxglove geometry and per-UAV status topics
    viewer_rate_hz: Positive  # ... at most this often (mission time)


@section
class ReplayConfig:
    """`gs replay` post-processing (filled in by the recording issue)."""

    filter_order: PositiveInt
    cutoff_hz: Positive


@section
class FoxgloveVizConfig:
    """`--viz foxglove`: the live view over the Foxglove WebSocket server (apps/foxglove_live.py)."""

    host: Str  # 127.0.0.1: this machine only (reach it from elsewhere with ssh -L)
    port: Port  # 0: a free port (printed)
    rate_hz: Positive  # viewer topics at most this often (mission time)
    queue_max_records: PositiveInt  # live: records waiting for the publisher; beyond it they are dropped
    backlog: PositiveInt  # messages the server queues per client; the oldest are dropped when it does not read
    batch_ticks: PositiveInt  # live: ticks encoded and sent together (the encoding costs per batch, not per tick)
    speed: NonNeg  # gs sim / gs replay: stream at this factor of the run's own pace (0: as fast as possible)
    wait_for_client: Bool  # gs sim / gs replay: start the stream when the first client subscribes


@section
class VizConfig:
    foxglove: FoxgloveVizConfig


@section
class TargetEstimatorConfig:
    """How target p, v, a are estimated from odometry (groundstation/core/target_estimator.py)."""

    method: Literal["unicycle", "centripetal", "fd_vel_avg", "fd_vel", "fd_pos"]
    pair_average: Bool  # average each twist sample with the one before (cancels the TB3 20/50 ms beat)
    alpha: Probability  # alpha-beta filter on forward speed: speed gain
    beta: Probability  # ... acceleration gain
    max_extrapolate_s: NonNeg  # a query is advanced along the arc at most this far
    gap_reset_s: Positive  # stamps further apart than this restart the derivatives
    clock_jump_s: Positive  # robot clock steps larger than this reset clock sync
    clock_sync_window: PositiveInt  # samples in the sliding minimum of (receive - stamp)


@section
class TargetSimEventConfig:
    """A timed fault of the simulated rosbridge server, t_s after the robot's drive started."""

    t_s: NonNeg
    fault: Literal["stall", "disconnect", "clock_jump", "reorder", "malformed"]
    value: Float  # stall: s of silence; disconnect: s the server refuses; clock_jump: s; reorder/malformed: count


@section
class TargetSimServerConfig:
    """The simulated Turtlebot3 behind a rosbridge-compatible websocket (drivers/sim/turtlebot/server.py)."""

    host: Str
    port: NonNegInt  # 0: an ephemeral port
    flavor: Literal["ros2", "ros1"]
    noise: Literal["tb3", "ideal"]
    odom_rate_hz: Positive
    extra_latency_ms: NonNeg
    clock_offset_s: Float  # robot clock minus station wall clock
    drive: Literal["cmd_vel", "profile", "idle"]
    cmd_vel_timeout_s: NonNeg  # 0: the last command holds forever (ROS 2 TB3)
    events: tuple[TargetSimEventConfig, ...]


@section
class TargetConfig:
    source: Str | None  # null: the command's simulated robot
    start_pos_m: Vec2
    start_yaw_deg: Float
    profile: Any  # a built-in profile's name, or a list of [v_m_s, omega_rad_s, duration_s]
    loop: Bool
    max_speed_m_s: Positive
    max_omega_rad_s: Positive
    stale_hold_s: Positive  # target data older than this: hold the formation in place
    stale_land_s: Positive  # ... older than this: land every UAV
    topic: Str  # nav_msgs/Odometry topic
    odom_type: Str
    odom_origin_in_world: XyYaw | None  # [x_m, y_m, yaw_deg]; null: start pose
    twist_frame: Literal["body", "odom"]
    drive: Literal["cmd_vel", "none"]
    cmd_vel_topic: Str
    cmd_vel_type: Literal["geometry_msgs/Twist", "geometry_msgs/TwistStamped"]
    cmd_vel_rate_hz: Positive
    connect_timeout_s: Positive
    estimator: TargetEstimatorConfig
    sim_server: TargetSimServerConfig


@section
class UavTypeConfig:
    battery_warn_v: Positive
    battery_critical_v: Positive


@section
class UavConfig:
    name: Str
    initial_pos_m: Vec3
    initial_yaw_deg: Float
    uri: Str | None
    type: Str


@section
class SwarmConfig:
    grid_spacing_m: Positive


@section
class Config:
    version: Int
    name: Str
    description: Str
    swarm: SwarmConfig
    uav_defaults: AnyMap  # keys applied to every UAV before its own (all → type → UAV)
    uav_types: Mapping[Str, UavTypeConfig]
    uavs: Mapping[Str, UavConfig]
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
    viz: VizConfig
    sources: tuple[str, ...] = ()  # the files behind it, first to last (not a YAML key)

    @property
    def uav_names(self) -> tuple[str, ...]:
        return tuple(self.uavs)

    def uav_type(self, name: str) -> UavTypeConfig:
        return self.uav_types[self.uavs[name].type]

    def to_dict(self) -> dict:
        """The plain mapping this config was built from (for logs and summaries)."""
        return _to_plain(self)


def _to_plain(obj):
    if dataclasses.is_dataclass(obj):
        cls = type(obj)
        return {
            yaml_key(cls, f.name): _to_plain(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if f.name not in NOT_KEYS
        }
    if isinstance(obj, Mapping):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, enum.Enum):
        return obj.value
    return obj
