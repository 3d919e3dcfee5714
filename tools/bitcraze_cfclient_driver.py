"""Run Bitcraze's cfclient (unchanged) offscreen against one URI; print a JSON summary, save a screenshot.

Run by tools/bitcraze_tools.py with the Bitcraze venv's Python (it imports cfclient and PyQt6, which
the project never installs):

    QT_QPA_PLATFORM=offscreen VENV/bin/python tools/bitcraze_cfclient_driver.py URI SECONDS SCREENSHOT.png [fly]

It starts cfclient's main window as `cfclient` does, selects URI in its connection box and presses
connect (what a user does after a scan), lets it load the TOCs and run its tabs' log blocks for
SECONDS, grabs the window, and prints one JSON line: connected, TOC sizes, log packets per block,
every exception raised in a Qt slot or a cflib thread, and cflib/cfclient warnings. With `fly` it
then presses the flight tab's Arm button, 1 s later Take off (the high-level commander, 0.5 m up),
3.5 s later Land, and grabs the window again 2.5 s later (SCREENSHOT-flight.png); the summary
says which buttons were enabled when pressed.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
import traceback


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record):
        self.lines.append(f"{record.levelname} {record.name}: {record.getMessage()}")


def main(uri: str, seconds: float, screenshot: str, fly: bool) -> int:
    from PyQt6.QtCore import QTimer
    from PyQt6.QtWidgets import QApplication

    records = _Records()
    logging.basicConfig(level=logging.INFO)
    logging.getLogger().addHandler(records)
    exceptions: list[str] = []
    sys.excepthook = lambda t, v, tb: exceptions.append("".join(traceback.format_exception(t, v, tb)))
    threading.excepthook = lambda a: exceptions.append(
        "".join(traceback.format_exception(a.exc_type, a.exc_value, a.exc_traceback))
    )

    app = QApplication([sys.argv[0]])
    app.setStyle("Fusion")
    from cfclient.ui.main import MainUI

    window = MainUI()
    window.show()
    window.set_default_theme()
    cf = window.cf
    state = {"connected_s": None, "fully_connected_s": None, "lost": [], "failed": []}
    t0 = time.monotonic()
    cf.connected.add_callback(lambda _uri: state.__setitem__("connected_s", time.monotonic() - t0))
    cf.fully_connected.add_callback(lambda _uri: state.__setitem__("fully_connected_s", time.monotonic() - t0))
    cf.connection_lost.add_callback(lambda _uri, msg: state["lost"].append(msg))
    cf.connection_failed.add_callback(lambda _uri, msg: state["failed"].append(msg))
    packets: dict[str, int] = {}

    def count_log_packets():
        for block in cf.log.log_blocks:
            if not getattr(block, "_counted", False):
                block._counted = True
                block.data_received_cb.add_callback(
                    lambda _ts, _data, conf: packets.__setitem__(conf.name, packets.get(conf.name, 0) + 1)
                )

    def connect():
        window._connectivity_manager.set_interfaces([uri], 0)
        window._connect()

    pressed: dict[str, object] = {}
    flight_tab = next((t for t in window.loaded_tab_toolboxes.values() if type(t).__name__ == "FlightTab"), None)

    def press(name: str):
        button = getattr(flight_tab, name, None)
        pressed[name] = {"enabled": bool(button and button.isEnabled()), "text": button.text() if button else None}
        if button is not None:
            button.click()  # a disabled button ignores it, as it would ignore a user
        pressed[name]["supervisor"] = flight_tab._supervisor_state.text() if flight_tab else None

    def finish():
        count_log_packets()
        if fly:
            window.grab().save(screenshot.replace(".png", "-flight.png"))
        else:
            window.grab().save(screenshot)
        toc = cf.log.toc.toc if cf.log.toc else {}
        ptoc = cf.param.toc.toc if cf.param.toc else {}
        summary = {
            "uri": uri,
            "connected": cf.is_connected(),
            **state,
            "ui_state": int(window.uiState),
            "log_toc_vars": sum(len(g) for g in toc.values()),
            "param_toc_params": sum(len(g) for g in ptoc.values()),
            "log_blocks": {b.name: {"started": bool(b.started), "valid": bool(b.valid)} for b in cf.log.log_blocks},
            "log_packets": packets,
            "pressed": pressed,
            "supervisor_at_end": {
                "text": flight_tab._supervisor_state.text() if flight_tab else None,
                "info_bitfield": getattr(flight_tab, "_supervisor_info_bitfield", None),
            },
            "exceptions": exceptions,
            "warnings": records.lines,
            "screenshot": screenshot,
        }
        print("CFCLIENT-SUMMARY " + json.dumps(summary), flush=True)
        cf.close_link()
        app.quit()

    QTimer.singleShot(1500, connect)
    counter = QTimer()
    counter.timeout.connect(count_log_packets)
    counter.start(100)
    t_end_s = 1.5 + seconds
    if fly:
        QTimer.singleShot(int(t_end_s * 1000), lambda: (window.grab().save(screenshot), press("armButton")))
        QTimer.singleShot(int((t_end_s + 1.0) * 1000), lambda: press("commanderTakeOffButton"))
        QTimer.singleShot(int((t_end_s + 4.5) * 1000), lambda: press("commanderLandButton"))
        t_end_s += 7.0
    QTimer.singleShot(int(t_end_s * 1000), finish)
    app.exec()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4:] == ["fly"]))
