"""Per-link senders: what hands a UAV's packets to cflib, so that a blocking link never holds up the tick.

cflib's radio driver (cflib.crtp.radiodriver, 0.1.34) keeps ONE outgoing packet per link
(`RadioDriver.out_queue = Queue(1)`) and its `send_packet` waits up to 2 s for that slot; the radio
thread empties it once per USB exchange, and every link of a dongle shares that thread. So on a radio link any send
may wait: for the exchange of the other links of the dongle, or for 2 s when the Crazyflie stops
acking. cflib's udp driver sends on its socket and never waits.

`LinkSender` runs one thread per link and takes callables: `setpoint(fn)` is latest-wins (a newer
setpoint replaces one still waiting, stale setpoints are worth nothing), `command(fn)` keeps every
command and its order relative to the setpoints (a setpoint handed over before a `land` goes out
before it, one after goes after it), `urgent(fn)` (the emergency stop) drops what waits and goes
first. The caller never waits: neither the tick in this process (`radio.link_process: false`) nor
the link process's sender, which would otherwise send to its links one after the other, each
waiting for the previous one. `InlineSender` calls at once, for links that never block (udp://).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable

log = logging.getLogger(__name__)

SENDER_JOIN_S = 2.5  # longer than cflib's 2 s send timeout: a closing sender finishes its send first
_SETPOINT, _COMMAND = 0, 1


def needs_sender_thread(uri: str) -> bool:
    """Links whose cflib driver may block in send_packet: the radio (and its usb sibling)."""
    return uri.startswith(("radio://", "usb://"))


class InlineSender:
    """Calls at once on the caller's thread (cflib's udp driver never blocks)."""

    replaced = 0

    def setpoint(self, fn: Callable[[], None]) -> None:
        fn()

    def command(self, fn: Callable[[], None]) -> None:
        fn()

    def urgent(self, fn: Callable[[], None]) -> None:
        fn()

    def close(self) -> None:
        pass


class LinkSender:
    """One link's sender thread (module docstring)."""

    def __init__(self, name: str):
        self.name = name
        self.replaced = 0  # setpoints replaced by a newer one before they were sent
        self._items: deque = deque()
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"gs-send-{name}", daemon=True)
        self._thread.start()

    def setpoint(self, fn: Callable[[], None]) -> None:
        with self._cond:
            if self._items and self._items[-1][0] == _SETPOINT:
                self._items[-1] = (_SETPOINT, fn)
                self.replaced += 1
            else:
                self._items.append((_SETPOINT, fn))
            self._cond.notify()

    def command(self, fn: Callable[[], None]) -> None:
        with self._cond:
            self._items.append((_COMMAND, fn))
            self._cond.notify()

    def urgent(self, fn: Callable[[], None]) -> None:
        with self._cond:
            self._items.clear()
            self._items.append((_COMMAND, fn))
            self._cond.notify()

    def pending(self) -> int:
        with self._cond:
            return len(self._items)

    def close(self) -> None:
        """Send what waits, then end the thread (waits at most SENDER_JOIN_S)."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(SENDER_JOIN_S)
        if self._thread.is_alive():
            log.warning("%s: the link's sender is still blocked in cflib after %.1f s", self.name, SENDER_JOIN_S)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._items and not self._closed:
                    self._cond.wait()
                if not self._items:
                    return
                _, fn = self._items.popleft()
            try:
                fn()
            except Exception as exc:  # noqa: BLE001 - one bad packet must not end the link's sending
                log.error("%s: send failed: %s: %s", self.name, type(exc).__name__, exc)
