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
    assert "4.0" in text  # battery voltage around 4.07 V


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
