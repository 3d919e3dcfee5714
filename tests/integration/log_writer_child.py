"""A writer process for the crash test: records synthetic ticks at 20 Hz on the real clock and
prints the number of ticks handed to the recorder after each one, until it is killed."""

import sys

from groundstation.config import load_config
from groundstation.core.clock import RealClock
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.trace import TickRecord
from groundstation.record.writer import open_recorder


def main(path: str, n_uav: int, n_ticks: int) -> None:
    cfg = load_config()
    clock = RealClock()
    rec = open_recorder(path, cfg, names_for(n_uav), clock=clock)
    t0, k = clock.now(), 0
    for item in synthetic_records(n_uav, n_ticks):
        if isinstance(item, TickRecord):
            clock.sleep_until(t0 + k / 20.0)
            rec.put(item)
            k += 1
            print(k, flush=True)
        else:
            rec.event(item)
    rec.close()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
