"""A separate process serving simulated Crazyflies (`start_mock`) for the SIGKILL test: the
ground station is killed, this process is not, so the simulated firmware watchdog can be watched.

Prints one JSON line with the URIs, then one JSON line per transition of any UAV: the watchdog's
(`leveled`, `cutoff`), a high-level `land` command received, `motors_off` after they ran; with the
monotonic time, the time of the last streamed setpoint it received and its true height; exits when
stdin closes (or after `max_s`).
"""

import json
import sys
import threading
import time

from groundstation.config import load_config
from gs_drivers.sim.crazyflie.mock import start_mock


def _planner_lands(fleet, i: int) -> bool:
    """UAV i's high-level planner is landing (the fleet model's mirror of the planner state)."""
    LANDING = 3  # planner.h TRAJECTORY_STATE_LANDING
    if hasattr(fleet, "hl_state"):
        return int(fleet.hl_state[i]) == LANDING
    return bool(fleet.hl_landing[i]) and int(fleet.source[i]) == 1  # Source.HIGH_LEVEL


def main(n_uavs: int, max_s: float) -> None:
    cfg = load_config(uavs=n_uavs, overrides=["sim.seed=7"])
    mock = start_mock(cfg, base_port=0)
    print(
        json.dumps({"uris": mock.uris, "initial_pos_m": {n: list(cfg.uavs[n].initial_pos_m) for n in mock.names}}),
        flush=True,
    )
    closed = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), closed.set()), daemon=True).start()
    fleet = mock.server.fleet
    from gs_drivers.sim.crazyflie import crtp

    seen = {n: {"leveled": False, "cutoff": False, "land": False, "motors_off": True} for n in mock.names}
    deadline = time.monotonic() + max_s
    while not closed.is_set() and time.monotonic() < deadline:
        for i, n in enumerate(mock.names):
            st = mock.stats(n)
            with mock.server.lock:
                last_sp = float(fleet.sp_time[i])
                z = float(fleet.pos[i, 2])
                planning_land = _planner_lands(fleet, i)
            sp = st["last_setpoint"]
            state = {
                "leveled": st["leveled"],
                "cutoff": st["locked"] and not st["motors_on"],
                # the land is followed at once by notify-setpoint-stop (the firmware's handover order):
                # seen as the planner's landing state, or as the last packet
                "land": planning_land or (isinstance(sp, crtp.HlCommand) and sp.cmd == crtp.HL_LAND_2),
                "motors_off": not st["motors_on"],
            }
            for key, on in state.items():
                if on and not seen[n][key]:
                    print(
                        json.dumps(
                            {"t": time.monotonic(), "uav": n, "event": key, "last_setpoint_t": last_sp, "z_m": z}
                        ),
                        flush=True,
                    )
                seen[n][key] = on
        time.sleep(0.005)
    for i, n in enumerate(mock.names):
        print(
            json.dumps(
                {
                    "t": time.monotonic(),
                    "uav": n,
                    "event": "final",
                    "z_m": float(mock.true_positions()[i, 2]),
                    "motors_on": mock.stats(n)["motors_on"],
                }
            ),
            flush=True,
        )
    mock.stop()


if __name__ == "__main__":
    main(int(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2 else 120.0)
