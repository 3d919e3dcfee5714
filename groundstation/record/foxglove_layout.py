"""A Foxglove layout for a gs flight log or the live `--viz foxglove` view, for any list of UAVs.

Pure: builds the JSON that Foxglove's "Layouts → Import from file…" reads, from the UAV names
alone (no Foxglove import, no I/O but `write_layout`). The topics are the log's viewer topics
(groundstation/record/layout.py); the live view publishes the same topics and schemas, so one
layout serves both.
`docs/foxglove/gs-layout.json` is this layout for the default swarm (cf1..cf4); a unit test checks
it is current (`python tools/foxglove_layout.py` rewrites it), and that every topic and message
path here exists in a real `gs sim` log.

Panels (panel type before the `!` of each id, as Foxglove names them):

* `3D` in the `world` frame: each UAV's `/<uav>/pose` as an arrow in its colour, the target's
  `/target/pose` as axes, the formation centre `/formation/centre` as an arrow, and
  `/formation/scene` (the formation outline and the target's sphere); `/tf` is read by the
  3D panel without a setting and names each UAV's frame in the view; a 10 m grid with 1 m cells.
* `Plot` ×4: per UAV, one series each (same colour as its arrow) of `error_m`, `battery_v` and
  `link_age_s` from `/<uav>/status` (gs.UavStatus), and the swarm's `centroid_error_xy_m` and
  `min_distance_m` from `/swarm/status` (gs.SwarmStatus).
* `RosOut` (Foxglove's Log panel keeps its legacy type name) on `/events` (foxglove.Log).

The format is that of Foxglove Studio's last open-source release (v1.87, whose layout and panel
config types are public), which current Foxglove imports: top-level `configById`,
`globalVariables`, `userNodes`, `playbackConfig` and `layout` (a react-mosaic split tree).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

from groundstation.core.errors import RecordingError
from groundstation.record.layout import EVENT_LOG_TOPIC, WORLD

SWARM_STATUS_TOPIC = "/swarm/status"
TARGET_POSE_TOPIC = "/target/pose"
CENTRE_POSE_TOPIC = "/formation/centre"
SCENE_TOPIC = "/formation/scene"
TF_TOPIC = "/tf"

# One colour per UAV (cycled): Tableau 10 without the red, green and grey of the target sphere,
# the formation outline and the grid.
UAV_COLOURS = ("#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")
CENTRE_COLOUR = "#ffd700"

# (panel id suffix, title, gs.UavStatus field, y-axis minimum or None: automatic) of the per-UAV plots
UAV_PLOTS = (
    ("error", "Error: distance to the point above the target [m]", "error_m", 0.0),
    ("battery", "Battery [V]", "battery_v", None),
    ("link_age", "Link age: age of each estimate at the tick [s]", "link_age_s", 0.0),
)
SWARM_PLOT = (
    "swarm",
    "Swarm: formation centre to target (x-y) and closest pair [m]",
    (("centre error x-y", "centroid_error_xy_m"), ("closest pair", "min_distance_m")),
)

PANEL_TITLE_KEY = "foxglovePanelTitle"  # Foxglove's key for a panel's user-set title
_PLAIN_TOPIC = re.compile(r"^[a-zA-Z0-9_/-]+$")  # a topic name message paths may leave unquoted


def uav_pose_topic(name: str) -> str:
    return f"/{name}/pose"


def uav_status_topic(name: str) -> str:
    return f"/{name}/status"


def message_path(topic: str, field: str) -> str:
    """A Foxglove message path to `field` of `topic` (the topic in double quotes when it has
    characters an unquoted topic may not have, as Foxglove writes them)."""
    if not _PLAIN_TOPIC.match(topic):
        topic = '"' + topic.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return f"{topic}.{field}"


def layout_topics(layout: dict) -> set[str]:
    """Every topic a layout made here reads: the 3D panel's topics (and `/tf`, which it reads
    without a setting), the Log panel's, and the plotted ones. For checking a data source (a log's
    channels, the live view's advertised channels) against the layout."""
    out = {TF_TOPIC}
    for pid, cfg in layout["configById"].items():
        kind = pid.split("!")[0]
        if kind == "3D":
            out |= set(cfg["topics"])
        elif kind == "RosOut":
            out.add(cfg["topicToRender"])
        elif kind == "Plot":
            out |= {_path_topic(s["value"]) for s in cfg["paths"]}
    return out


def _path_topic(path: str) -> str:
    """The topic of a message path as `message_path` writes it."""
    if not path.startswith('"'):
        return path.partition(".")[0]
    i = 1
    while path[i] != '"':
        i += 2 if path[i] == "\\" else 1
    return re.sub(r"\\(.)", r"\1", path[1:i])


def _series(value: str, label: str, colour: str | None = None) -> dict:
    s = {"value": value, "enabled": True, "timestampMethod": "receiveTime", "label": label}
    if colour is not None:
        s["color"] = colour
    return s


def _plot(title: str, series: list[dict], min_y: float | None = None) -> dict:
    return {
        PANEL_TITLE_KEY: title,
        "paths": series,
        **({} if min_y is None else {"minYValue": min_y}),
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "sidebarDimension": 240,
    }


def _three_d(names: Sequence[str]) -> dict:
    topics: dict[str, dict] = {}
    for i, n in enumerate(names):
        topics[uav_pose_topic(n)] = {
            "visible": True,
            "type": "arrow",
            "arrowScale": [0.25, 0.05, 0.05],
            "color": UAV_COLOURS[i % len(UAV_COLOURS)],
        }
    topics[TARGET_POSE_TOPIC] = {"visible": True, "type": "axis", "axisScale": 0.3}
    topics[CENTRE_POSE_TOPIC] = {
        "visible": True,
        "type": "arrow",
        "arrowScale": [0.15, 0.04, 0.04],
        "color": CENTRE_COLOUR,
    }
    topics[SCENE_TOPIC] = {"visible": True}
    return {
        PANEL_TITLE_KEY: "Swarm, target and formation centre (world frame)",
        "cameraState": {
            "distance": 8.0,
            "perspective": True,
            "phi": 50.0,
            "thetaOffset": 45.0,
            "target": [0.0, 0.0, 0.0],
            "targetOffset": [0.0, 0.0, 0.0],
            "targetOrientation": [0.0, 0.0, 0.0, 1.0],
            "fovy": 45.0,
            "near": 0.05,
            "far": 5000.0,
        },
        "followTf": WORLD,
        "followMode": "follow-none",
        "scene": {"transforms": {"showLabel": True, "labelSize": 0.1, "axisScale": 0.15}},
        "transforms": {},
        "topics": topics,
        "layers": {
            "grid": {
                "visible": True,
                "frameLocked": True,
                "label": "Grid (1 m)",
                "instanceId": "grid",
                "layerId": "foxglove.Grid",
                "frameId": WORLD,
                "size": 10,
                "divisions": 10,
                "lineWidth": 1,
                "color": "#248eff",
                "position": [0, 0, 0],
                "rotation": [0, 0, 0],
                "order": 1,
            }
        },
        "publish": {
            "type": "point",
            "poseTopic": "/move_base_simple/goal",
            "pointTopic": "/clicked_point",
            "poseEstimateTopic": "/initialpose",
            "poseEstimateXDeviation": 0.5,
            "poseEstimateYDeviation": 0.5,
            "poseEstimateThetaDeviation": 0.26179939,
        },
        "imageMode": {},
    }


def _column(ids: Sequence[str]):
    """The panels `ids` stacked top to bottom in equal heights (a binary mosaic split tree)."""
    if len(ids) == 1:
        return ids[0]
    return {
        "direction": "column",
        "first": ids[0],
        "second": _column(ids[1:]),
        "splitPercentage": round(100.0 / len(ids), 2),
    }


def foxglove_layout(names: Sequence[str]) -> dict:
    """The layout for the UAVs `names` (in the log's order), as a JSON-ready dict."""
    names = list(names)
    if len(set(names)) != len(names):
        raise ValueError(f"UAV names repeat: {names}")
    config: dict[str, dict] = {"3D!swarm": _three_d(names)}
    plot_ids = []
    for key, title, field, min_y in UAV_PLOTS:
        series = [
            _series(message_path(uav_status_topic(n), field), n, UAV_COLOURS[i % len(UAV_COLOURS)])
            for i, n in enumerate(names)
        ]
        config[f"Plot!{key}"] = _plot(title, series, min_y)
        plot_ids.append(f"Plot!{key}")
    key, title, fields = SWARM_PLOT
    config[f"Plot!{key}"] = _plot(title, [_series(message_path(SWARM_STATUS_TOPIC, f), lab) for lab, f in fields], 0.0)
    plot_ids.append(f"Plot!{key}")
    config["RosOut!events"] = {
        PANEL_TITLE_KEY: "Events",
        "topicToRender": EVENT_LOG_TOPIC,
        "searchTerms": [],
        "minLogLevel": 1,
    }
    left = {"direction": "column", "first": "3D!swarm", "second": "RosOut!events", "splitPercentage": 70}
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "row", "first": left, "second": _column(plot_ids), "splitPercentage": 55},
    }


def layout_text(names: Sequence[str]) -> str:
    """`foxglove_layout(names)` as the file's text (2-space indent, one trailing newline)."""
    return json.dumps(foxglove_layout(names), indent=2) + "\n"


def write_layout(path: str | Path, names: Sequence[str]) -> Path:
    """Write the layout for `names` to `path` (parents created); returns the path."""
    path = Path(path)
    text = layout_text(names)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot write the Foxglove layout: {exc.strerror}") from None
    return path
