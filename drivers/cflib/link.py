"""The cflib driver in this process: `CflibSwarmLink`, a `SwarmLink` over one
`cflib.crazyflie.Crazyflie` per UAV (`radio://`, `usb://`, `udp://`). drivers/cflib/factory.py
chooses it or the link process (drivers/cflib/linkproc.py), which runs one in a child.

Connect (all UAVs at once, no thread per UAV: cflib's `open_link` only starts the exchange; the
stages are in drivers/cflib/bringup.py): the Crazyradios the URIs need, listed first (a missing
one is said once, drivers/cflib/radios.py) → TOC download through a TOC cache
(`~/.cache/gs/cflib-toc`, else a temp dir) → all param values read ("fully connected") → the onboard
controller (`stabilizer.controller` from `controller.onboard`, read back) and the estimator in the
WORLD frame at the configured start → two log blocks (`stateEstimate.x/y/z/vx/vy/vz`, 6 floats = 24
of the 26 bytes a block may carry, every 50 ms; `pm.vbat`, `pm.state`, `supervisor.info`,
`kalman.varX/Y/Z`, 19 bytes, every 200 ms) → the first state sample. A UAV that fails any step or
misses the deadline is reported (name → reason) and closed in the background; it never blocks the
others. Because the estimate is put in the world frame at reset, nothing downstream converts
frames; a UAV must stand still at its configured start when `connect` runs.

Per tick, callbacks from cflib's threads only write each UAV's latest-value mailbox, stamped with
the clock on arrival; `read` freezes them into one `SwarmSnapshot`; `send` hands one setpoint per
UAV to the link's sender (drivers/cflib/sender.py): at once on udp (never blocks), latest-wins on
the link's own thread on a radio, whose cflib `send_packet` can wait up to 2 s. Units are
converted in drivers/cflib/units.py only.

Link health: cflib's per-link latency ping threads are replaced by one keepalive thread
(drivers/cflib/keepalive.py); the radio's link quality and RSSI stay on (`health()`). cflib's radio
driver reports a lost link after 100 unacked exchanges (connection_lost); its udp driver never
notices a silent peer. Either way `gs` itself watches the age of each estimate
(`SwarmSnapshot.stamp_s`, and `health()["estimate_age_s"]`).

Pre-flight facts (`preflight_info`) come from what connecting already read and the status
mailbox, so the mission may ask every tick: protocol version (cflib's platform query at connect),
Flow deck (the param `deck.bcFlow2`, read once at connect, as the firmware sets it at boot),
battery, the POSITION variances the estimator check judges (kalman.varZ alone with a Flow deck:
its ToF observes z, x and y are never observed and their variance runs to the filter's cap; else
varX/Y/Z; kalman.varPX/PY/PZ are body-frame velocity variances, below any threshold right after a
reset), the supervisor's can-fly bit (or sys.canfly before 2023.06), the estimate's age. Bench
measurements (`bench_probe`, motors off) are drivers/cflib/bench_probe.py.

Takeoff arms first where the platform requires it; takeoff and land are watched for the
high-level commander's answer and retried when refused (drivers/cflib/highlevel.py, which also
gives the handover order: land, then notify-setpoint-stop). Takeover for `inject_fault(name, LAND)`
(works on real hardware): the driver drops the mission's setpoints for that UAV from then on and
lands it. `MOTORS` and `LINK` go to the run's fault injector (drivers/cflib/settings.py) and raise
NotSupportedError without one. `close()` closes every link. cflib's close_link then queues a
zero-thrust setpoint, but may close the link before it is sent: it is no way to stop motors. Land
first; the supervisor's commander watchdog levels a Crazyflie that hears no setpoint for 0.5 s and
stops its motors after 2 s (firmware supervisor.c).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterable, Mapping

import numpy as np

from groundstation.core.errors import LinkError
from groundstation.core.scheduler import arrival_phase_s, phase_restarts
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind, SwarmSnapshot
from gs_drivers.cflib import highlevel as hl
from gs_drivers.cflib.bench_probe import ProbeTiming, bench_probe
from gs_drivers.cflib.bringup import attach_link_callbacks, bring_up, start_logging
from gs_drivers.cflib.keepalive import Keepalive
from gs_drivers.cflib.latency import LatencyStats
from gs_drivers.cflib.mailboxes import Uav, snapshot_from_mailboxes
from gs_drivers.cflib.radios import check_radios
from gs_drivers.cflib.sender import InlineSender, LinkSender, needs_sender_thread
from gs_drivers.cflib.settings import FaultInjector, LinkSettings, inject_hardware_fault
from gs_drivers.cflib.units import full_state_rates_arg_from_rad_s, hl_yaw_rad_from_deg, quat_xyzw_from_yaw_deg
from gs_drivers.cflib.wire import (
    EMERGENCY_STOP_REPEATS,
    SB_CAN_FLY,
    STATE_LOG_PERIOD_MS,
    close_links,
    init_cflib,
    toc_cache_dir,
)

log = logging.getLogger(__name__)

ALIGN_WINDOW_S = 0.4  # state arrivals watched before judging the log blocks' phases (8 samples)
ALIGN_ATTEMPTS = 3
ALIGN_TOL_S = 0.002  # a stream this close to the reference phase is in step


class CflibSwarmLink:
    """`SwarmLink` over cflib (see the module docstring for the connect sequence and frames)."""

    def __init__(
        self, uris: Mapping[str, str], settings: LinkSettings, clock, faults: FaultInjector | None = None, mirror=None
    ):
        """`faults`: the run's fault injector for `motors` and `link` faults (None: they raise
        NotSupportedError). `mirror`: an object whose `state(i, row)` and `status(i, row)` are called
        from cflib's threads with each new mailbox value of UAV i (the link process copies them to
        shared memory)."""
        self.names = tuple(uris)
        self._mirror = mirror
        self._settings = settings
        self._faults = faults
        self._clock = clock
        self._uavs: list[Uav] = []
        for name, uri in uris.items():
            if name not in settings.starts:
                raise LinkError(f"uavs.{name}: {uri!r} has no entry in the config (initial position needed)")
            s = settings.starts[name]
            u = Uav(name, uri, tuple(s.initial_pos_m), s.initial_yaw_deg)
            u.onboard_controller = settings.onboard_controller
            u.sender = InlineSender()
            self._uavs.append(u)
        self._by_name = {u.name: u for u in self._uavs}
        self._keepalive = Keepalive(self._uavs)
        self._closed = False
        self._index = {u.name: i for i, u in enumerate(self._uavs)}
        self._read_stamps: np.ndarray | None = None  # state stamps of the last read(), for latency_stats
        self._sent_s = math.nan  # when the tick sent the next batch, if it ran elsewhere (the link process)
        self._latency = LatencyStats()  # drivers/cflib/latency.py: the whole run, fixed memory

    # --- connect --------------------------------------------------------------------------------

    def connect(self, timeout_s: float) -> dict[str, str | None]:
        init_cflib()
        from cflib.crazyflie import Crazyflie

        deadline = time.monotonic() + timeout_s
        cache = toc_cache_dir()
        no_radio = check_radios({u.name: u.uri for u in self._uavs})  # raises LinkError if no UAV has one
        for u in self._uavs:
            if u.name in no_radio:
                u.error = no_radio[u.name]
                continue
            u.cf = Crazyflie(rw_cache=cache)
            attach_link_callbacks(u)
            self._attach_extras(u)
            u.cf.open_link(u.uri)
        opened = [u for u in self._uavs if u.cf is not None]
        clock_now, mirror = self._clock.now, self._mirror
        bring_up(opened, deadline, lambda u: start_logging(u, clock_now, mirror, self._index[u.name]))
        result = {}
        failed = []
        for u in self._uavs:
            if u.error is None:
                u.ready = True
                result[u.name] = None
            else:
                result[u.name] = u.error
                if u.cf is not None:
                    failed.append(u)
                log.warning("%s (%s): not connected: %s", u.name, u.uri, u.error)
        if failed:
            threading.Thread(
                target=close_links, args=([u.cf for u in failed],), name="gs-cflib-close-failed", daemon=True
            ).start()
        for u in self._uavs:
            if u.ready and needs_sender_thread(u.uri):
                u.sender = LinkSender(u.name)
        if any(u.ready for u in self._uavs) and not self._keepalive.started:
            self._keepalive.start()
        threading.Thread(target=self._align_state_logs, name="gs-cflib-align-logs", daemon=True).start()
        return result

    def _align_state_logs(self) -> None:
        """Restart every UAV's state log block in one burst, so that their estimates arrive in step and
        one tick can come just after all of them (the scheduler's phase lock,
        groundstation/core/scheduler.py). A Crazyflie runs each block on its own timer from the
        block's start (firmware log.c: a FreeRTOS timer per block, restarted by a start command), and
        connecting starts them one UAV at a time. Runs once after connect, in the background (a
        restart costs one sample at most); checked, and tried again a few times, then it says which
        UAVs stay out of step."""
        uavs = [u for u in self._uavs if u.ready and any(c.name == "gs_state" for c in u.log_configs)]
        if len(uavs) < 2:
            return
        period = STATE_LOG_PERIOD_MS * 1e-3
        restart = np.zeros(len(uavs), bool)
        for attempt in range(ALIGN_ATTEMPTS + 1):
            time.sleep(ALIGN_WINDOW_S)
            if self._closed:
                return
            phases = np.array([arrival_phase_s(np.array(u.state_stamps), period) for u in uavs])
            _, restart = phase_restarts(phases, period, ALIGN_TOL_S)
            if attempt > 0 and not restart.any():
                log.info("state log blocks of %d UAVs in step", len(uavs))
                return
            if attempt == ALIGN_ATTEMPTS:
                break
            confs = [next(c for c in u.log_configs if c.name == "gs_state") for u in uavs]
            for u in uavs:
                u.state_stamps.clear()
            for c in confs:
                c.start()  # restarts the block's timer
        log.warning(
            "state log blocks of %s not in step with the others after %d restarts: their estimates wait longer",
            ", ".join(u.name for u, r in zip(uavs, restart) if r),
            ALIGN_ATTEMPTS,
        )

    @staticmethod
    def _attach_extras(u: Uav) -> None:
        """The high-level commander's answers, and the radio's link quality and RSSI (kept: the
        keepalive stops only cflib's latency pings, see wire.stop_latency_pings)."""
        hl.attach_replies(u)
        stats = u.cf.link_statistics
        stats.link_quality_updated.add_callback(lambda q, u=u: setattr(u, "link_quality", float(q)))
        stats.uplink_rssi_updated.add_callback(lambda r, u=u: setattr(u, "uplink_rssi", float(r)))

    # --- the tick path ------------------------------------------------------------------------------

    def read(self, t_s: float) -> SwarmSnapshot:
        uavs = self._uavs
        st = np.array([u.state for u in uavs], float).reshape(-1, 7)
        ss = np.array([u.status for u in uavs], float).reshape(-1, 7)
        snap = snapshot_from_mailboxes(t_s, self.names, st, ss)
        self._read_stamps = snap.stamp_s
        return snap

    def note_state_stamps(self, stamps_s: np.ndarray, sent_s: float = math.nan) -> None:
        """The estimate stamps the next `send` was computed from, and when the tick sent it, when the
        tick ran elsewhere (the link process: drivers/cflib/linkproc.py); what latency_stats measures."""
        self._read_stamps = stamps_s
        self._sent_s = sent_s

    def send(self, batch: SetpointBatch) -> None:
        """One setpoint per UAV to its link's sender: at once on a udp link, else latest-wins on the
        link's own thread (drivers/cflib/sender.py), so a radio link that blocks never holds the caller."""
        taken_s = self._clock.now()
        pos = batch.pos_m.tolist()
        yaw = batch.yaw_deg.tolist()
        by_name = self._by_name
        full = batch.kind is SetpointKind.FULL_STATE
        if full:
            _check_fits_full_state(batch)
            vel = batch.vel_m_s.tolist()
            acc = batch.acc_m_s2.tolist()
        sent: list[int] = []
        for j, name in enumerate(batch.names):
            u = by_name[name]
            if not u.ready or u.taken_over:
                continue
            c = u.cf.commander
            if full:
                args = (
                    pos[j],
                    vel[j],
                    acc[j],
                    quat_xyzw_from_yaw_deg(yaw[j]),
                    0.0,
                    0.0,
                    full_state_rates_arg_from_rad_s(0.0),
                )
                u.sender.setpoint(lambda c=c, a=args: c.send_full_state_setpoint(*a))
            else:
                x, y, z = pos[j]
                u.sender.setpoint(lambda c=c, a=(x, y, z, yaw[j]): c.send_position_setpoint(*a))  # yaw in degrees
            u.setpoints_sent += 1
            sent.append(j)
        if sent and self._read_stamps is not None:
            idx = [self._index[batch.names[j]] for j in sent]
            sent_s = taken_s if math.isnan(self._sent_s) else self._sent_s
            self._latency.note(self._read_stamps[idx], sent_s, taken_s, self._clock.now())

    def latency_stats(self) -> dict[str, float]:
        """State-to-setpoint latency inside gs over the run (since the last reset): per setpoint, its
        estimate's arrival to the tick's setpoints handed to cflib, and each hop on its way
        (drivers/cflib/latency.py): samples, p50_ms, p99_ms, max_ms, tick_/hop_/cflib_p50_ms/p99_ms."""
        return self._latency.stats()

    def reset_latency_stats(self) -> None:
        self._latency.reset()

    # --- high-level commands ----------------------------------------------------------------------

    def _ready(self, names: Iterable[str]) -> list[Uav]:
        return [self._by_name[n] for n in names if self._by_name[n].ready]

    def takeoff(self, names: Iterable[str], height_m: float, duration_s: float) -> None:
        """Arm where the platform requires it, then the high-level takeoff, its answer watched and a
        refusal retried (drivers/cflib/highlevel.py)."""
        for u in self._ready(names):
            if u.taken_over:
                continue
            arm, refused = hl.arming_needed(u)
            if refused:
                log.error("%s: takeoff not sent: %s", u.name, refused)
                continue
            cf, post = u.cf, u.sender.command
            post(cf.commander.send_notify_setpoint_stop)  # harmless if it never streamed
            if arm:
                log.info("%s: arming (the platform requires it)", u.name)
                post(lambda cf=cf: cf.supervisor.send_arming_request(True))
                u.armed_by_gs = True
            yaw = hl_yaw_rad_from_deg(u.initial_yaw_deg)
            send = lambda cf=cf, h=height_m, d=duration_s, yaw=yaw: cf.high_level_commander.takeoff(h, d, yaw=yaw)  # noqa: E731
            hl.start_command(u, hl.HL_TAKEOFF_2, send, post)

    def _land(self, u: Uav, duration_s: float) -> None:
        """Streaming -> planner in the firmware's order (drivers/cflib/highlevel.py): the land first
        (the last streamed setpoint still holds meanwhile), then notify-setpoint-stop hands over."""
        hl.cancel_all(u)
        cf, post = u.cf, u.sender.command
        z = u.initial_pos_m[2]
        send = lambda cf=cf, z=z, d=duration_s: cf.high_level_commander.land(z, d, yaw=None)  # noqa: E731
        hl.start_command(u, hl.HL_LAND_2, send, post)
        post(cf.commander.send_notify_setpoint_stop)

    def land(self, names: Iterable[str], duration_s: float) -> None:
        for u in self._ready(names):
            if not u.taken_over:
                self._land(u, duration_s)

    def stop(self, names: Iterable[str]) -> None:
        """Planner stopped (its null setpoint: motors off); disarms what gs armed."""
        for u in self._ready(names):
            hl.cancel_all(u)
            cf, post = u.cf, u.sender.command
            post(cf.commander.send_notify_setpoint_stop)
            post(cf.high_level_commander.stop)
            if u.armed_by_gs:
                post(lambda cf=cf: cf.supervisor.send_arming_request(False))
                u.armed_by_gs = False
                log.info("%s: disarmed", u.name)

    def emergency_stop(self, names: Iterable[str]) -> None:
        """Ahead of anything waiting on each link (LinkSender.urgent), repeated against packet loss."""
        for u in self._ready(names):
            hl.cancel_all(u)
            estop = u.cf.supervisor.send_emergency_stop
            u.sender.urgent(estop)
            for _ in range(EMERGENCY_STOP_REPEATS - 1):
                u.sender.command(estop)

    def inject_fault(self, name: str, mode: FailMode) -> None:
        u = self._by_name[name]
        if mode is FailMode.LAND:
            u.taken_over = True
            if u.ready:
                self._land(u, self._settings.land_duration_s)
            log.info("%s: fault 'land': the driver took it over and lands it", name)
            return
        inject_hardware_fault(self._faults, name, u.uri, mode)

    # --- pre-flight facts and bench measurements ------------------------------------------------

    def preflight_info(self, names: Iterable[str]) -> dict[str, dict]:
        """Facts for `groundstation.core.safety.preflight_checks`, per UAV; never blocks (see module doc)."""
        now = self._clock.now()
        out: dict[str, dict] = {}
        for name in names:
            u = self._by_name[name]
            if not u.ready or u.lost is not None:
                out[name] = {"connected": False, "reason": u.lost or u.error or "not connected"}
                continue
            vbat, _, info, vx, vy, vz, status_stamp = u.status
            have_status = math.isfinite(status_stamp)
            flow = _flow_deck_present(u.cf)
            out[name] = {
                "connected": True,
                "protocol_version": u.cf.platform.get_protocol_version(),
                "flow_deck": flow,
                "battery_v": float(vbat) if have_status else None,
                "kalman_var_m2": _observed_variances(u, flow, (vx, vy, vz)) if have_status else None,
                "kalman_var_source": u.variance_kind,
                "can_fly": bool((int(info) >> SB_CAN_FLY) & 1) if have_status and info >= 0 else None,
                "supervisor_source": u.supervisor_source,
                "estimate_age_s": now - u.state[6],
            }
        return out

    def bench_probe(self, names: Iterable[str], duration_s: float, **timing) -> dict[str, dict]:
        """Measure each UAV's link for `duration_s`, motors off (drivers/cflib/bench_probe.py); `timing`:
        the fields of ProbeTiming (echo_hz, setpoint_hz, answer_timeout_s, start_timeout_s)."""
        ready = self._ready(names)
        not_ready = [n for n in names if not self._by_name[n].ready]
        return bench_probe(ready, not_ready, self._clock, duration_s, ProbeTiming(**timing))

    def health(self) -> dict[str, dict[str, float]]:
        now = self._clock.now()
        out = {}
        for u in self._uavs:
            rtts = list(u.echo_rtt_s)
            latency = float(np.percentile(rtts, 95)) * 1e3 if rtts else math.nan
            out[u.name] = {
                "connected": float(u.ready and u.lost is None),
                "estimate_age_s": now - u.state[6],
                "status_age_s": now - u.status[6],
                "setpoints_sent": float(u.setpoints_sent),
                "state_packets": float(u.state_rx),
                "status_packets": float(u.status_rx),
                "latency_p95_ms": float(latency),
                "taken_over": float(u.taken_over),
                "battery_v": float(u.status[0]),
                "link_quality_pct": u.link_quality,
                "uplink_rssi_dbm": u.uplink_rssi,
                "setpoints_replaced": float(u.sender.replaced),
            }
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._keepalive.stop()
        ready = [u for u in self._uavs if u.ready]
        for u in ready:
            hl.cancel_all(u)
        _close_senders([u.sender for u in ready])
        for u in self._uavs:
            u.ready = False
        close_links([u.cf for u in ready])


def _flow_deck_present(cf) -> bool | None:
    """deck.bcFlow2 == 1, from the values cflib read at connect; False if the firmware has no such param."""
    try:
        return int(float(cf.param.get_value("deck.bcFlow2", timeout=0.1))) == 1
    except KeyError:
        return False
    except (ValueError, TypeError) as exc:
        log.warning("deck.bcFlow2: unreadable value (%s)", exc)
        return None


FULL_STATE_LIMIT = 32.767  # cflib packs full-state position, velocity and acceleration as int16 milli-units


def _check_fits_full_state(batch: SetpointBatch) -> None:
    """LinkError for a value cflib's full-state packet cannot carry (checked here: a link's sender
    thread would only log it)."""
    for what, a, unit in (("pos", batch.pos_m, "m"), ("vel", batch.vel_m_s, "m/s"), ("acc", batch.acc_m_s2, "m/s²")):
        bad = ~(np.abs(a) <= FULL_STATE_LIMIT).all(axis=1)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise LinkError(
                f"setpoint for {batch.names[j]} does not fit cflib's packet "
                f"(|{what}| <= {FULL_STATE_LIMIT} {unit}): {what} {a[j].tolist()} {unit}"
            )


def _observed_variances(u: Uav, flow_deck: bool | None, var: tuple) -> list[float]:
    """The variances the estimator check judges: kalman.varZ alone with a Flow deck (its ToF observes
    z; x and y are never observed, their variance grows to the filter's cap of 100 m² and says
    nothing), else varX, varY, varZ. On a firmware without varX/Y/Z: the velocity variances."""
    vals = [float(v) for v in var]
    if u.variance_kind == "position" and flow_deck:
        return vals[2:]
    return vals


def _close_senders(senders: list) -> None:
    """Each sender finishes what waits (at most cflib's 2 s send timeout), side by side."""
    threads = [threading.Thread(target=s.close, name="gs-close-sender", daemon=True) for s in senders]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
