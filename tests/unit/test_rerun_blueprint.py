"""The Rerun blueprints and the replay's plot timelines (groundstation.apps.liveview)."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from groundstation.apps import liveview  # noqa: E402
from groundstation.record.reader import read_log  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "gs_log_1_3uav_60ticks.mcap"


def test_the_replay_plots_are_on_the_timeline_the_viewer_opens_on():
    # before: run_time and message_publish_time only, the viewer on message_log_time: empty plots
    arrays, _, meta = read_log(FIXTURE)
    timeline, indexes = liveview.replay_timelines(arrays, int(meta["read"]["epoch_offset_ns"]))
    names = [c.timeline_name() for c in indexes]
    assert timeline == "message_log_time" and {"message_log_time", "message_publish_time", "run_time"} <= set(names)
    bp = liveview.replay_blueprint(arrays.names, timeline)
    assert bp.time_panel.timeline == "message_log_time"
    assert liveview.replay_timelines(arrays, None)[0] == "run_time"  # no clock: the plots' own timeline


def test_both_blueprints_arrange_a_3d_view_and_five_plots_naming_every_uav():
    names = ("cf1", "cf2", "cf3")
    for bp, prefix in ((liveview.live_blueprint(names), "/health"), (liveview.replay_blueprint(names), "/plots")):
        left, right = bp.root_container.contents
        assert type(left.contents[0]).__name__ == "Spatial3DView"
        assert [type(v).__name__ for v in right.contents] == ["TimeSeriesView"] * 5
        assert bp.time_panel.timeline in (liveview.TIMELINE, "message_log_time")
        assert not bp.auto_views and not bp.auto_layout


def test_min_distance_is_the_smallest_distance_between_active_uavs():
    rng = np.random.default_rng(3)
    pos = rng.normal(size=(50, 5, 3))
    active = rng.random((50, 5)) > 0.3
    got = liveview.min_distance_m(pos, active)
    for k in range(50):
        idx = np.flatnonzero(active[k])
        d = [np.linalg.norm(pos[k, i] - pos[k, j]) for a, i in enumerate(idx) for j in idx[a + 1 :]]
        assert (np.isnan(got[k]) and not d) or got[k] == pytest.approx(min(d))
