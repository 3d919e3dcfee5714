"""The cflib driver's hardware behaviour with fake cflib objects (drivers/cflib/: sender, highlevel,
radios, bringup, wire): what the firmware and cflib 0.1.34 do, read from their source (cited in each
module), is what the fakes assert. No network, no radio; each test well under a second."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from groundstation.config import load_config
from groundstation.core.errors import LinkError
from groundstation.core.types import SetpointBatch, SetpointKind
from gs_drivers.cflib import highlevel as hl
from gs_drivers.cflib.bringup import info_bits, start_controller_choice
from gs_drivers.cflib.link import CflibSwarmLink, _observed_variances
from gs_drivers.cflib.mailboxes import NAN_STATUS, Uav
from gs_drivers.cflib.radios import Dongle, check_radios, explain_link_failure, list_dongles
from gs_drivers.cflib.sender import InlineSender, LinkSender
from gs_drivers.cflib.settings import LinkSettings
from gs_drivers.cflib.wire import SB_AUTO_ARMED, SB_CAN_BE_ARMED, SB_CAN_FLY, SB_IS_ARMED, stop_latency_pings

# --- fakes -------------------------------------------------------------------------------------


class _Recorder:
    """Every call as (what, args), in order, from any thread."""

    def __init__(self, block_s: float = 0.0):
        self.calls: list[tuple] = []
        self.block_s = block_s
        self.lock = threading.Lock()

    def record(self, what, *args):
        if self.block_s:
            time.sleep(self.block_s)  # cflib's radio send_packet waiting for the link's one-packet queue
        with self.lock:
            self.calls.append((what, args))

    def names(self):
        with self.lock:
            return [c[0] for c in self.calls]


class _FakeCf:
    def __init__(self, rec: _Recorder):
        r = rec
        self.commander = type(
            "C",
            (),
            {
                "send_full_state_setpoint": lambda s, *a: r.record("full_state", *a),
                "send_position_setpoint": lambda s, *a: r.record("position", *a),
                "send_notify_setpoint_stop": lambda s: r.record("notify_stop"),
            },
        )()
        self.high_level_commander = type(
            "H",
            (),
            {
                "takeoff": lambda s, h, d, yaw=None: r.record("takeoff", h, d),
                "land": lambda s, z, d, yaw=None: r.record("land", z, d),
                "stop": lambda s: r.record("hl_stop"),
            },
        )()
        self.supervisor = type(
            "S",
            (),
            {
                "send_arming_request": lambda s, arm: r.record("arm" if arm else "disarm"),
                "send_emergency_stop": lambda s: r.record("estop"),
            },
        )()


def _link(uri="udp://127.0.0.1:1", block_s=0.0, threaded=False):
    cfg = load_config(uavs=1)
    settings = LinkSettings.from_config(cfg, {"cf1": uri})
    link = CflibSwarmLink({"cf1": uri}, settings, clock=type("K", (), {"now": staticmethod(time.monotonic)})())
    rec = _Recorder(block_s)
    u = link._by_name["cf1"]
    u.cf, u.ready = _FakeCf(rec), True
    u.sender = LinkSender("cf1") if threaded else InlineSender()
    return link, u, rec


def _batch(x: float) -> SetpointBatch:
    z = np.zeros((1, 3))
    return SetpointBatch(("cf1",), SetpointKind.FULL_STATE, np.array([[x, 0.0, 0.5]]), z, z, np.zeros(1))


def _status(bits: int) -> tuple:
    s = list(NAN_STATUS)
    s[2], s[6] = bits, 1.0
    return tuple(s)


@pytest.fixture
def fast_retry(monkeypatch):
    monkeypatch.setattr(hl, "HL_RETRY_S", 0.02)


# --- 6: sending never blocks the tick ----------------------------------------------------------


def test_a_blocking_radio_link_never_makes_the_tick_late_and_the_newest_setpoint_wins():
    # cflib's RadioDriver.send_packet waits up to 2 s for the link's one-packet queue; here each send
    # blocks 0.2 s. The tick hands 10 setpoints at 50 ms: every send() must return within 5 ms
    # (a tick at 20 Hz has 50 ms), and the setpoints that waited are replaced by newer ones.
    link, u, rec = _link("radio://0/80/2M/E7E7E7E701", block_s=0.2, threaded=True)
    worst = 0.0
    for k in range(10):
        t0 = time.perf_counter()
        link.send(_batch(0.1 * k))
        worst = max(worst, time.perf_counter() - t0)
        time.sleep(0.05)
    u.sender.close()
    sent_x = [c[1][0][0] for c in rec.calls if c[0] == "full_state"]
    assert worst < 0.005, worst
    assert sent_x[-1] == pytest.approx(0.9)  # the last setpoint is always delivered
    assert len(sent_x) < 10 and u.sender.replaced == 10 - len(sent_x)


def test_a_blocked_link_does_not_hold_up_the_next_one():
    # The link process's sender hands one batch to every link in turn: with per-link senders a link
    # whose cflib send waits (2 s on a radio whose Crazyflie stopped acking) delays only itself.
    gate = threading.Event()
    got = []
    stuck, fine = LinkSender("cf1"), LinkSender("cf2")
    stuck.setpoint(gate.wait)
    t0 = time.perf_counter()
    fine.setpoint(lambda: got.append(time.perf_counter() - t0))
    fine.close()
    gate.set()
    stuck.close()
    assert got and got[0] < 0.05  # 50 ms: one tick at 20 Hz


def test_commands_keep_their_order_with_the_setpoints_around_them():
    gate = threading.Event()
    order = []
    s = LinkSender("cf1")
    s.command(gate.wait)  # hold the thread so everything below queues
    s.setpoint(lambda: order.append("sp1"))
    s.setpoint(lambda: order.append("sp2"))  # replaces sp1 (adjacent setpoints: latest wins)
    s.command(lambda: order.append("land"))
    s.setpoint(lambda: order.append("sp3"))  # after the land: never merged with sp2
    gate.set()
    s.close()
    assert order == ["sp2", "land", "sp3"]


def test_the_emergency_stop_drops_what_waits_and_goes_first():
    gate = threading.Event()
    order = []
    s = LinkSender("cf1")
    s.command(gate.wait)
    s.setpoint(lambda: order.append("sp"))
    s.command(lambda: order.append("land"))
    s.urgent(lambda: order.append("estop"))
    gate.set()
    s.close()
    assert order == ["estop"]


def test_udp_links_send_inline_and_radio_links_get_a_sender_thread():
    from gs_drivers.cflib.sender import needs_sender_thread

    assert needs_sender_thread("radio://0/80/2M/E7E7E7E701") and needs_sender_thread("usb://0")
    assert not needs_sender_thread("udp://127.0.0.1:19850")


def test_a_full_state_value_cflib_cannot_pack_is_a_link_error_on_the_callers_thread():
    link, _, _ = _link(threaded=False)
    with pytest.raises(LinkError, match="does not fit"):
        link.send(_batch(40.0))  # cflib packs mm as int16: |x| <= 32.767 m


# --- 5: the handover in the firmware's order ---------------------------------------------------


def test_land_goes_before_notify_setpoint_stop(fast_retry):
    # commander.c: notify-setpoint-stop relaxes the priority; a planner stopped by streaming then
    # outputs the null setpoint (crtp_commander_high_level.c) until a land arrives: land first.
    link, u, rec = _link()
    link.land(["cf1"], 2.0)
    assert rec.names() == ["land", "notify_stop"]
    hl.cancel_all(u)


# --- 4: the high-level commander's answers -----------------------------------------------------


def test_a_takeoff_refused_with_ebusy_is_sent_again_until_accepted(fast_retry):
    link, u, rec = _link()
    u.status = _status(1 << SB_AUTO_ARMED | 1 << SB_IS_ARMED | 1 << SB_CAN_FLY)
    link.takeoff(["cf1"], 0.5, 2.0)
    assert rec.names() == ["notify_stop", "takeoff"]
    hl.on_reply(u, bytes((hl.HL_TAKEOFF_2, 0, 0, hl.EBUSY)))  # the pre-flight timeout blocked the motors
    deadline = time.monotonic() + 1.0
    while rec.names().count("takeoff") < 2 and time.monotonic() < deadline:
        time.sleep(0.001)
    hl.on_reply(u, bytes((hl.HL_TAKEOFF_2, 0, 0, 0)))  # the resent one is accepted
    n = rec.names().count("takeoff")
    time.sleep(0.15)
    assert n == 2 and rec.names().count("takeoff") == n and not u.hl_pending


def test_retries_are_bounded_and_an_unanswered_command_is_resent(fast_retry):
    link, u, rec = _link()
    link.land(["cf1"], 2.0)  # never answered
    time.sleep(0.5)
    assert rec.names().count("land") == hl.HL_ATTEMPTS
    assert not u.hl_pending


def test_answer_1_means_the_planner_is_at_it_and_is_not_retried(fast_retry):
    link, u, rec = _link()
    u.status = _status(1 << SB_AUTO_ARMED)
    link.takeoff(["cf1"], 0.5, 2.0)
    hl.on_reply(u, bytes((hl.HL_TAKEOFF_2, 0, 0, 1)))
    time.sleep(0.1)
    assert rec.names().count("takeoff") == 1


# --- 3: arming -----------------------------------------------------------------------------------


def test_a_platform_that_requires_arming_is_armed_before_takeoff_and_disarmed_by_stop(fast_retry):
    link, u, rec = _link()
    u.status = _status(1 << SB_CAN_BE_ARMED | 1 << SB_CAN_FLY)  # not auto-armed (Brushless, Bolt), not armed
    link.takeoff(["cf1"], 0.5, 2.0)
    assert rec.names() == ["notify_stop", "arm", "takeoff"]
    hl.on_reply(u, bytes((hl.HL_TAKEOFF_2, 0, 0, 0)))
    link.stop(["cf1"])
    assert rec.names()[-3:] == ["notify_stop", "hl_stop", "disarm"]


def test_an_auto_armed_crazyflie_gets_no_arming_request_and_one_that_cannot_be_armed_no_takeoff(fast_retry):
    link, u, rec = _link()
    u.status = _status(1 << SB_AUTO_ARMED | 1 << SB_IS_ARMED | 1 << SB_CAN_BE_ARMED)
    link.takeoff(["cf1"], 0.5, 2.0)
    assert "arm" not in rec.names()
    hl.cancel_all(u)
    link2, u2, rec2 = _link()
    u2.status = _status(0)  # requires arming, cannot be armed
    link2.takeoff(["cf1"], 0.5, 2.0)
    assert rec2.names() == []


def test_legacy_firmware_without_supervisor_info_is_never_armed():
    u = Uav("cf1", "udp://x", (0.0, 0.0, 0.0), 0.0)
    u.supervisor_source, u.status = "sys", _status(1 << SB_CAN_FLY)
    assert hl.arming_needed(u) == (False, None)


# --- 8: supervisor fallback, link statistics -----------------------------------------------------


def test_info_bits_from_sys_when_the_firmware_has_no_supervisor_info():
    assert info_bits({"supervisor.info": 0x1B}) == 0x1B
    assert info_bits({"sys.canfly": 1, "sys.isFlying": 1, "sys.isTumbled": 0}) == (1 << 3) | (1 << 4)
    assert info_bits({"pm.vbat": 4.0}) == -1  # neither: can fly unknown, the check says so


def test_stopping_the_pings_keeps_cflibs_link_quality_and_rssi_callbacks():
    from cflib.crazyflie.link_statistics import LinkStatistics

    class Cf:
        def add_header_callback(self, *a):
            pass

    stats = LinkStatistics(Cf())
    stats._is_active = True  # what cflib's connected callback's start() sets (without the ping thread)
    got = []
    stats.link_quality_updated.add_callback(got.append)
    stop_latency_pings(type("X", (), {"link_statistics": stats})())
    stats.radio_link_statistics_callback({"link_quality": 87.0})
    assert got == [87.0]
    stats.stop()  # what gs used to call: cflib drops the radio's statistics from then on
    stats.radio_link_statistics_callback({"link_quality": 50.0})
    assert got == [87.0]


# --- 2: estimator convergence from the position variances -----------------------------------------


def test_with_a_flow_deck_only_varz_is_judged_without_one_all_three():
    u = Uav("cf1", "udp://x", (0.0, 0.0, 0.0), 0.0)
    var = (100.0, 100.0, 4e-4)  # x, y never observed (capped at 100 m² in kalman_core.c), z from the ToF
    assert _observed_variances(u, True, var) == [4e-4]
    assert _observed_variances(u, False, var) == [100.0, 100.0, 4e-4]


def test_the_preflight_estimator_check_waits_for_varz_not_the_velocity_variances():
    # Right after kalman.resetEstimation the firmware sets P[Z][Z] = stdDevInitialPosition_z² = 1 m²
    # and the velocity variances to 0.01² = 1e-4 (kalman_core.c kalmanCoreInit): the old check on
    # varPX/PY/PZ passed at once. varZ falls below 1e-3 only once the ToF has been fused.
    from groundstation.core.safety import preflight_checks

    cfg = load_config(uavs=1)
    link, u, _ = _link()
    u.cf.platform = type("P", (), {"get_protocol_version": lambda s: 12})()
    u.cf.param = type("Pa", (), {"get_value": lambda s, name, timeout=0.1: "1"})()  # deck.bcFlow2 = 1
    u.state = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, time.monotonic())

    def estimator_ok(var_xyz):
        u.status = (4.1, 0, 1 << SB_CAN_FLY | 1 << SB_AUTO_ARMED, *var_xyz, time.monotonic())
        info = link.preflight_info(["cf1"])["cf1"]
        checks = {c.name: c.ok for c in preflight_checks(info, cfg, cfg.uav_type("cf1"))}
        return [ok for name, ok in checks.items() if "estimator" in name]

    assert estimator_ok((100.0, 100.0, 1.0)) == [False]  # just reset: z not yet observed
    assert estimator_ok((100.0, 100.0, 2e-5)) == [True]  # ToF fused; x, y at the cap, as with any Flow deck


# --- 1: the onboard controller -------------------------------------------------------------------


class _FakeParam:
    def __init__(self, echo, missing=False):
        self.echo, self.missing, self.cb, self.written = echo, missing, None, None

    def add_update_callback(self, group, name, cb):
        if self.missing:
            raise KeyError(f"{group}.{name}")
        self.cb = cb

    def set_value(self, name, value):
        self.written = (name, value)
        self.cb(name, self.echo if self.echo is not None else value)


@pytest.mark.parametrize(
    ("onboard", "echo", "missing", "error"),
    [
        ("mellinger", None, False, None),
        ("pid", None, False, None),
        ("mellinger", "1", False, "reads back 1"),
        ("pid", None, True, "no parameter stabilizer.controller"),
    ],
)
def test_the_controller_is_written_and_read_back_or_the_connect_fails(onboard, echo, missing, error):
    u = Uav("cf1", "udp://x", (0.0, 0.0, 0.0), 0.0)
    u.onboard_controller = onboard
    u.cf = type("Cf", (), {"param": _FakeParam(echo, missing)})()
    start_controller_choice(u)
    assert u.controller_acked.is_set()
    if error is None:
        assert u.error is None and u.cf.param.written == (
            "stabilizer.controller",
            {"pid": "1", "mellinger": "2"}[onboard],
        )
    else:
        assert error in u.error


def test_link_settings_carry_the_onboard_controller():
    cfg = load_config(uavs=1, overrides=["controller.onboard=pid"])
    assert LinkSettings.from_config(cfg, {"cf1": "udp://127.0.0.1:1"}).onboard_controller == "pid"


# --- 9: no Crazyradio ----------------------------------------------------------------------------


def test_no_crazyradio_is_said_once_with_what_to_check():
    uris = {f"cf{i}": f"radio://0/80/2M/E7E7E7E70{i}" for i in range(1, 5)}
    with pytest.raises(LinkError) as exc:
        check_radios(uris, dongles=[])
    text = str(exc.value)
    assert text.count("no Crazyradio found") == 1 and "cf1, cf2, cf3, cf4" in text
    assert "udev" in text and "plugged in" in text and "plugdev" in text and "Traceback" not in text


def test_mixed_links_fail_only_the_radio_uavs_and_name_the_found_radios_version():
    uris = {"cf1": "radio://1/80/2M/E7E7E7E701", "cf2": "udp://127.0.0.1:1", "cf3": "radio://0/80/2M/E7E7E7E703"}
    dongles = [Dongle(0, 0.55, None, "USBError: [Errno 13] Access denied (insufficient permissions)")]
    reasons = check_radios(uris, dongles=dongles)
    assert set(reasons) == {"cf1", "cf3"}
    assert "only 1 Crazyradio(s) found" in reasons["cf1"]
    assert "firmware 0.55" in reasons["cf3"] and "cannot be opened" in reasons["cf3"]


def test_cflibs_own_failure_text_becomes_the_same_advice():
    real = (
        "Couldn't load link driver: Cannot find a Crazyradio Dongle\n\nTraceback (most recent call last):\n"
        '  File ".../cflib/drivers/crazyradio.py", line 124, in __init__\n'
    )
    assert explain_link_failure(real).startswith("no Crazyradio found: check that the Crazyradio is plugged in")
    assert explain_link_failure("UdpDriver: timeout") is None


def test_this_machine_has_no_crazyradio_and_says_so():
    # The real enumeration (cflib's pyusb + libusb): this CI machine has no dongle.
    if list_dongles():
        pytest.skip("a Crazyradio is plugged in here")
    with pytest.raises(LinkError, match="no Crazyradio found"):
        check_radios({"cf1": "radio://0/80/2M/E7E7E7E701"})


# --- 7: bench rounds within a radio's budget -------------------------------------------------------


def test_the_bench_probes_k_uavs_per_radio_at_once_within_its_budget():
    from groundstation.apps.radio_budget import bench_packets_per_s, bench_rounds, per_uav_packets_per_s

    cfg = load_config(file=Path(__file__).resolve().parents[2] / "config" / "lab-example.yaml")
    names = list(cfg.uavs)
    rounds, k = bench_rounds(cfg, names)
    idle = sum(per_uav_packets_per_s(0.0))
    probe = bench_packets_per_s(cfg.bench.echo_rate_hz, cfg.bench.setpoint_rate_hz)
    assert k == {"0": 2} and [len(r) for r in rounds] == [2, 2]
    for r in rounds:  # every connected UAV streams; the probed ones add the probe's packets
        assert idle * len(names) + probe * len(r) <= cfg.radio.budget_packets_per_s
    assert sorted(n for r in rounds for n in r) == sorted(names)
