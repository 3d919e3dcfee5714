"""Write a Foxglove layout (Layouts → Import from file…) for a swarm: a 3D view of the UAVs,
target and formation centre, per-UAV plots of error, battery and link age, and the event log
(groundstation/record/foxglove_layout.py says what is in it).

    python tools/foxglove_layout.py                         # rewrite docs/foxglove/gs-layout.json (cf1..cf4)
    python tools/foxglove_layout.py --uavs 6 -o my.json     # the UAVs of `gs sim --uavs 6` / `gs fly --uavs 6`
    python tools/foxglove_layout.py --scenario lab-s2 --config my.yaml -o my.json
    python tools/foxglove_layout.py --log runs/<stamp>/log.mcap -o my.json   # or: gs replay LOG --foxglove-layout FILE

The UAV names come from the log, or from the config `gs sim` / `gs fly` would load with the same
--scenario/--config/--uavs (the live `--viz foxglove` view publishes the same topics as the log).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from groundstation.core.errors import GsError
from groundstation.record.foxglove_layout import write_layout

SHIPPED = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "gs-layout.json"


def names_from(args) -> tuple[str, ...]:
    if args.log:
        from groundstation.record.reader import log_uav_names

        return log_uav_names(args.log)
    from groundstation.config import load_config

    return tuple(load_config(scenario=args.scenario, file=args.config, uavs=args.uavs).uavs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group()
    src.add_argument("--log", metavar="LOG", help="the UAVs of this log.mcap")
    src.add_argument("--scenario", metavar="NAME", help="the UAVs of a shipped scenario")
    p.add_argument("--config", metavar="FILE", help="a YAML config layered over the scenario")
    p.add_argument("--uavs", type=int, metavar="N", help="the first N UAVs of the config (more are generated)")
    p.add_argument("-o", "--out", metavar="FILE", default=str(SHIPPED), help=f"where to write (default: {SHIPPED})")
    args = p.parse_args(argv)
    try:
        names = names_from(args)
        out = write_layout(args.out, names)
    except GsError as exc:
        print(f"foxglove_layout: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} (Foxglove layout for {', '.join(names)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
