"""What a gs flight log holds: its topics, metadata and clock. The names here are shared by the
writer, the reader and the viewer topics.

File layout (MCAP, protobuf encoding, one schema per topic):

| topic | schema | what |
|---|---|---|
| `/gs/tick` | `gs.TickBlock` | all the ticks of one flush interval, column-wise (gs-log/1: a `gs.TickArrays` per tick) |
| `/gs/event` | `gs.Event` | mission events, exactly as the mission reported them |
| `/gs/transition` | `gs.Transition` | mission phase and per-UAV mode changes |
| `/swarm/status` | `gs.SwarmStatus` | H, formation centre error, min distance, scheduler lateness/work |
| `/<uav>/status` | `gs.UavStatus` | per-UAV mode, battery, link age, setpoint, command |
| `/<uav>/pose`, `/target/pose`, `/formation/centre` | `foxglove.PoseInFrame` | positions, frame `world` |
| `/tf` | `foxglove.FrameTransforms` | world → each UAV, world → target |
| `/formation/scene` | `foxglove.SceneUpdate` | formation outline and target marker (Foxglove only) |
| `/events` | `foxglove.Log` | the events again, for Foxglove's log panel and Rerun's text log |

The viewer topics (all but `/gs/*` and `/events`) can be switched off with
`recording.viewer_topics: false`. Metadata `session` (format, gs version, UAV names, mode code
table, ...) and `uav/<name>`, the config as the attachment `config.yaml` (`config.to_dict()` as
YAML) are written when the file is opened, so a crashed run still has them; metadata `recording`
(counts, clock offset) at close.

`gs.TickBlock` columns are raw little-endian bytes; since its `layout` field is 1, every float64
column is stored as 8 byte planes, time-contiguous (tick_codec; ~10-25 % smaller chunks);
blocks with layout 0 (values row-major, the first gs-log/2 files) read as well.

Chunks: each flush interval is written as two chunks, `/gs/*` and `/events` in one, the viewer
topics in the other, so `read_log` decompresses only the first (it finds them by the message
indexes after each chunk).

Time: one clock per file, the mission's clock (monotonic for `gs fly`, virtual for `gs sim`),
mapped to Unix-epoch nanoseconds by one offset fixed at the first record. `log_time` is when the
ground station recorded the tick (a tick block: its first tick) (`clock.now()` in `put`, or the tick's start without a clock);
`publish_time` and the messages' `timestamp` fields are when the data was measured (a UAV
estimate's arrival stamp, the target measurement's time, the tick's deadline). The exact clock
values are also stored as doubles in `gs.*` messages, so reading back loses nothing.
"""

from __future__ import annotations

from groundstation import __version__

FORMAT = "gs-log/2"  # what the writer writes
FORMATS = ("gs-log/1", "gs-log/2")  # what the reader reads: /gs/tick as gs.TickArrays (1) or gs.TickBlock (2)
LIBRARY = f"gs {__version__}"
WORLD = "world"  # the frame of every pose
TICK_TOPIC = "/gs/tick"
EVENT_TOPIC = "/gs/event"
TRANSITION_TOPIC = "/gs/transition"
EVENT_LOG_TOPIC = "/events"
MAGIC = b"\x89MCAP0\r\n"
