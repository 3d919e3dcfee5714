"""The Foxglove layout (docs/foxglove/gs-layout.json, record/foxglove_layout.py) against a real
`gs sim` log: every topic it names is a channel of the log with a schema its panel shows, every
plotted message path is a numeric field of that channel's embedded schema, and the panels carry
the keys of Foxglove's layout format (Foxglove Studio v1.87's panel config types; see the module).

The live `--viz foxglove` view publishes the log's viewer topics under the same names and schemas,
so what holds for the log holds for the live view.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FieldDescriptor
from mcap.reader import make_reader

from groundstation.config import load_config
from groundstation.record.foxglove_layout import (
    foxglove_layout,
    layout_text,
    layout_topics,
    message_path,
    write_layout,
)
from groundstation.record.reader import log_uav_names

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "docs" / "foxglove" / "gs-layout.json"
DEFAULT_SWARM = ("cf1", "cf2", "cf3", "cf4")

# What Foxglove's 3D and Log panels show (Foxglove Studio v1.87: renderables/*.ts, Log/LogPanel.tsx)
POSE_SCHEMAS = {"foxglove.PoseInFrame"}
THREE_D_SCHEMAS = POSE_SCHEMAS | {"foxglove.SceneUpdate", "foxglove.FrameTransforms"}
LOG_SCHEMAS = {"foxglove.Log"}
NUMERIC = {
    FieldDescriptor.TYPE_DOUBLE,
    FieldDescriptor.TYPE_FLOAT,
    FieldDescriptor.TYPE_INT32,
    FieldDescriptor.TYPE_INT64,
    FieldDescriptor.TYPE_UINT32,
    FieldDescriptor.TYPE_UINT64,
    FieldDescriptor.TYPE_SINT32,
    FieldDescriptor.TYPE_SINT64,
    FieldDescriptor.TYPE_FIXED32,
    FieldDescriptor.TYPE_FIXED64,
    FieldDescriptor.TYPE_SFIXED32,
    FieldDescriptor.TYPE_SFIXED64,
    FieldDescriptor.TYPE_BOOL,
    FieldDescriptor.TYPE_ENUM,
}


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    """A short `gs sim` log, recorded as `gs sim` records it (run_sim + the log recorder)."""
    from groundstation.apps.runner import run_sim
    from groundstation.record.writer import open_recorder

    path = tmp_path_factory.mktemp("fxlayout") / "log.mcap"
    cfg = load_config(overrides=["mission.duration_s=0.5", "sim.model=ideal"])
    run_sim(cfg, make_recorders=lambda names, clock: [open_recorder(path, cfg, names, clock=clock, threaded=False)])
    return path


@pytest.fixture(scope="module")
def channels(sim_log):
    """topic -> (schema name, message class from the log's embedded FileDescriptorSet, last message
    bytes, schema bytes)."""
    with open(sim_log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        last = {}
        for _schema, channel, message in reader.iter_messages():
            last[channel.topic] = message.data
    out = {}
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "protobuf"
        pool = descriptor_pool.DescriptorPool()
        for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(fd)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        out[ch.topic] = (schema.name, cls, last.get(ch.topic), schema.data)
    return out


def split_path(path: str) -> tuple[str, list[str]]:
    """A Foxglove message path of the plain kind this layout uses: topic (quoted when it must be)
    and dotted field names; anything else (filters, slices, variables) is refused."""
    if path.startswith('"'):
        end, i = None, 1
        while i < len(path):
            if path[i] == "\\":
                i += 2
                continue
            if path[i] == '"':
                end = i
                break
            i += 1
        assert end is not None, path
        topic = path[1:end].replace('\\"', '"').replace("\\\\", "\\")
        rest = path[end + 1 :]
    else:
        topic, _, rest = path.partition(".")
        rest = "." + rest if rest else ""
    assert rest.startswith("."), path
    fields = rest[1:].split(".")
    assert all(f.isidentifier() for f in fields), path
    return topic, fields


def panels(layout: dict, kind: str) -> dict[str, dict]:
    return {pid: cfg for pid, cfg in layout["configById"].items() if pid.split("!")[0] == kind}


def test_the_shipped_layout_is_the_generators_output_for_the_default_swarm():
    assert tuple(load_config().uavs) == DEFAULT_SWARM
    assert SHIPPED.read_text() == layout_text(DEFAULT_SWARM), "stale: run python tools/foxglove_layout.py"


def test_every_topic_the_layout_names_is_a_channel_of_a_gs_sim_log_shown_by_its_panel(sim_log, channels):
    names = log_uav_names(sim_log)
    assert names == DEFAULT_SWARM
    layout = json.loads(SHIPPED.read_text())
    (three_d,) = panels(layout, "3D").values()
    assert three_d["topics"], "the 3D view shows nothing"
    for topic, settings in three_d["topics"].items():
        assert topic in channels, f"3D topic {topic} is not in the log"
        assert channels[topic][0] in THREE_D_SCHEMAS, (topic, channels[topic][0])
        assert settings["visible"] is True  # v1.87: poses and scene entities are hidden unless set
        if channels[topic][0] in POSE_SCHEMAS:
            assert settings["type"] in ("axis", "arrow")
    shown = set(three_d["topics"])
    assert {f"/{n}/pose" for n in names} | {"/target/pose", "/formation/centre", "/formation/scene"} <= shown
    assert channels["/tf"][0] == "foxglove.FrameTransforms"  # read by the 3D panel without a setting
    (log_panel,) = panels(layout, "RosOut").values()
    assert channels[log_panel["topicToRender"]][0] in LOG_SCHEMAS
    plotted = {split_path(s["value"])[0] for p in panels(layout, "Plot").values() for s in p["paths"]}
    assert plotted <= set(channels), f"plotted topics not in the log: {plotted - set(channels)}"
    # the helper a live-view check uses (its advertised channels against the layout) finds the same
    assert layout_topics(layout) == shown | plotted | {log_panel["topicToRender"], "/tf"}


def test_every_plotted_message_path_is_a_numeric_field_of_its_channels_schema(channels):
    layout = json.loads(SHIPPED.read_text())
    plotted = [s["value"] for p in panels(layout, "Plot").values() for s in p["paths"]]
    for n in DEFAULT_SWARM:
        for field in ("error_m", "battery_v", "link_age_s"):
            assert f"/{n}/status.{field}" in plotted
    for path in plotted:
        topic, fields = split_path(path)
        schema, cls, data, _ = channels[topic]
        desc, value = cls.DESCRIPTOR, cls.FromString(data)
        for f in fields:
            fd = desc.fields_by_name.get(f)
            assert fd is not None, f"{path}: {schema} has no field {f!r} (it has {sorted(desc.fields_by_name)})"
            assert not fd.is_repeated, path
            value = getattr(value, f)
            desc = fd.message_type
        assert fd.type in NUMERIC, f"{path}: {fd.name} is not numeric"
        assert isinstance(value, float | int), path
    battery = channels["/cf1/status"][1].FromString(channels["/cf1/status"][2]).battery_v
    assert math.isfinite(battery) and battery > 3.0  # the decoded value is the real one, not a default


def test_the_live_view_offers_every_topic_of_the_layout_with_the_logs_schema(channels):
    live_topics = pytest.importorskip("groundstation.record.live_topics")  # the live view's channels (--viz foxglove)
    live = {topic: (name, encoding, data) for topic, name, encoding, data in live_topics.live_channels(DEFAULT_SWARM)}
    for topic in layout_topics(foxglove_layout(DEFAULT_SWARM)):
        assert topic in live, f"the live view has no {topic}"
        assert live[topic] == (channels[topic][0], "protobuf", channels[topic][3]), topic


def test_the_layout_has_the_keys_and_panel_types_foxglove_reads():
    layout = foxglove_layout(DEFAULT_SWARM)
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    assert layout["playbackConfig"]["speed"] == 1.0
    leaves = []

    def walk(node):
        if isinstance(node, str):
            leaves.append(node)
            return
        assert set(node) == {"direction", "first", "second", "splitPercentage"}, node
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
        walk(node["first"])
        walk(node["second"])

    walk(layout["layout"])
    assert sorted(leaves) == sorted(layout["configById"]), "every panel shown once, nothing else"
    assert {pid.split("!")[0] for pid in leaves} == {"3D", "Plot", "RosOut"}
    # Plot: the keys of Plot's defaultConfig (v1.87 panels/Plot/index.tsx), series as PlotPath
    for plot in panels(layout, "Plot").values():
        assert {
            "paths",
            "showXAxisLabels",
            "showYAxisLabels",
            "showLegend",
            "legendDisplay",
            "showPlotValuesInLegend",
            "isSynced",
            "xAxisVal",
            "sidebarDimension",
            "foxglovePanelTitle",
        } <= set(plot)
        assert plot["xAxisVal"] == "timestamp" and plot["legendDisplay"] in ("floating", "top", "left", "none")
        for s in plot["paths"]:
            assert isinstance(s["value"], str) and s["enabled"] is True
            assert s["timestampMethod"] in ("receiveTime", "headerStamp")
    # 3D: RendererConfig's required keys (v1.87 panels/ThreeDeeRender/IRenderer.ts)
    (three_d,) = panels(layout, "3D").values()
    assert {
        "cameraState",
        "followTf",
        "followMode",
        "scene",
        "transforms",
        "topics",
        "layers",
        "publish",
        "imageMode",
    } <= set(three_d)
    assert set(three_d["cameraState"]) == {
        "distance",
        "perspective",
        "phi",
        "target",
        "targetOffset",
        "targetOrientation",
        "thetaOffset",
        "fovy",
        "near",
        "far",
    }
    assert three_d["followTf"] == "world" and three_d["followMode"] in ("follow-pose", "follow-position", "follow-none")
    (grid,) = three_d["layers"].values()
    assert grid["layerId"] == "foxglove.Grid" and grid["instanceId"] in three_d["layers"]
    # Log panel (legacy type name RosOut): its Config (v1.87 panels/Log)
    (log_panel,) = panels(layout, "RosOut").values()
    assert isinstance(log_panel["searchTerms"], list) and isinstance(log_panel["minLogLevel"], int)


def test_any_swarm_gets_each_uav_once_in_every_plot_and_in_the_3d_view_with_one_colour(tmp_path):
    names = ("alpha", "uav.2", "x-y", "b")  # "uav.2" needs a quoted topic in a message path
    layout = json.loads(write_layout(tmp_path / "l.json", names).read_text())
    assert message_path("/uav.2/status", "battery_v") == '"/uav.2/status".battery_v'
    assert split_path(message_path("/uav.2/status", "battery_v")) == ("/uav.2/status", ["battery_v"])
    uav_plots = [p for pid, p in panels(layout, "Plot").items() if pid != "Plot!swarm"]
    assert len(uav_plots) == 3
    three_d = layout["configById"]["3D!swarm"]
    for plot in uav_plots:
        topics = [split_path(s["value"])[0] for s in plot["paths"]]
        assert topics == [f"/{n}/status" for n in names]
        colours = [s["color"] for s in plot["paths"]]
        assert colours == [three_d["topics"][f"/{n}/pose"]["color"] for n in names]
        assert len(set(colours)) == len(names)
    assert {"/uav.2/status", "/uav.2/pose", "/x-y/status"} <= layout_topics(layout)
    with pytest.raises(ValueError, match="repeat"):
        foxglove_layout(("cf1", "cf1"))


def test_the_tool_and_gs_replay_write_the_layout_for_the_logs_uavs(sim_log, tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("foxglove_layout_tool", ROOT / "tools" / "foxglove_layout.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.main(["--log", str(sim_log), "-o", str(tmp_path / "t.json")]) == 0
    assert (tmp_path / "t.json").read_text() == SHIPPED.read_text()
    assert tool.main(["--uavs", "6", "-o", str(tmp_path / "six.json")]) == 0
    six = json.loads((tmp_path / "six.json").read_text())
    assert "/cf6/pose" in six["configById"]["3D!swarm"]["topics"]

    # gs replay's own work (summary, figures) is tested elsewhere; here only what the flag adds
    import groundstation.analysis.figure_process as figure_process
    import groundstation.analysis.replay as replay
    from groundstation.apps.cli import main

    replayed = []
    monkeypatch.setattr(figure_process.FigureProcess, "start", staticmethod(lambda **kw: None))
    monkeypatch.setattr(replay, "run_replay", lambda log, out, **kw: replayed.append(log) or {})
    out = tmp_path / "replay" / "fx.json"
    assert main(["replay", str(sim_log), "--foxglove-layout", str(out), "--quiet"]) == 0
    assert out.read_text() == SHIPPED.read_text() and replayed == [str(sim_log)]
    (tmp_path / "a_file").write_text("")
    assert main(["replay", str(sim_log), "--foxglove-layout", str(tmp_path / "a_file" / "x.json")]) == 2
    assert replayed == [str(sim_log)]  # the unwritable layout stops gs replay (one line, exit 2) before its work
