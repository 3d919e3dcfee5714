"""Import the firmware's log and param tables into the simulated Crazyflie's data file.

    .venv/bin/python tools/import_firmware_tables.py [--reference DIR] [--out FILE]

Reads the golden TOCs (toc-log.json, toc-param.json in ../shared/reference/firmware, computed from
the cf2 build of bitcraze/crazyflie-firmware) and writes drivers/sim/crazyflie/tables/cf2-2026.08.json,
which `gs_drivers.sim.crazyflie.toc` loads at import (the product never reads ../shared).

What a Crazyflie 2.1 with a Flow deck v2 exposes is the stock cf2 build: every group of the default
build, including the deck-driver groups of decks that are not attached (cf2_defconfig compiles every
deck driver and each registers its tables; `deck.bc<Deck>` reads 0 for a deck that is absent, so
cfclient finds `deck.bcLighthouse4`). Groups outside the default build (`not_in_default_cf2_build`:
GPS, UKF, loadcell, ...) are not on a stock Crazyflie and are left out.

The file keeps the firmware's group blocks in order (one block per PARAM/LOG_GROUP_START in a
file), because the TOC CRC is chained over the group markers as well as the entries. The order is
the Kbuild link order (the linker's real order may differ; clients address entries by name).

Per param: name, TOC type byte (flags included), extended type (bit 0: persistent), the default the
firmware reports (null for read-only params: it answers ENOENT) and the value a client reads after
boot: the default, the initial value of a read-only param, or what the boot of a CF 2.1 with a Flow
deck v2 sets (BOOT_VALUES below).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# ../shared next to the checkout (/work/main -> /work/shared; a worktree /work/wt/x -> /work/shared).
REFERENCE = next(
    (p / "shared" / "reference" / "firmware" for p in ROOT.parents if (p / "shared" / "reference").is_dir()),
    ROOT.parent / "shared" / "reference" / "firmware",
)
OUT = ROOT / "drivers" / "sim" / "crazyflie" / "tables" / "cf2-2026.08.json"

# What the boot of a Crazyflie 2.1 with a Flow deck v2 leaves in variables whose initialiser says
# otherwise (read from the firmware's init code).
BOOT_VALUES = {
    # stabilizerInit() resolves 0 (auto): the Flow deck v2 driver requires the Kalman estimator,
    # controllerInit(auto) picks the PID controller; both params then hold the resolved type.
    "stabilizer.estimator": 2,
    "stabilizer.controller": 1,
    # flowdeck_v1v2.c: the v2 driver's init sets isInit2 and calls the bcZRanger2 driver's init (its ToF).
    "deck.bcFlow2": 1,
    "deck.bcZRanger2": 1,
    # sensors_bmi088_bmp3xx.c finds the CF 2.1's BMP388; the self test passes.
    "imu_sensors.BMP3XX": 1,
    "system.selftestPassed": 1,
    # STM32F405RG: 1024 kB flash (the flash-size register); cpu.id0..2 (unique id) stay 0 here.
    "cpu.flash": 1024,
}


def _blocks(toc: dict) -> list[tuple[str, list[dict]]]:
    """The group blocks in order, each with its entries (groups[] and variables[] are in the same order)."""
    out, k = [], 0
    for g in toc["groups"]:
        entries = toc["variables"][k : k + g["n_variables"]]
        if any(v["group"] != g["group"] or v["file"] != g["file"] for v in entries):
            raise ValueError(f"group block {g['group']} ({g['file']}) does not match its variables")
        out.append((g["group"], entries))
        k += g["n_variables"]
    if k != len(toc["variables"]):
        raise ValueError("the group blocks do not cover every variable")
    return out


def _param_row(v: dict) -> list:
    if v["read_only"]:
        default = None
        value = v.get("initial_value") or 0
    else:
        default = v["default"]
        value = default
    value = BOOT_VALUES.get(v["full_name"], value)
    return [v["name"], v["toc_type_byte"], v["extended_type_byte"], default, value]


def build(reference: Path) -> dict:
    log_toc = json.loads((reference / "toc-log.json").read_text())
    param_toc = json.loads((reference / "toc-param.json").read_text())
    names = {v["full_name"] for v in param_toc["variables"]}
    missing = set(BOOT_VALUES) - names
    if missing:
        raise ValueError(f"BOOT_VALUES names not in the param TOC: {sorted(missing)}")
    src = log_toc["source"]
    return {
        "source": {
            "firmware": src["firmware"],
            "commit": src["commit"],
            "commit_date": src["commit_date"],
            "platform": "cf2 build (Crazyflie 2.1) with a Flow deck v2 attached",
            "made_by": "tools/import_firmware_tables.py from the golden toc-log.json and toc-param.json",
            "log_row": "[name, TOC type byte incl. LOG_CORE 0x20 / LOG_BY_FUNCTION 0x40]",
            "param_row": "[name, TOC type byte incl. flags, extended type (1: persistent), default, boot value]",
            "boot_values": BOOT_VALUES,
        },
        "log": [[g, [[v["name"], v["toc_type_byte"]] for v in entries]] for g, entries in _blocks(log_toc)],
        "param": [[g, [_param_row(v) for v in entries]] for g, entries in _blocks(param_toc)],
    }


def dump(data: dict) -> str:
    """JSON with one line per group block: small, and a diff shows which block changed."""
    lines = ["{", f'"source": {json.dumps(data["source"])},']
    for key in ("log", "param"):
        rows = [json.dumps(block, separators=(",", ":")) for block in data[key]]
        lines.append(f'"{key}": [\n' + ",\n".join(rows) + "\n]" + ("," if key == "log" else ""))
    lines.append("}")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=REFERENCE)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    data = build(args.reference)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dump(data))
    n_log = sum(len(e) for _, e in data["log"])
    n_param = sum(len(e) for _, e in data["param"])
    print(f"wrote {args.out}: {n_log} log variables, {n_param} params")


if __name__ == "__main__":
    main()
