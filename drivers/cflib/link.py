"""The cflib driver in this process: `CflibSwarmLink`, a `SwarmLink` over one
`cflib.crazyflie.Crazyflie` per UAV (`radio://`, `usb://`, `udp://`). drivers/cflib/factory.py
chooses it or the link process (drivers/cflib/linkproc.py), which runs one in a child.

Connect (all UAVs at once, no thread per UAV: cflib's `open_link` only starts the exchange; the
stages are in drivers/cflib/bringup.py): TOC download through a TOC cache (`~/.cache/gs/cflib-toc`,
else a temp dir) → all param values read ("fully connected") → estimator in the WORLD frame at the
configured start → two log blocks (`stateEstimate.x/y/z/vx/vy/vz`, 6 floats = 24 of the 26 bytes a
block may carry, every 50 ms; `pm.vbat`, `pm.state`, `supervisor.info`, `kalman.varPX/PY/PZ`, 19
bytes, every 200 ms, so the 20 Hz path stays one 24-byte packet) → the first state sample. A UAV
that fails any step or misses the deadline is reported (name → reason) and closed in the
background; it never blocks the others. Because the estimate is put in the world frame at reset,
nothing downstream converts frames; a UAV must stand still at its configured start when `connect` runs.

Per tick, callbacks from cflib's threads only write each UAV's latest-value mailbox, stamped with
the clock on arrival; `read` freezes them into one `SwarmSnapshot`; `send` hands one setpoint per
UAV to cflib from the caller's thread. Units are converted in drivers/cflib/units.py only.

Link health: cflib's per-link latency ping threads are replaced by one keepalive thread
(drivers/cflib/keepalive.py). cflib does not notice a silent UDP peer, so `gs` itself watches the
age of each estimate (`SwarmSnapshot.stamp_s`, and `health()["estimate_age_s"]`).

Pre-flight facts (`preflight_info`) come from what connecting already read and the status
mailbox, so the mission may ask every tick: protocol version (cflib's platform query at connect),
Flow deck (the param `deck.bcFlow2`, read once at connect, as the firmware sets it at boot),
battery, Kalman variances, the supervisor's can-fly bit, the estimate's age. Bench measurements
(`bench_probe`, motors off) are drivers/cflib/bench_probe.py.

Takeover for `inject_fault(name, LAND)` (works on real hardware): the driver drops the mission's
setpoints for that UAV from then on and lands it (notify-setpoint-stop, then HL land). `MOTORS`
and `LINK` go to the run's fault injector (drivers/cflib/settings.py) and raise NotSupportedError
without one. `close()` closes every link; cflib then sends a zero-thrust setpoint, which stops the
motors: land first.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Iterable, Mapping

import numpy as np

from groundstation.core.errors import LinkError
from groundstation.core.types import FailMode, SetpointBatch, SetpointKind, SwarmSnapshot
from gs_drivers.cflib.bench_probe import ProbeTiming, bench_probe
from gs_drivers.cflib.bringup import attach_link_callbacks, bring_up, start_logging
from gs_drivers.cflib.keepalive import Keepalive
from gs_drivers.cflib.mailboxes import Uav, snapshot_from_mailboxes
from gs_drivers.cflib.settings import FaultInjector, LinkSettings, inject_hardware_fault
from gs_drivers.cflib.units import full_state_rates_arg_from_rad_s, hl_yaw_rad_from_deg, quat_xyzw_from_yaw_deg
from gs_drivers.cflib.wire import EMERGENCY_STOP_REPEATS, SB_CAN_FLY, close_links, init_cflib, toc_cache_dir

log = logging.getLogger(__name__)

LATENCY_RING_TICKS = 1200  # state-to-setpoint latencies kept for latency_stats(): 60 s at 20 Hz, fixed memory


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
            self._uavs.append(Uav(name, uri, tuple(s.initial_pos_m), s.initial_yaw_deg))
        self._by_name = {u.name: u for u in self._uavs}
        self._keepalive = Keepalive(self._uavs)
        self._closed = False
        self._index = {u.name: i for i, u in enumerate(self._uavs)}
        self._read_stamps: np.ndarray | None = None  # state stamps of the last read(), for latency_stats
        self._latency_ring = np.full((LATENCY_RING_TICKS, len(self._uavs)), np.nan)
        self._latency_ticks = 0

    # --- connect --------------------------------------------------------------------------------

    def connect(self, timeout_s: float) -> dict[str, str | None]:
        init_cflib()
        from cflib.crazyflie import Crazyflie

        deadline = time.monotonic() + timeout_s
        cache = toc_cache_dir()
        for u in self._uavs:
            u.cf = Crazyflie(rw_cache=cache)
            attach_link_callbacks(u)
            u.cf.open_link(u.uri)
        clock_now, mirror = self._clock.now, self._mirror
        bring_up(self._uavs, deadline, lambda u: start_logging(u, clock_now, mirror, self._index[u.name]))
        result = {}
        failed = []
        for u in self._uavs:
            if u.error is None:
                u.ready = True
                result[u.name] = None
            else:
                result[u.name] = u.error
                failed.append(u)
                log.warning("%s (%s): not connected: %s", u.name, u.uri, u.error)
        if failed:
            threading.Thread(
                target=close_links, args=([u.cf for u in failed],), name="gs-cflib-close-failed", daemon=True
            ).start()
        if any(u.ready for u in self._uavs) and not self._keepalive.started:
            self._keepalive.start()
        return result

    # --- the tick path ------------------------------------------------------------------------------

    def read(self, t_s: float) -> SwarmSnapshot:
        uavs = self._uavs
        st = np.array([u.state for u in uavs], float).reshape(-1, 7)
        ss = np.array([u.status for u in uavs], float).reshape(-1, 7)
        snap = snapshot_from_mailboxes(t_s, self.names, st, ss)
        self._read_stamps = snap.stamp_s
        return snap

    def note_state_stamps(self, stamps_s: np.ndarray) -> None:
        """The estimate stamps the next `send` was computed from, when `read` ran elsewhere (the link
        process: drivers/cflib/linkproc.py); what latency_stats measures from."""
        self._read_stamps = stamps_s

    def send(self, batch: SetpointBatch) -> None:
        pos = batch.pos_m.tolist()
        yaw = batch.yaw_deg.tolist()
        by_name = self._by_name
        sent: list[int] = []
        try:
            if batch.kind is SetpointKind.FULL_STATE:
                vel = batch.vel_m_s.tolist()
                acc = batch.acc_m_s2.tolist()
                for j, name in enumerate(batch.names):
                    u = by_name[name]
                    if u.ready and not u.taken_over:
                        u.cf.commander.send_full_state_setpoint(
                            pos[j],
                            vel[j],
                            acc[j],
                            quat_xyzw_from_yaw_deg(yaw[j]),
                            0.0,
                            0.0,
                            full_state_rates_arg_from_rad_s(0.0),
                        )
                        u.setpoints_sent += 1
                        sent.append(j)
            else:
                for j, name in enumerate(batch.names):
                    u = by_name[name]
                    if u.ready and not u.taken_over:
                        x, y, z = pos[j]
                        u.cf.commander.send_position_setpoint(x, y, z, yaw[j])  # yaw in degrees
                        u.setpoints_sent += 1
                        sent.append(j)
        except struct.error as exc:
            raise LinkError(f"setpoint for {name} does not fit cflib's packet ({exc}): pos {pos[j]} m") from None
        if sent and self._read_stamps is not None:
            self._note_latency([self._index[batch.names[j]] for j in sent])

    def _note_latency(self, idx: list[int]) -> None:
        """State received (stamp of the snapshot's estimate) -> every setpoint of this tick handed to cflib."""
        row = self._latency_ring[self._latency_ticks % LATENCY_RING_TICKS]
        row.fill(np.nan)
        row[idx] = self._clock.now() - self._read_stamps[idx]
        self._latency_ticks += 1

    def latency_stats(self) -> dict[str, float]:
        """State-to-setpoint latency inside gs over the last LATENCY_RING_TICKS sends: the age of the
        estimate each setpoint was computed from when the tick's last setpoint was handed to cflib."""
        ring = self._latency_ring[: min(self._latency_ticks, LATENCY_RING_TICKS)]
        lat = ring[np.isfinite(ring)]
        if not len(lat):
            return {"samples": 0, "p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan}
        p50, p99 = np.percentile(lat, [50, 99]) * 1e3
        return {"samples": int(len(lat)), "p50_ms": float(p50), "p99_ms": float(p99), "max_ms": float(lat.max() * 1e3)}

    def reset_latency_stats(self) -> None:
        self._latency_ring.fill(np.nan)
        self._latency_ticks = 0

    # --- high-level commands ----------------------------------------------------------------------

    def _ready(self, names: Iterable[str]) -> list[Uav]:
        return [self._by_name[n] for n in names if self._by_name[n].ready]

    def takeoff(self, names: Iterable[str], height_m: float, duration_s: float) -> None:
        for u in self._ready(names):
            if u.taken_over:
                continue
            u.cf.commander.send_notify_setpoint_stop()  # harmless if it never streamed
            u.cf.high_level_commander.takeoff(height_m, duration_s, yaw=hl_yaw_rad_from_deg(u.initial_yaw_deg))

    def _land(self, u: Uav, duration_s: float) -> None:
        # Streaming → HL: notify-setpoint-stop, then an HL command at once (else the HL outputs motors-off).
        u.cf.commander.send_notify_setpoint_stop()
        u.cf.high_level_commander.land(u.initial_pos_m[2], duration_s, yaw=None)

    def land(self, names: Iterable[str], duration_s: float) -> None:
        for u in self._ready(names):
            if not u.taken_over:
                self._land(u, duration_s)

    def stop(self, names: Iterable[str]) -> None:
        for u in self._ready(names):
            u.cf.commander.send_notify_setpoint_stop()
            u.cf.high_level_commander.stop()

    def emergency_stop(self, names: Iterable[str]) -> None:
        for _ in range(EMERGENCY_STOP_REPEATS):
            for u in self._ready(names):
                u.cf.supervisor.send_emergency_stop()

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
            out[name] = {
                "connected": True,
                "protocol_version": u.cf.platform.get_protocol_version(),
                "flow_deck": _flow_deck_present(u.cf),
                "battery_v": float(vbat) if have_status else None,
                "kalman_var_m2": [float(vx), float(vy), float(vz)] if have_status else None,
                "can_fly": bool((int(info) >> SB_CAN_FLY) & 1) if have_status else None,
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
            }
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._keepalive.stop()
        cfs = [u.cf for u in self._uavs if u.ready]
        for u in self._uavs:
            u.ready = False
        close_links(cfs)


def _flow_deck_present(cf) -> bool | None:
    """deck.bcFlow2 == 1, from the values cflib read at connect; False if the firmware has no such param."""
    try:
        return int(float(cf.param.get_value("deck.bcFlow2", timeout=0.1))) == 1
    except KeyError:
        return False
    except (ValueError, TypeError) as exc:
        log.warning("deck.bcFlow2: unreadable value (%s)", exc)
        return None
