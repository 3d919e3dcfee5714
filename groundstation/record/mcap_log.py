"""The flight log's public names, re-exported from where they now live (writer, reader,
tick_codec, layout) for code that still imports `groundstation.record.mcap_log`. New code
imports the modules themselves."""

from groundstation.record.layout import EVENT_TOPIC, FORMAT, LIBRARY, TICK_TOPIC, WORLD
from groundstation.record.reader import log_info, read_controller_terms, read_log
from groundstation.record.tick_codec import DECODE_BLOCK_TICKS, tick_arrays_from_record
from groundstation.record.writer import McapRecorder, PackedOffsets, open_recorder

__all__ = [
    "DECODE_BLOCK_TICKS",
    "EVENT_TOPIC",
    "FORMAT",
    "LIBRARY",
    "TICK_TOPIC",
    "WORLD",
    "McapRecorder",
    "PackedOffsets",
    "log_info",
    "open_recorder",
    "read_controller_terms",
    "read_log",
    "tick_arrays_from_record",
]
