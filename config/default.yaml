# gs default configuration. Every key a run uses is here; scenarios and user files override parts.
# Units are in the key names (_m metres, _s seconds, _m_s metres/second, _deg degrees ...).
# Frame: world, x/y on the floor, z up, origin where the lab puts it.
version: 1
name: default
description: Four Crazyflies tracking a Turtlebot3 Burger on the paper-like path.

swarm:
  grid_spacing_m: 0.6        # spacing of generated starting positions (--uavs beyond the list)

# Applied to every UAV before its own keys (order: uav_defaults -> uav_types.<type> -> uavs.<name>).
uav_defaults:
  type: cf21
  uri: null                  # null: the command picks the backend (gs sim: sim://, gs fly: the mock)
  initial_yaw_deg: 0.0

uav_types:
  cf21:                      # Crazyflie 2.1 with a 250 mAh LiPo
    battery_warn_v: 3.6      # no takeoff below this
    battery_critical_v: 3.3  # land and leave the formation below this

uavs:                        # starting positions on the floor, >= 0.3 m apart
  cf1: {initial_pos_m: [-0.6, -0.9, 0.0]}
  cf2: {initial_pos_m: [0.0, -0.9, 0.0]}
  cf3: {initial_pos_m: [0.6, -0.9, 0.0]}
  cf4: {initial_pos_m: [0.0, -1.5, 0.0]}

controller:
  # Eq. 3-5: u_i = -k1 (e_i + lambda de_i) + mass a_t - k2 sum_j (1 - a / r_ij^2) p_ij.
  # With k1 = k2 = a = 1 the equilibrium ring spacing is 0.84 m for 2 UAVs, 0.88 m for 3,
  # 0.80 m for 4 (ring radius 0.57 m, outside the Burger's 0.1 m footprint plus a 0.3 m Flow-deck
  # exclusion zone), 0.72 m for 5 and 0.54 m for 8: comfortable for Crazyflies in a small lab.
  k1: 1.0                    # [1/s^2] pull of each UAV to the point above the target
  k2: 1.0                    # [m/s^2] weight of the pairwise potential V = r + a/r
  lambda: 1.5                # [s] derivative weight: damping k1*lambda = 1.5 /s (zeta 0.75 alone)
  # a [m^2]: the potential constant; V's minimum for an isolated pair is at sqrt(a) m. auto: the
  # paper's 1 m^2 up to 25 UAVs, then N / 25 m^2, because the formation packs tighter as N grows:
  # with a = 1, 100 UAVs reached the 0.15 m collision distance within 2 minutes; with auto (4 m^2)
  # the closest pair stayed >= 0.53 m (gs sim --uavs 100 --duration 120). A number fixes it.
  a: auto
  mass: 1.0                  # the paper's m (normalised, as in its analysis)
  altitude_m: 0.5            # formation altitude above the target (Flow deck: keep 0.3..1.5 m)
  # planar: the potential acts on x-y distances and z is a PD loop to the altitude. The paper read
  # literally in 3-D (false) tips 4+ UAVs out of the flat ring into a stacked shape (a tetrahedron
  # for 4), putting Crazyflies in each other's downwash; the guarantees hold in the plane as well.
  planar: true
  # neighbour_radius_m: 0 sums every pair, as the paper does. The pairwise term's cohesive part
  # (the 1 in 1 - a/r^2) then grows with the number of UAVs: past ~10 UAVs it packs the formation
  # below the collision distance (100 UAVs: 0.08 m). A radius [m] makes each pair fade out smoothly
  # from 0.6x to 1x of it (sum of h_i still 0), so large swarms keep a lattice spacing.
  # auto: every pair (the paper) for up to 8 UAVs, where the formation keeps >= 0.5 m spacing and
  # the Monte Carlo campaign was flown; 1.5 m x sqrt(a / 1 m^2) beyond (100 UAVs: >= 0.25 m).
  neighbour_radius_m: auto
  # Limits: applied per UAV to the commanded acceleration (norm clamp) and to the velocity the
  # setpoint asks for (norm clamp). They are the one place where the paper's guarantee can weaken:
  # a clamped repulsion is weaker than the proof assumes. 0 disables a limit.
  # 0.5 m/s (2.3x the Turtlebot's top speed): at 0.8 m/s, pairs closing at up to 1.6 m/s while the
  # formation assembles came 7-9 cm closer than their references (the Crazyflie's tracking lag), and 13 of
  # 1,000 campaign runs had a collision on the firmware-faithful model; at 0.5, none (docs/campaign.md).
  max_speed_m_s: 0.5
  max_accel_m_s2: 2.0        # about 11 deg of tilt
  feedback: reference        # reference | measured (see README: "Closing the loop")
  setpoint: full_state       # full_state (pos+vel+acc feedforward) | position
  onboard: mellinger         # the Crazyflie's controller, set at connect: pid (firmware default) | mellinger
  position_gain_1_s: 2.0     # the firmware PID's xy position gain, used by `measured` to lead the setpoint
  deviation_alarm_m: 0.3     # reference mode: |reference - estimate| above this raises an alarm
  reseed_on_deviation: true  # ... and re-seeds that UAV's reference from its estimate

scheduler:
  rate_hz: 20.0              # setpoint and control rate (the paper's lab: 20 Hz)
  wake_on_state:             # gs fly on cflib links: a tick fires as soon as every live UAV's new state
                             # estimate is in, never after its deadline (the 20 Hz grid), so a dead link
                             # never delays it; gs sim ticks on its deadlines
    enabled: true
    min_spacing_s: 0.030     # never two ticks closer (unless a deadline asks for it); below 1/rate_hz
    stale_s: 0.1             # a UAV without a new estimate for this long is not waited for
    quorum: 1.0              # the fraction of the live UAVs whose new estimate fires the tick,
    grace_s: 0.010           #   or this long after the first one (a straggler's estimate waits a tick)
    phase_lock: true         # deadlines half a period after the estimates' arrival, so that an early or
                             # late one still falls between two deadlines and fires its own tick

mission:
  duration_s: 60.0           # length of the tracking phase; takeoff and landing come on top
  takeoff_duration_s: 2.5    # high-level commander takeoff time
  takeoff_timeout_s: 6.0     # a UAV not at altitude by then is failed
  land_duration_s: 2.5
  land_timeout_s: 6.0
  connect_timeout_s: 30.0    # cold-cache connect of 4 UAVs on one radio: 12.9 s median (tools/bench_connect.py)
  fly_with_missing: true     # fly the UAVs that connected when some did not

failure:                     # a scripted failure (also --fail-at/--fail-uav/--fail-mode)
  at_s: null                 # seconds after tracking starts; null: none
  uav: null                  # null: the last UAV
  mode: land                 # land (it lands by itself) | motors (it drops) | link (goes silent)

detection:                   # how the mission notices a failure from what it observes
  stale_s: 0.3               # state estimate older than this: link lost
  altitude_drop_m: 0.2       # tracking UAV this far below the formation altitude: failed
  descent_m_s: 0.25          # ... or sinking faster than this (the formation holds its altitude)
  landed_z_m: 0.05           # below this a UAV counts as on the ground

safety:
  collision_distance_m: 0.15 # pairs closer than this count as a collision
  min_separation_m: 0.3      # pairs closer than this raise a separation event
  collision_response: hold   # estimates closer than collision_distance_m: hold (freeze in place) | land_all
  max_step_m: 0.15           # largest change of a position setpoint in one tick (3 m/s at 20 Hz); 0: off
  estimate_jump_m: 0.3       # an estimate jumping more than this in one tick: estimator fault, that UAV lands
  battery_debounce_s: 2.0    # below uav_types.<type>.battery_critical_v this long: land, leave the formation
  # The paper drops a failed UAV from the sum at once. But a UAV that lands, falls or loses its link
  # is still in the air for a while (a silent one hovers until the firmware watchdog cuts its motors
  # at 2 s): the survivors re-form *around* it. It pushes them away (the repulsive side of the same
  # potential) until it is seen on the floor, or, if it cannot be heard, for lost_obstacle_s after
  # its last sample (watchdog 2 s + about 0.3 s fall from 0.5 m + margin).
  avoid_failed_uavs: true
  lost_obstacle_s: 2.6
  fence:                     # every setpoint is clamped into this box (world frame)
    min_m: [-4.0, -4.0, 0.2] # z: the Flow deck's useful floor
    max_m: [8.0, 5.0, 1.5]   # z: a ceiling the Flow deck still ranges well
    margin_m: 0.3            # an estimate this far outside: that UAV lands and is failed
    auto_grow: true          # grow x-y to hold every starting position and, above 8 UAVs, the settled formation

preflight:                   # checked before takeoff; a failing UAV is refused unless forced
  enabled: true
  min_protocol_version: 4    # CRTP platform protocol (cflib needs >= 4; firmware 2024+ reports 6+)
  require_flow_deck: true    # deck.bcFlow2 must be 1
  max_kalman_var_m2: 0.001   # estimator converged: position variance below this (kalman.varZ with a Flow deck, else varX/Y/Z)
  timeout_s: 5.0             # wait this long for the checks to pass
  force: []                  # UAVs flown despite failing checks, e.g. [cf3]

bench:                       # gs bench: link and setpoint checks on the bench, motors off
  duration_s: 5.0            # measuring window [s] (--duration)
  echo_rate_hz: 10.0         # echo requests per UAV [1/s] (radio budget: the bench probes a few UAVs per radio at a time)
  setpoint_rate_hz: 10.0     # zero-thrust round-trip setpoints per UAV [1/s]
  answer_timeout_s: 0.5      # an echo unanswered this long is lost
  max_latency_ms: 10.0       # echo round trip, median (Crazyswarm2 warns above 10 ms)
  max_latency_p99_ms: 50.0   # echo round trip, p99: within one 20 Hz tick
  min_echo_ratio: 0.9        # echo answers / requests (Crazyswarm2: ack rate >= 0.9)
  min_log_rate_ratio: 0.9    # log packets received / expected (Crazyswarm2: receive rate >= 0.9)
  max_roundtrip_ms: 35.0     # setpoint -> ctrltarget, median: echo limit + one 20 ms log period + 5 ms
  max_roundtrip_p99_ms: 50.0 # setpoint -> ctrltarget, p99: in force before the next 20 Hz tick
  min_setpoint_seen_ratio: 0.9  # setpoints read back / sent (as the receive rate)
  preflight: true            # also require the pre-flight checks (preflight: section)

radio:                       # gs fly prints the expected packets per Crazyradio before takeoff
  budget_packets_per_s: 300.0  # up + down per Crazyradio on cflib 0.1.34 (no inline mode); over it: a warning
  link_process: true         # cflib's links run in a child process, so the 20 Hz tick never waits for
                             # cflib's ~3 threads per link to hand back the GIL; false: in gs's process
  start_method: spawn        # how the link process starts: spawn | fork | forkserver | null (the platform's
                             # default: macOS and Windows spawn); spawn copies no thread or socket of gs

metrics:                     # what "converged" means in summary.json
  centroid_tol_m: 0.1        # formation centre within this of the target (x-y)
  rate_tol_m_s: 0.05         # every pairwise distance changing slower than this
  hold_s: 2.0                # ... continuously for this long

sim:
  model: crazyflie           # crazyflie (the firmware's stabilizer, planner, supervisor: docs/firmware-model.md) | ideal (the paper's double integrator)
  seed: 1
  # The next eight keys are the `ideal` model's and the old approximate cascade's; the `crazyflie` model
  # flies the firmware's own controllers (1 kHz ticks) and ignores them (pos_gain_xy_1_s: the ideal
  # model's position follower for `setpoint: position`).
  substep_s: 0.01            # physics step
  world_frame_reset: true    # estimator reset with kalman.initialX/Y/Z = the configured start (world frame)
  est_noise_pos_m: 0.003     # Flow-deck estimate noise (1 sigma per sample)
  est_noise_vel_m_s: 0.01
  est_drift_m_sqrt_s: 0.002  # xy random-walk drift of the estimate
  pos_gain_xy_1_s: 2.0       # firmware PID position loop (pid_xy kp)
  pos_gain_z_1_s: 2.0
  vel_gain_xy_1_s: 6.0       # velocity loop, as a first-order response
  vel_gain_z_1_s: 6.0
  max_vel_xy_m_s: 1.0        # the firmware's xy velocity cap
  max_vel_z_m_s: 1.0
  max_tilt_deg: 20.0
  attitude_tau_s: 0.06       # attitude loop lag
  battery_full_v: 4.15
  battery_empty_v: 3.0
  battery_drain_v_per_min: 0.1   # while the motors run
  watchdog_level_s: 0.5      # firmware: no setpoint for 0.5 s -> level out
  watchdog_cutoff_s: 2.0     # ... 2 s -> motors off, locked
  firmware: "2026.08"        # firmware release emulated: 2026.08 | 2026.04 (protocol 12) | 2025.12 | 2025.09 (10) | 2025.02 (9) | 2024.10 (8)
  platform: cf2              # cf2 (auto-arms) | cf21bl | bolt (arming required before flying)

target:
  source: null               # null: the command's simulated robot; ws://HOST:9090 for rosbridge
  start_pos_m: [0.0, 0.0]
  start_yaw_deg: 0.0
  profile: paper             # a built-in name (paper, gazebo, lab, circle, line, stationary) or [[v, omega, t], ...]
  loop: false                # false: the robot stops at the profile's end
  max_speed_m_s: 0.22        # Turtlebot3 Burger limits
  max_omega_rad_s: 2.84
  stale_hold_s: 0.5          # no fresh odometry for this long: the UAVs hold position (no chasing a frozen target)
  stale_land_s: 3.0          # ... for this long: they land
  # --- rosbridge client (target.source: ws://HOST:9090; see README "Target odometry") ---
  topic: /odom               # nav_msgs/Odometry topic (with a namespace e.g. /tb3_0/odom)
  odom_type: nav_msgs/Odometry  # this spelling works on ROS 1 and ROS 2 rosbridge
  odom_origin_in_world: null # [x_m, y_m, yaw_deg] of the robot's odom frame in the world;
                             # null: [start_pos_m, start_yaw_deg] (odometry was reset at the start pose)
  twist_frame: body          # body: twist in child_frame_id (nav_msgs convention, TB3) | odom (broken drivers)
  drive: cmd_vel             # cmd_vel: start() streams `profile` on cmd_vel_topic, zero on close (the
                             # paper's lab) | none: never publish (someone else drives the robot)
  cmd_vel_topic: /cmd_vel
  cmd_vel_type: geometry_msgs/Twist  # Twist (ROS 1, Humble) | geometry_msgs/TwistStamped (Jazzy TB3)
  cmd_vel_rate_hz: 10.0      # the ROS 2 TB3 holds the last command forever: resend often, zero on stop
  connect_timeout_s: 3.0     # opening a ws:// source fails if the bridge does not answer by then
  estimator:                 # target p, v, a at the tick time (benchmark: tools/bench_target.py)
    method: unicycle         # unicycle (v' from an alpha-beta filter + centripetal v*omega) | centripetal
                             # (v*omega only) | fd_vel_avg | fd_vel | fd_pos (finite differences, for comparison)
    pair_average: true       # average each twist with the previous one (cancels the TB3 +-20 % beat)
    alpha: 0.5               # alpha-beta filter on forward speed: speed gain [0..1]
    beta: 0.05               # ... acceleration gain [0..1]
    max_extrapolate_s: 0.25  # a query advances the newest sample along its arc by at most this
    gap_reset_s: 0.5         # stamps further apart than this: restart the derivative filters
    clock_jump_s: 0.5        # robot clock steps beyond this: reset the station/robot clock sync
    clock_sync_window: 100   # samples in the sliding minimum of (receive time - stamp)
  sim_server:                # simulated Turtlebot3 behind a rosbridge v2 websocket (gs mock; gs fly without source)
    host: 127.0.0.1          # loopback only unless you mean it
    port: 9090               # ws://host:port (rosbridge's default); 0: an ephemeral port
    flavor: ros2             # ros2 (stamp sec/nanosec) | ros1 (secs/nsecs + header.seq)
    noise: tb3               # tb3 (encoder ticks, 20/50 ms read beat, IMU yaw drift, slip, Wi-Fi latency) | ideal
    odom_rate_hz: 20.0       # /odom rate (ROS 2 TB3: 20, ROS 1 TB3 and Gazebo: 30)
    extra_latency_ms: 0.0    # added to the preset's network latency
    clock_offset_s: 0.0      # robot clock minus station wall clock (an RPi without RTC can be far off)
    drive: cmd_vel           # cmd_vel: stand still until /cmd_vel (like a real robot) | profile: play
                             # `profile` from the server's start | idle: never move
    cmd_vel_timeout_s: 0.0   # stop after this long without /cmd_vel; 0: hold forever (ROS 2 TB3; ROS 1: 0.5)
    events: []               # timed faults, t_s after the first /cmd_vel (or the profile start):
                             # [{t_s: 10, fault: stall, value: 2.0}]; faults: stall (s without /odom),
                             # disconnect (drop clients, refuse for value s), clock_jump (s added to stamps),
                             # reorder (swap the next value pairs), malformed (send value bad frames)

mock:                        # simulated Crazyflies served over CRTP (gs mock; gs fly without radio URIs)
  host: 127.0.0.1            # loopback only unless you mean it
  base_port: 19850           # UAV k (0-based) listens on udp://host:base_port+k; 0: any free ports
  process_min_uavs: 20       # this many simulated UAVs or more run in a child process (off gs's GIL); 0: always
  faults:                    # for every simulated UAV
    loss: 0.0                # probability a packet is dropped (each way)
    latency_ms: 0.0          # extra one-way latency
    silent: false            # the link goes silent
    refuse: false            # the link refuses to connect
    battery_drain_v_per_min: 0.0
    motor_failure: false
    drift_m_s: 0.0           # extra xy estimator drift speed [m/s] while flying (fixed random direction per UAV)
    land: false              # the UAV lands by itself (ignores streamed setpoints from then on)
    flow_deck_missing: false # deck.bcFlow2 reads 0: the pre-flight check refuses takeoff
    estimate_nan: false      # the state estimate turns NaN (estimator failure)
    flyaway_m_s: 0.0         # the UAV ignores setpoints and flies off at this speed (a Flow-deck flyaway)
  uavs: {}                   # per-UAV overrides, e.g. {cf2: {faults: {loss: 0.2}}}
  events: []                 # timed faults, e.g. [{t_s: 10, uav: cf2, fault: silent, value: true}]

recording:                   # the flight log DIR/log.mcap (MCAP, protobuf; opens in Foxglove and Rerun)
  enabled: true
  compression: zstd          # zstd | lz4 | none (per chunk)
  chunk_size_bytes: 1048576  # [bytes, uncompressed] a chunk (and a block of ticks in /gs/tick) is closed at this size ...
  flush_interval_s: 1.0      # [s] ... or after this long: a killed run loses at most this much
  queue_max_records: 1200    # [records] writer-thread backlog (60 s at 20 Hz); beyond it records are dropped, never the tick delayed
  viewer_topics: true        # also write Foxglove poses, /tf, scene and per-UAV status (false: only what gs replay needs)
  viewer_rate_hz: 10.0       # [Hz] ... at most this often: smooth in 3-D; every tick's data is in /gs/tick regardless

replay:
  filter_order: 4            # Butterworth low-pass order (zero phase: applied forward and back)
  cutoff_hz: 5.0             # the paper: 5 Hz on 20 Hz data

viz:                         # live views (--viz)
  foxglove:                  # --viz foxglove[:HOST:PORT], gs replay LOG --foxglove: the Foxglove WebSocket server
    host: 127.0.0.1          # loopback only unless you mean it (from another laptop: ssh -L 8765:127.0.0.1:8765)
    port: 8765               # Foxglove's default; 0: any free port (printed)
    rate_hz: 20.0            # [Hz] poses, /tf, scene and status at most this often (mission time; the log's are at recording.viewer_rate_hz)
    queue_max_records: 100   # [records] gs fly: ticks + events waiting for the publisher thread; beyond it frames are dropped, never the tick delayed
    backlog: 1024            # [messages] per client, queued by the server; a client that does not read loses the oldest
    batch_ticks: 1           # [ticks] gs fly: encoded and sent together (each batch costs about as much as one tick; the first waits batch_ticks-1 periods)
    speed: 1.0               # gs sim / gs replay: stream at this factor of the run's own pace (0: as fast as possible)
    wait_for_client: true    # gs sim / gs replay: start the stream when the first client subscribes (then serve until it ends or Ctrl-C)
