"""Regenerate groundstation/record/logproto/gs_log.proto from the spec in groundstation/record/logproto
(its gs.TickArrays from the tick's field table, groundstation/record/schema.py).

The log's message classes are built at run time from that spec (no protoc needed); this file is
the human-readable form. Run it after changing either; a unit test checks the two agree.
Run: python tools/gen_logproto.py
"""

from pathlib import Path

from groundstation.record.logproto import proto_text

if __name__ == "__main__":
    out = Path(__file__).resolve().parents[1] / "groundstation" / "record" / "logproto" / "gs_log.proto"
    out.write_text(proto_text())
    print(f"wrote {out}")
