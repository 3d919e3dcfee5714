"""High-level commands as the firmware takes them: arming, the commander's replies, refusals retried.

What the firmware does (read at the golden commit, src/modules/src/crtp_commander_high_level.c,
planner.c, supervisor.c, commander.c):
* it ANSWERS every high-level packet: the same port (8) and channel, 4 bytes: the first three bytes
  of the command and the command's return code (0 ok; EBUSY = 16 while the supervisor blocks the
  motors: not armed, or the pre-flight timeout after 30 s idle in ReadyToFly; 1 from the planner:
  a takeoff while it is not idle, a land while it already lands). cflib never reads the answers;
  `attach_replies` does, and a refused (EBUSY) or unanswered takeoff or land is sent again, at most
  HL_ATTEMPTS times HL_RETRY_S apart, each retry logged. Answer 1 is not retried (the planner is
  already doing it: an earlier attempt went through and its answer was lost).
* a platform that requires arming (Crazyflie 2.1 Brushless, Bolt: supervisor.info bit 2 "auto
  armed" clear) refuses high-level commands until armed: `arm_if_needed` sends cflib's arming
  request when the UAV can be armed (bit 0) and is not (bit 1), before the takeoff; `stop` disarms
  what gs armed once it is on the floor. Firmware without supervisor.info (before 2023.06) had no
  arming: nothing is sent.
* the handover from streaming to the planner (`land_order`): a streamed setpoint stops the planner
  (commanderSetSetpoint with a priority above the high-level one calls crtpCommanderHighLevelStop);
  notify-setpoint-stop drops the priority to the lowest, after which a STOPPED planner outputs the
  null setpoint (motors off) until a land makes it fly again. So the land goes first: the planner
  starts landing from the current state (a stopped planner tracks the estimate) while the last
  streamed setpoint still holds, and the notify then hands over to it. The other order leaves the
  motors off between the two packets (a few ms on a clean link, longer if a packet is retried).
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

from gs_drivers.cflib.mailboxes import Uav
from gs_drivers.cflib.wire import SB_AUTO_ARMED, SB_CAN_BE_ARMED, SB_IS_ARMED

log = logging.getLogger(__name__)

PORT_SETPOINT_HL = 8
HL_TAKEOFF_2, HL_LAND_2 = 7, 8  # cflib.crazyflie.high_level_commander COMMAND_*
HL_NAMES = {HL_TAKEOFF_2: "takeoff", HL_LAND_2: "land"}
EBUSY = 16
HL_ATTEMPTS = 8  # a takeoff or land is sent at most this often: 2.4 s of retries covers an arming spin-up
HL_RETRY_S = 0.3  # between attempts; also how long an answer may take before the command is resent


class HlCommand:
    """One takeoff or land in flight for a UAV: how to send it again, and how often it was sent."""

    def __init__(self, u: Uav, cmd: int, resend: Callable[[], None], post: Callable[[Callable[[], None]], None]):
        self.u, self.cmd, self.resend, self.post = u, cmd, resend, post
        self.attempts = 1
        self.answered = threading.Event()
        self.done = False
        self.timer: threading.Timer | None = None

    @property
    def what(self) -> str:
        return HL_NAMES.get(self.cmd, f"command {self.cmd}")


def start_command(u: Uav, cmd: int, send: Callable[[], None], post: Callable[[Callable[[], None]], None]) -> None:
    """Send a takeoff or land through `post` (the link's sender) and watch for its answer."""
    old = u.hl_pending.pop(cmd, None)
    if old is not None:
        _cancel(old)
    c = HlCommand(u, cmd, send, post)
    u.hl_pending[cmd] = c
    post(send)
    _arm_timer(c)


def cancel_all(u: Uav) -> None:
    for c in list(u.hl_pending.values()):
        _cancel(c)
    u.hl_pending.clear()


def _cancel(c: HlCommand) -> None:
    c.done = True
    if c.timer is not None:
        c.timer.cancel()


def _arm_timer(c: HlCommand) -> None:
    c.answered.clear()
    c.timer = threading.Timer(HL_RETRY_S, _no_answer, args=(c,))
    c.timer.daemon = True
    c.timer.start()


def _no_answer(c: HlCommand) -> None:
    if c.done or c.answered.is_set():
        return
    _retry(c, "no answer")


def _retry(c: HlCommand, why: str) -> None:
    u = c.u
    if c.done or not u.ready:
        return
    if c.attempts >= HL_ATTEMPTS:
        c.done = True
        u.hl_pending.pop(c.cmd, None)
        log.error("%s: high-level %s: %s after %d attempts; giving up", u.name, c.what, why, c.attempts)
        return
    c.attempts += 1
    log.warning(
        "%s: high-level %s: %s; sending it again (attempt %d of %d)", u.name, c.what, why, c.attempts, HL_ATTEMPTS
    )
    c.post(c.resend)
    _arm_timer(c)


def on_reply(u: Uav, data: bytes) -> None:
    """A high-level answer `[cmd, b1, b2, ret]` (cflib's thread)."""
    if len(data) < 4:
        return
    cmd, ret = data[0], data[3]
    u.hl_last_answer[cmd] = ret
    c = u.hl_pending.get(cmd)
    if c is None or c.done:
        return
    c.answered.set()
    if c.timer is not None:
        c.timer.cancel()
    if ret == EBUSY:
        timer = threading.Timer(HL_RETRY_S, _retry, args=(c, "refused (EBUSY: motors blocked, not armed yet?)"))
        timer.daemon = True
        c.timer = timer
        timer.start()
        return
    c.done = True
    u.hl_pending.pop(cmd, None)
    if ret == 0:
        if c.attempts > 1:
            log.info("%s: high-level %s accepted at attempt %d", u.name, c.what, c.attempts)
    elif ret == 1:
        log.info("%s: high-level %s: the planner is already at it (answer 1)", u.name, c.what)
    else:
        log.error("%s: high-level %s refused by the firmware (code %d)", u.name, c.what, ret)


def attach_replies(u: Uav) -> None:
    """Read the high-level commander's answers of this UAV (port 8, channel 0)."""
    u.cf.add_header_callback(lambda pk, u=u: on_reply(u, bytes(pk.data)), PORT_SETPOINT_HL, 0)


def arming_needed(u: Uav) -> tuple[bool, str | None]:
    """(send an arming request?, why the UAV cannot take off or None) from the last supervisor.info."""
    if u.supervisor_source != "supervisor":
        return False, None  # legacy firmware: no arming
    if not math.isfinite(u.status[6]):
        log.warning("%s: no supervisor.info received yet: takeoff sent without an arming decision", u.name)
        return False, None
    bits = int(u.status[2])
    if bits < 0:
        return False, None
    if (bits >> SB_AUTO_ARMED) & 1 or (bits >> SB_IS_ARMED) & 1:
        return False, None
    if (bits >> SB_CAN_BE_ARMED) & 1:
        return True, None
    return False, f"needs arming but cannot be armed (supervisor.info 0x{bits:04x}: pre-flight checks not passed?)"
