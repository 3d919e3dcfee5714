"""The figures drawn faster: in a second process (the same PNGs as in-process), from min/max
envelopes of long series (every extreme kept), and the replay's post-filter applied in the child
only to the drawn fields with the same numbers as analysis.replay.filtered_arrays."""

import os
import signal
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from groundstation.analysis.decimate import envelope
from groundstation.analysis.figure_process import FigureProcess, _replay_arrays
from groundstation.analysis.figures import write_figures
from groundstation.analysis.replay import filtered_arrays
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.trace import TickRecord, Trace


def _arrays(n_uav=3, n_ticks=120, truth=True):
    trace = Trace(names_for(n_uav))
    for item in synthetic_records(n_uav, n_ticks, truth=truth):
        (trace.put if isinstance(item, TickRecord) else trace.event)(item)
    return trace.arrays()


def test_an_envelope_keeps_every_bins_extremes_in_time_order_and_whole_nan_bins_as_gaps():
    rng = np.random.default_rng(1)
    t = np.arange(50_000) * 0.05
    y = np.sin(t / 40) + rng.normal(0, 0.01, len(t))
    y[1234] = 7.0  # a one-sample spike: striding would drop it
    y[30_000:30_200] = np.nan  # a gap of several bins
    to, yo = envelope(t, y, bins=1000)
    assert len(to) <= 2000 and np.all(np.diff(to) >= 0)
    assert np.nanmax(yo) == 7.0 and np.nanmin(yo) == np.nanmin(y)
    assert np.isnan(yo).any()
    ys = np.stack([y, -y], axis=1)
    tc, yc = envelope(t, ys, bins=1000)
    assert yc.shape == tc.shape == (len(to), 2)
    assert np.nanmin(yc[:, 1]) == -7.0
    short_t, short_y = envelope(t[:100], y[:100], bins=1000)
    assert short_t is t[:100] or np.array_equal(short_t, t[:100])  # a short series is drawn whole


def test_envelope_bands_outline_every_bins_extremes_and_split_at_whole_nan_bins():
    from groundstation.analysis.decimate import envelope_bands

    rng = np.random.default_rng(2)
    k = 150_000  # bins of 150 samples: 16 chunks of CHUNK_BINS bins
    t = np.arange(k) * 0.05
    y = np.stack([np.sin(t / 40) + rng.normal(0, 0.01, k), rng.normal(0, 1, k)], axis=1)
    y[1234, 0] = 7.0  # a one-sample spike
    y[99_000:99_800, 0] = np.nan  # a gap of several bins
    bands = envelope_bands(t, y, bins=1000)
    assert len(bands) == 2 and [len(b) for b in bands] == [2, 1]  # the gap splits column 0
    for j, runs in enumerate(bands):
        v = np.concatenate(runs)
        assert v[:, 1].max() == np.nanmax(y[:, j]) and v[:, 1].min() == np.nanmin(y[:, j])
        assert np.isin(v[:, 0], t).all()  # every vertex a sample, at its own time
    assert any((r[:, 1] == 7.0).any() for r in bands[0])
    by_rows = envelope_bands(t, lambda rows: y[rows], bins=1000)  # computed CHUNK_BINS bins at a time
    assert all(np.array_equal(a, b) for ra, rb in zip(bands, by_rows) for a, b in zip(ra, rb))
    assert envelope_bands(t[:2000], y[:2000], bins=1000) is None  # short: drawn whole


def test_a_long_series_is_drawn_as_one_band_a_column_with_its_label_on_a_line():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import PathPatch

    from groundstation.analysis.decimate import plot_envelope

    t = np.arange(10_000) * 0.05
    y = np.stack([np.sin(t), np.cos(t) + 5], axis=1)
    fig, ax = plt.subplots()
    lines = plot_envelope(ax, t, y, ["a", "b"], lw=0.8)
    patches = [c for c in ax.get_children() if isinstance(c, PathPatch)]
    assert [ln.get_label() for ln in lines] == ["a", "b"] and all(len(ln.get_xdata()) == 0 for ln in lines)
    assert [p.get_facecolor() for p in patches] == [matplotlib.colors.to_rgba(ln.get_color()) for ln in lines]
    lo, hi = ax.get_ylim()
    assert lo < -1 and hi > 6  # autoscaled to the bands
    assert all(isinstance(h, Line2D) for h in ax.get_legend_handles_labels()[0])
    plt.close(fig)
    fig, ax = plt.subplots()
    assert len(plot_envelope(ax, t[:100], y[:100], ["a", "b"])[0].get_xdata()) == 100  # short: whole lines
    plt.close(fig)


@pytest.mark.parametrize("truth", [True, False])
def test_the_figure_child_filters_the_drawn_fields_to_the_same_numbers_as_filtered_arrays(truth):
    a = _arrays(truth=truth)
    ref = filtered_arrays(a, 20.0, 2.0, 4)
    data = {
        f: getattr(a, f)
        for f in (
            "t_s",
            "t_track_s",
            "phase",
            "active",
            "target_pos_m",
            "target_true_pos_m",
            "best_pos_m",
            "est_vel_m_s",
            "target_vel_m_s",
        )
    }
    plotted, _ = _replay_arrays({**data, "names": a.names, "events": a.events}, (20.0, 2.0, 4))
    np.testing.assert_array_equal(plotted.best_pos_m, ref.best_pos_m)
    for f in ("est_vel_m_s", "target_vel_m_s"):  # drawn in x-y only: z is not filtered
        np.testing.assert_array_equal(getattr(plotted, f)[..., :2], getattr(ref, f)[..., :2])
        assert np.isnan(getattr(plotted, f)[..., 2]).all()
    tgt = lambda x: np.where(np.isfinite(x.target_true_pos_m), x.target_true_pos_m, x.target_pos_m)  # noqa: E731
    np.testing.assert_array_equal(tgt(plotted), tgt(ref))


@pytest.mark.slow  # a child importing matplotlib; the gs sim CLI test runs this path by default
@pytest.mark.parametrize("workers", [1, 2])  # 2: the child forks to draw the second figure
def test_figures_from_the_second_process_are_the_same_pngs_as_drawn_in_process(tmp_path, workers):
    a = _arrays()
    cfg = SimpleNamespace(name="unit")
    fp = FigureProcess.start(workers=workers)
    assert fp is not None
    fp.submit_sim(a, tmp_path / "child", SimpleNamespace(**_cfg_view()))
    paths = fp.wait()
    here = write_figures(a, tmp_path / "here", cfg)
    assert [p.name for p in paths] == [p.name for p in here]
    for p, q in zip(paths, here):
        assert p.read_bytes() == q.read_bytes(), p.name


def _cfg_view():
    safety = SimpleNamespace(min_separation_m=0.3, collision_distance_m=0.15)
    return {"name": "unit", "safety": safety, "scheduler": SimpleNamespace(rate_hz=20)}


@pytest.mark.slow
def test_a_figure_process_without_a_job_is_ended_by_close_while_still_importing():
    """A run that fails before its figures (a refused config) must not wait for a child still
    importing matplotlib: close() terminates it (one child, whatever the drawing processes), and
    none is left running."""
    fp = FigureProcess.start(workers=2)
    fp.close()
    assert len(fp._procs) == 1
    assert all(p.returncode in (0, -signal.SIGTERM) for p in fp._procs), [p.returncode for p in fp._procs]


def test_pair_distances_per_axis_are_bitwise_np_linalg_norm():
    from groundstation.analysis.metrics import pair_distances_m

    rng = np.random.default_rng(3)
    pos = rng.normal(0, 3, (200, 12, 3))
    pos[17, 4] = np.nan
    i, j = np.triu_indices(12, 1)
    want = np.linalg.norm(pos[:, i] - pos[:, j], axis=2)
    np.testing.assert_array_equal(pair_distances_m(pos, i, j), want)


@pytest.mark.slow  # a child importing matplotlib (~1 s)
def test_the_figure_child_imports_the_installed_gs_not_a_checkout_in_the_working_directory(tmp_path, monkeypatch):
    marker = tmp_path / "imported"
    pkg = tmp_path / "groundstation"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(f"open({str(marker)!r}, 'w').close()\nraise SystemExit(3)\n")
    monkeypatch.chdir(tmp_path)
    fp = FigureProcess.start(workers=1)
    assert fp is not None
    child = fp._procs[0]
    child.stdin.close()  # no job: the child exits once it has imported its libraries
    assert child.wait(timeout=120) == 0
    child.stdout.close()
    assert not marker.exists()


def test_shares_are_drawn_in_forks_at_once_and_every_path_comes_back():

    from groundstation.analysis.figure_process import _draw_shares

    me = os.getpid()
    got = _draw_shares(lambda share: [f"{name}@{os.getpid() == me}" for name in share], (("a", "b"), ("c",), ("d",)))
    assert got == ["a@True", "b@True", "c@False", "d@False"]  # the first share here, the others forked


def test_a_failing_drawing_fork_fails_the_whole_job():

    from groundstation.analysis.figure_process import _draw_shares

    me = os.getpid()

    def draw(share):
        if os.getpid() != me:
            raise ValueError("a broken figure")
        return list(share)

    with pytest.raises(RuntimeError, match="drawing fork failed"):
        _draw_shares(draw, (("a",), ("b",)))


def test_the_filtered_fields_both_shares_read_are_filtered_before_the_fork():
    from groundstation.analysis.figure_process import REPLAY_SHARES, _shared_fields

    assert sorted(_shared_fields(REPLAY_SHARES)) == ["best_pos_m", "target_pos_m", "target_true_pos_m"]
    assert _shared_fields((("xy_tracks.png", "velocity_errors.png"),)) == []


@pytest.mark.slow  # ~2 s: the orphaned fork is reaped by init, which psutil waits for
def test_a_terminated_drawing_process_ends_its_forks_with_it(tmp_path):
    import signal
    import subprocess

    import psutil

    code = (
        "import os, signal, sys\n"
        "from groundstation.analysis.figure_process import _draw_shares\n"
        "me = os.getpid()\n"
        "def draw(share):\n"
        "    if os.getpid() != me:\n"
        "        print(os.getpid(), flush=True)\n"  # the fork says who it is, then waits for ever
        "    signal.pause()\n"
        "_draw_shares(draw, (('a',), ('b',)))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        fork = psutil.Process(int(proc.stdout.readline()))
        proc.terminate()
        assert proc.wait(timeout=30) == -signal.SIGTERM
        _, alive = psutil.wait_procs([fork], timeout=10)
        assert alive == []
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.slow  # a child importing matplotlib
@pytest.mark.parametrize(
    ("n_ticks", "ahead"),
    [
        (120, None),  # whole lines
        (2500, None),  # envelopes (> 2 x ENVELOPE_BINS)
        (2500, (20.0, 2.0, 4)),  # filtered ahead with the job's settings
        (2500, (20.0, 1.0, 4)),  # ... with other ones: filtered again with the job's
    ],
)
def test_replay_figures_drawn_by_two_processes_are_the_same_pngs_as_drawn_in_process(tmp_path, n_ticks, ahead):
    from groundstation.analysis.replay import _write_replay_figures_here

    a = _arrays(n_ticks=n_ticks)
    cfg = SimpleNamespace(**_cfg_view(), replay=SimpleNamespace(cutoff_hz=2.0, filter_order=4))
    fp = FigureProcess.start(replay=True, workers=2)
    assert fp is not None
    fp.send_replay_arrays(a, filter_ahead=ahead)
    fp.submit_replay_job(tmp_path / "child", cfg, filter=True, fs_hz=20.0)
    paths = fp.wait()
    here = _write_replay_figures_here(a, tmp_path / "here", cfg, True, 20.0)
    assert [p.name for p in paths] == [p.name for p in here] and len(here) == 6
    for p, q in zip(paths, here):
        assert p.read_bytes() == q.read_bytes(), p.name


def test_the_filter_settings_sent_ahead_are_the_logged_configs_or_none():
    from groundstation.analysis.replay import _filter_ahead

    logged = {"scheduler": {"rate_hz": 20}, "replay": {"cutoff_hz": 5, "filter_order": 4}}
    assert _filter_ahead(logged) == (20.0, 5.0, 4)
    assert _filter_ahead({"scheduler": {"rate_hz": 20}}) is None  # an older log: the job decides
    assert _filter_ahead({**logged, "replay": {"cutoff_hz": "x", "filter_order": 4}}) is None


@pytest.mark.parametrize("n", [12, 13])
def test_a_large_swarm_gets_one_legend_entry_for_all_its_uavs_not_one_each(n):
    # a hundred names covered the plot (gs sim --uavs 100); a team of up to 12 keeps its names
    from groundstation.analysis.figures import _plt, _tracks_figure
    from groundstation.analysis.replay_figures import _velocity_errors_figure

    a = _arrays(n_uav=n, n_ticks=40)
    plt = _plt()
    tracks = _tracks_figure(plt, a, a.best_pos_m, a.target_pos_m, "unit")
    velocities = _velocity_errors_figure(plt, a)
    legends = [[t.get_text() for t in f.axes[0].get_legend().get_texts()] for f in (tracks, velocities)]
    from matplotlib.colors import to_hex

    colours = [to_hex(ln.get_color()) for ln in tracks.axes[0].get_lines()[1::2]]  # [0]: the target's
    plt.close("all")
    if n <= 12:
        assert legends == [["target", *a.names], list(a.names)]
    else:
        assert legends == [["target", f"{n} UAVs, a line each"], [f"{n} UAVs, a line each"]]
        assert (
            colours[0] == to_hex("0.45") and colours[1] == "#1f77b4"
        )  # the stand-in is grey; cf1 keeps the first colour
