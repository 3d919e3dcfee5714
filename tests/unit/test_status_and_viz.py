"""The terminal status and the Rerun live view as Recorders (no display, no network)."""

import io

import pytest

from groundstation.apps.status import TerminalStatus
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.trace import Event, TickRecord


class FakeWall:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def feed(rec, items, wall=None, dt=0.05):
    for it in items:
        if isinstance(it, TickRecord):
            rec.put(it)
            if wall is not None:
                wall.t += dt
        else:
            rec.event(it)
    rec.close()


def test_the_status_refreshes_at_most_refresh_hz_times_per_wall_second():
    wall, out = FakeWall(), io.StringIO()
    st = TerminalStatus(names_for(3), out, refresh_hz=4.0, wall_clock=wall, tty=False)
    feed(st, [r for r in synthetic_records(3, 200) if isinstance(r, TickRecord)], wall)  # 10 s of ticks
    assert 30 <= st.refreshes <= 41  # at most 4 per second, plus the final draw at close


def test_the_status_table_shows_each_uav_its_state_battery_link_age_and_error():
    out = io.StringIO()
    st = TerminalStatus(names_for(2), out, refresh_hz=1000.0, wall_clock=FakeWall(), tty=False)
    recs = [r for r in synthetic_records(2, 30) if isinstance(r, TickRecord)]
    st.put(recs[25])
    text = out.getvalue()
    assert "cf1" in text and "cf2" in text and "tracking" in text
    assert "batt V" in text and "link ms" in text and "err m" in text
    rows = {line.split()[0]: line.split() for line in text.splitlines() if line.startswith("cf")}
    for i, name in enumerate(names_for(2)):  # each row's battery cell is that UAV's voltage, to 10 mV
        assert rows[name][2] == f"{recs[25].snapshot.battery_v[i]:.2f}"
    assert 3.0 < float(rows["cf1"][2]) < 4.3  # a voltage (V), not a link age in ms or an error in m


def test_events_are_printed_with_level_and_uav():
    out = io.StringIO()
    st = TerminalStatus(names_for(2), out, wall_clock=FakeWall(), tty=False)
    st.event(Event(3.0, "failure_detected", "cf2", "cf2 dropped", "warning"))
    assert "[WARNING]" in out.getvalue() and "cf2 failure_detected: cf2 dropped" in out.getvalue()


def test_the_progress_style_rewrites_one_line_on_a_terminal():
    out = io.StringIO()
    st = TerminalStatus(
        names_for(2), out, style="progress", refresh_hz=1000.0, duration_s=60, wall_clock=FakeWall(), tty=True
    )
    recs = [r for r in synthetic_records(2, 5) if isinstance(r, TickRecord)]
    feed(st, recs)
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    assert "\r\x1b[2K" in text and "/60 s" in text


def test_the_live_view_without_a_display_falls_back_to_an_rrd_file(tmp_path, monkeypatch):
    from groundstation.apps.liveview import open_live_view

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    view = open_live_view(names_for(3), "spawn", out_dir=tmp_path)
    assert view.sink == {"mode": "rrd", "rrd": str(tmp_path / "live.rrd")}
    feed(view, list(synthetic_records(3, 20)))
    assert (tmp_path / "live.rrd").stat().st_size > 0


def test_the_live_view_writes_uavs_target_trails_and_health_plots_to_an_rrd(tmp_path):
    from groundstation.apps.liveview import RerunLiveView

    path = tmp_path / "v.rrd"
    view = RerunLiveView(names_for(3), f"rrd:{path}")
    feed(view, list(synthetic_records(3, 40)))
    entities = rrd_entities(path)
    for e in (
        "/world/uav/cf1",
        "/world/target",
        "/world/trails",
        "/world/centre",
        "/health/cf2/battery_v",
        "/swarm/lyapunov",
        "/timing/work_ms",
        "/events",
    ):
        assert e in entities, e
    assert entities["/world/uav/cf2"] >= 39


def test_an_unknown_viz_mode_raises_viz_error(tmp_path):
    from groundstation.apps.liveview import RerunLiveView, VizError

    with pytest.raises(VizError, match="spawn, rrd:FILE, web"):
        RerunLiveView(names_for(1), "vnc")


def rrd_entities(path) -> dict[str, int]:
    """entity path -> number of temporal rows in an .rrd file."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for ch in RrdReader(str(path)).stream().to_chunks():
        if not ch.is_static:
            counts[ch.entity_path] = counts.get(ch.entity_path, 0) + ch.num_rows
    return counts


def test_the_status_on_a_plain_stream_is_plain_lines_without_escape_codes():
    wall, out = FakeWall(), io.StringIO()
    st = TerminalStatus(names_for(3), out, refresh_hz=4.0, wall_clock=wall, tty=False)
    recs = [r for r in synthetic_records(3, 30) if isinstance(r, TickRecord)]
    st.put(recs[20])
    st.event(Event(3.0, "failure_detected", "cf2", "cf2 dropped " + "x" * 120, "warning"))
    wall.t += 1.0
    st.put(recs[21])
    st.close()
    text = out.getvalue()
    assert "\x1b" not in text and "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 3 * (2 + 3) + 1  # three drawings (the last at close) of head, header, 3 UAVs; the event
    assert lines[5].startswith("[WARNING]") and lines[5].endswith("x" * 120)  # one line, never wrapped
    assert lines[0].startswith("track") and "late ticks" in lines[0]


def test_the_table_on_a_terminal_is_redrawn_in_place_with_events_printed_above_it():
    out = io.StringIO()
    st = TerminalStatus(names_for(3), out, refresh_hz=1000.0, wall_clock=FakeWall(), tty=True)
    recs = [r for r in synthetic_records(3, 30) if isinstance(r, TickRecord)]
    st.put(recs[20])
    first = out.getvalue()
    height = first.count("\n") + 1  # the drawing ends without a newline: the cursor stays on its last line
    assert "cf3" in first.splitlines()[-1]
    st.event(Event(3.0, "failure_detected", "cf2", "cf2 dropped", "warning"))
    after = out.getvalue()[len(first) :]
    erase = "\r\x1b[2K" + "\x1b[1A\x1b[2K" * (height - 1)  # back to the drawing's first line, clearing it
    assert after.startswith(erase + "[WARNING]")
    assert "cf1" in after.split("cf2 dropped", 1)[1]  # the table comes back below the event
    st.close()
    assert out.getvalue().endswith("\n")


def test_quiet_adds_no_status_and_otherwise_a_status_on_stderr(tmp_path):
    import sys
    from types import SimpleNamespace

    from groundstation.apps.runner import run_recorders
    from groundstation.config import load_config

    cfg = load_config(overrides=["recording.enabled=false"])
    for quiet, expected in ((True, 0), (False, 1)):
        args = SimpleNamespace(quiet=quiet, viz=None)
        recs = run_recorders(args, cfg, tmp_path, "progress", realtime=False)(names_for(2), None)
        status = [r for r in recs if isinstance(r, TerminalStatus)]
        assert len(status) == expected
        assert all(s.stream is sys.stderr and s.style == "progress" for s in status)


def test_viz_twice_opens_a_rerun_and_a_foxglove_view_side_by_side(tmp_path):
    from types import SimpleNamespace

    from groundstation.apps.foxglove_live import FoxgloveLiveView
    from groundstation.apps.liveview import RerunLiveView
    from groundstation.apps.runner import close_all, run_recorders
    from groundstation.config import load_config

    cfg = load_config(overrides=["recording.enabled=false", "viz.foxglove.port=0"])
    args = SimpleNamespace(quiet=True, viz=[f"rrd:{tmp_path / 'live.rrd'}", "foxglove"])
    recs = run_recorders(args, cfg, tmp_path, "progress", realtime=True)(names_for(2), None)
    try:
        for r in synthetic_records(n_uav=2, n_ticks=5):
            for view in recs:
                (view.put if isinstance(r, TickRecord) else view.event)(r)
    finally:
        assert close_all(recs) == []
    assert sum(isinstance(r, RerunLiveView) for r in recs) == sum(isinstance(r, FoxgloveLiveView) for r in recs) == 1
    assert (tmp_path / "live.rrd").stat().st_size > 0


@pytest.mark.parametrize("modes", [["web", "spawn"], ["foxglove", "foxglove:127.0.0.1:0"]])
def test_two_views_of_one_kind_are_refused_in_one_line(tmp_path, capsys, modes):
    from groundstation.apps.cli import main

    argv = ["sim", "--quiet", "--duration", "0.5", "--out", str(tmp_path)]
    assert main([*argv, *(a for m in modes for a in ("--viz", m))]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "at most one Rerun view and one Foxglove view" in err[0]
