"""Write tests/data/gs_log_1_3uav_60ticks.mcap, a gs-log/1 flight log (one gs.TickArrays per tick),
with the writer of a gs checkout from before gs-log/2:

    /work/main/.venv/bin/python tools/make_gs_log_1_fixture.py /work/main

The test reading it (tests/unit/test_recording_blocks.py) compares it with synthetic_records(3, 60).
"""

import sys
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "gs_log_1_3uav_60ticks.mcap"

if __name__ == "__main__":
    sys.path.insert(0, sys.argv[1])  # the old checkout's groundstation
    from groundstation.config import load_config
    from groundstation.record.layout import FORMAT
    from groundstation.record.synthetic import names_for, synthetic_records
    from groundstation.record.trace import TickRecord
    from groundstation.record.writer import open_recorder

    if FORMAT != "gs-log/1":
        raise SystemExit(f"{sys.argv[1]} writes {FORMAT}, not gs-log/1")
    with open_recorder(OUT, load_config(), names_for(3), threaded=False) as rec:
        for item in synthetic_records(3, 60):
            (rec.put if isinstance(item, TickRecord) else rec.event)(item)
    print(OUT, OUT.stat().st_size)
