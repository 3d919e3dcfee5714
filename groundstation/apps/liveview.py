"""Rerun: the live view (a `Recorder`) and sending a flight log to a Rerun viewer. The only module
that imports rerun.

Three sinks, by mode string: `spawn` (a viewer window; an .rrd file when there is no display),
`rrd:FILE`, and `web`: a `rerun --serve-web --bind 127.0.0.1` child process fed over gRPC on
loopback, because the SDK's own servers bind every interface. Logging runs on a worker thread that
drops ticks when it falls behind: the 20 Hz loop only enqueues. What is logged: docs/logging.md.
"""

from __future__ import annotations

import atexit
import logging
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from groundstation.core.errors import GsError
from groundstation.core.types import UavMode
from groundstation.record.trace import Event, TickRecord, TraceArrays

log = logging.getLogger(__name__)

APP_ID = "gs"
TIMELINE = "message_log_time"
MODE_COLOURS = {
    UavMode.IDLE: (150, 150, 150),
    UavMode.TAKING_OFF: (80, 160, 255),
    UavMode.TRACKING: (40, 200, 80),
    UavMode.HOLDING: (240, 200, 40),
    UavMode.FAILED: (230, 40, 40),
    UavMode.LANDING: (200, 120, 255),
    UavMode.LANDED: (110, 110, 110),
}
_STOP = object()
LIVE_FLUSH_S = 0.1  # the live view's chunk batching (see _recording)
TRAIL_HZ = 4.0  # how often the live view re-sends the trails (the points themselves go every tick)


class VizError(GsError):
    """The Rerun view cannot be started (bad mode, viewer missing)."""


def has_display() -> bool:
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def rerun_executable() -> str:
    """The `rerun` CLI of this environment (beside the Python, else on PATH)."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return str(beside)
    found = shutil.which("rerun")
    if not found:
        raise VizError("the rerun CLI is not installed (pip install rerun-sdk)")
    return found


class WebViewer:
    """A `rerun --serve-web` child bound to 127.0.0.1: web viewer on `web_port`, gRPC on `grpc_port`."""

    def __init__(
        self,
        files: tuple[str, ...] = (),
        web_port: int | None = None,
        grpc_port: int | None = None,
        memory_limit: str = "512MiB",
        timeout_s: float = 15.0,
    ):
        self.host = "127.0.0.1"
        self.web_port = web_port or free_port()
        self.grpc_port = grpc_port or free_port()
        cmd = [
            rerun_executable(),
            "--serve-web",
            "--bind",
            self.host,
            "--port",
            str(self.grpc_port),
            "--web-viewer-port",
            str(self.web_port),
            "--server-memory-limit",
            memory_limit,
            *files,
        ]
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
        )
        atexit.register(self.close)  # whatever ends gs (an error, SIGTERM/SIGHUP unwinding), not the viewer
        self._wait_listening(timeout_s)
        self.grpc_url = f"rerun+http://{self.host}:{self.grpc_port}/proxy"
        self.url = (
            f"http://{self.host}:{self.web_port}/?url=rerun%2Bhttp%3A%2F%2F{self.host}%3A{self.grpc_port}%2Fproxy"
        )
        log.warning("Rerun web viewer (loopback only): %s", self.url)

    def _wait_listening(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace")[-500:]
                raise VizError(f"rerun --serve-web exited with {self.proc.returncode}: {err}")
            try:
                with socket.create_connection((self.host, self.web_port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.1)
        self.close()
        raise VizError(f"rerun --serve-web did not listen on {self.host}:{self.web_port} within {timeout_s} s")

    def wait(self) -> None:
        """Block until the viewer process ends or Ctrl-C."""
        try:
            self.proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Stop the viewer: its whole process group (the `rerun` entry point is a Python wrapper
        around the real binary, which would outlive a plain terminate)."""
        atexit.unregister(self.close)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(timeout=5)
                if not _group_alive(self.proc.pid):
                    break
            except subprocess.TimeoutExpired:
                continue
            time.sleep(0.2)
        if self.proc.stderr:
            self.proc.stderr.close()


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _recording(recording_id: str, flush_s: float | None = None):
    """`flush_s`: how long the SDK gathers rows into one chunk. The live view's ~30 entities a tick
    made ~600 small chunks a second at the default 8 ms, more than a software-rendered web viewer
    ingests (it fell minutes behind); a few larger chunks a second arrive as fast and cost less."""
    import rerun as rr

    batcher = rr.ChunkBatcherConfig(flush_tick=flush_s) if flush_s else None
    return rr.RecordingStream(APP_ID, recording_id=recording_id, batcher_config=batcher)


# One colour per UAV for its plot lines (and its box in a replay), distinct from the mode colours'
# meaning and from the target's orange.
UAV_PALETTE = (
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (23, 190, 207),
    (227, 119, 194),
    (188, 189, 34),
    (140, 86, 75),
    (127, 127, 127),
)
TARGET_COLOUR = (255, 80, 0)
CENTRE_COLOUR = (255, 0, 255)
UAV_RADIUS_M = 0.08  # drawn size: a Crazyflie is ~0.1 m across; smaller vanishes at room scale
TARGET_RADIUS_M = 0.12
CENTRE_RADIUS_M = 0.05
# The 3-D eye: behind and above the point it looks at, far enough for a 4-8 UAV formation
# (ring radius ~0.6 m) and a few metres of the target's path.
EYE_OFFSET_M = (-2.3, -2.7, 2.1)


def uav_colour(i: int) -> tuple[int, int, int]:
    return UAV_PALETTE[i % len(UAV_PALETTE)]


def _eye(look_at_m, tracking: str | None, scale: float = 1.0):
    import rerun.blueprint as rrb

    look = np.asarray(look_at_m, float)
    return rrb.EyeControls3D(
        kind="Orbital",
        position=look + scale * np.asarray(EYE_OFFSET_M),
        look_target=look,
        eye_up=(0.0, 0.0, 1.0),
        tracking_entity=tracking,
    )


def _plots(title: str, paths, **kw):
    import rerun.blueprint as rrb

    return rrb.TimeSeriesView(name=title, origin="/", contents=list(paths), **kw)


def _layout(view_3d, events_path: str, plots, timeline: str):
    """The arrangement both views share: a large 3-D view with the event log under it (left,
    3/5 of the width), the plots stacked on the right; side panels collapsed, timeline chosen."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(view_3d, rrb.TextLogView(origin=events_path, name="events"), row_shares=[5, 1]),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=timeline),
        auto_layout=False,
        auto_views=False,
    )


_SWARM_SERIES = {  # the swarm and timing series: label, colour
    "centroid_error": ("centre error", CENTRE_COLOUR),
    "min_distance_m": ("min distance", (60, 60, 60)),
    "lateness_ms": ("lateness", (230, 40, 40)),
    "work_ms": ("work", (30, 90, 230)),
}
_SWARM_SERIES_LIVE = {
    "/swarm/centroid_error_m": _SWARM_SERIES["centroid_error"],
    "/swarm/min_distance_m": _SWARM_SERIES["min_distance_m"],
    "/timing/lateness_ms": _SWARM_SERIES["lateness_ms"],
    "/timing/work_ms": _SWARM_SERIES["work_ms"],
}


def live_blueprint(names, look_at_m=(0.0, 0.0, 0.5)):
    """The live view's arrangement (entities as `RerunLiveView` logs them, docs/logging.md). The
    eye follows the formation centre, so the swarm stays in view as the target drives off."""
    import rerun.blueprint as rrb

    view_3d = rrb.Spatial3DView(
        origin="/world", name="swarm (3-D)", eye_controls=_eye(look_at_m, "/world/centre"), line_grid=True
    )
    plots = [
        _plots("distance to setpoint [m]", [f"/health/{n}/error_m" for n in names]),
        _plots("battery [V]", [f"/health/{n}/battery_v" for n in names]),
        _plots("link age [s]", [f"/health/{n}/link_age_s" for n in names]),
        _plots("swarm: centre error, min distance [m]", ["/swarm/centroid_error_m", "/swarm/min_distance_m"]),
        _plots("tick lateness, work [ms]", ["/timing/lateness_ms", "/timing/work_ms"]),
    ]
    return _layout(view_3d, "/events", plots, TIMELINE)


def replay_blueprint(names, timeline: str = "message_log_time", look_at_m=(0.0, 0.0, 0.5), eye_scale: float = 1.0):
    """`gs replay --rerun`'s arrangement: the MCAP importer's poses (`/<uav>/pose`, `/target/pose`,
    `/formation/centre`) with the shapes and tracks we add, and our `/plots` scalars. `timeline`:
    the one the plots are on (the importer's `message_log_time` when the log's clock is known).
    The eye is fixed on the whole flight (`replay_eye`): following the imported centre's pose put
    the eye inside its sphere in one of three runs."""
    import rerun.blueprint as rrb

    shown = [f"/{n}/pose" for n in names] + ["/target/pose", "/formation/centre", "/tracks/**"]
    view_3d = rrb.Spatial3DView(
        origin="/",
        contents=shown,
        name="swarm (3-D)",
        eye_controls=_eye(look_at_m, None, eye_scale),
        line_grid=True,
    )
    plots = [
        _plots("distance to setpoint, x-y [m]", [f"/plots/{n}/setpoint_error_xy_m" for n in names]),
        _plots("battery [V]", [f"/plots/{n}/battery_v" for n in names]),
        _plots("link age [s]", [f"/plots/{n}/link_age_s" for n in names]),
        _plots(
            "swarm: centre error, min distance [m]",
            ["/plots/swarm/centroid_error_xy_m", "/plots/swarm/min_distance_m"],
        ),
        _plots("tick lateness, work [ms]", ["/plots/timing/lateness_ms", "/plots/timing/work_ms"]),
    ]
    return _layout(view_3d, "/events", plots, timeline)


def connect_sink(rec, mode: str, fallback_rrd: Path | None, blueprint=None) -> dict:
    """Attach `rec` to the sink `mode`; returns what was opened ({mode, rrd?, url?, viewer?})."""
    if mode == "spawn" and not has_display():
        target = fallback_rrd or Path("live.rrd")
        log.warning(
            "no display for a Rerun window: recording the view to %s instead (open it with `rerun %s`)", target, target
        )
        mode = f"rrd:{target}"
    if mode == "spawn":
        rec.spawn(default_blueprint=blueprint)
        return {"mode": "spawn"}
    if mode.startswith("rrd:"):
        path = Path(mode[4:])
        if not mode[4:]:
            raise VizError("--viz rrd:FILE needs a file name")
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(path, default_blueprint=blueprint)
        return {"mode": "rrd", "rrd": str(path)}
    if mode == "web":
        viewer = WebViewer()
        rec.connect_grpc(viewer.grpc_url, default_blueprint=blueprint)
        return {"mode": "web", "url": viewer.url, "viewer": viewer}
    raise VizError(f"viz mode {mode!r} is not one of spawn, rrd:FILE, web")


class RerunLiveView:
    """A `Recorder` drawing the run live in Rerun (see the module docstring)."""

    def __init__(
        self,
        names,
        mode: str = "spawn",
        *,
        fallback_rrd: str | Path | None = None,
        trail_s: float = 10.0,
        rate_hz: float = 20.0,
        recording_id: str | None = None,
        queue_max: int = 100,
    ):
        import rerun as rr

        self._rr = rr
        self.names = tuple(names)
        self.rec = _recording(recording_id or f"live-{time.strftime('%Y%m%dT%H%M%S')}", flush_s=LIVE_FLUSH_S)
        self.sink = connect_sink(
            self.rec, mode, Path(fallback_rrd) if fallback_rrd else None, live_blueprint(self.names)
        )
        self._trail = {n: deque(maxlen=max(2, int(trail_s * rate_hz))) for n in (*self.names, "target")}
        self._trail_every = max(1, round(rate_hz / TRAIL_HZ))  # a trail re-sends all its points
        self._ticks = 0
        self._queue: queue.Queue = queue.Queue(maxsize=queue_max)
        self.dropped = 0
        self._offset_ns: int | None = None
        self._closed = False
        self.rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for i, name in enumerate(self.names):  # legends say which UAV, in its colour
            for quantity in ("battery_v", "link_age_s", "error_m"):
                self.rec.log(
                    f"/health/{name}/{quantity}", rr.SeriesLines(names=name, colors=uav_colour(i)), static=True
                )
        for path, (label, colour) in _SWARM_SERIES_LIVE.items():
            self.rec.log(path, rr.SeriesLines(names=label, colors=colour), static=True)
        self._thread = threading.Thread(target=self._run, name="rerun-live", daemon=True)
        self._thread.start()

    # Recorder protocol
    def put(self, record: TickRecord) -> None:
        self._offer(("tick", record))

    def event(self, event: Event) -> None:
        self._offer(("event", event))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout=10)
        try:
            self.rec.flush()
        finally:
            self.rec.disconnect()
            viewer = self.sink.get("viewer")
            if viewer is not None:
                viewer.close()

    def _offer(self, item) -> None:
        if self._closed:
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1  # a live view may skip frames; the log has them all

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            try:
                if item[0] == "tick":
                    self._log_tick(item[1])
                else:
                    self._log_event(item[1])
            except Exception:  # noqa: BLE001 - a broken view must not take the run down
                log.exception("live view: cannot log a %s; view stops updating", item[0])
                return

    def _time(self, t_s: float, t_track_s: float | None = None) -> None:
        if self._offset_ns is None:
            self._offset_ns = time.time_ns() - int(t_s * 1e9)
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(self._offset_ns + int(t_s * 1e9), "ns"))
        if t_track_s is not None and np.isfinite(t_track_s):
            self.rec.set_time("t_track", duration=t_track_s)

    def _log_event(self, e: Event) -> None:
        rr = self._rr
        self._time(e.t_s)
        level = {"info": rr.TextLogLevel.INFO, "warning": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR}.get(
            e.level, rr.TextLogLevel.INFO
        )
        self.rec.log("/events", rr.TextLog(f"{e.uav or 'gs'}: {e.kind}: {e.message}", level=level))

    def _log_tick(self, r: TickRecord) -> None:
        rr, rec = self._rr, self.rec
        self._time(r.t_s, r.t_track_s)
        self._ticks += 1
        draw_trails = self._ticks % self._trail_every == 1 or self._trail_every == 1
        s = r.snapshot
        active = np.asarray(r.active, bool)
        strips = []
        sp_idx = {n: k for k, n in enumerate(r.setpoints.names)} if r.setpoints is not None else {}
        for i, name in enumerate(self.names):
            p = s.pos_m[i]
            if np.all(np.isfinite(p)):
                self._trail[name].append(p.copy())
                rec.log(
                    f"/world/uav/{name}",
                    rr.Points3D([p], radii=UAV_RADIUS_M, colors=[MODE_COLOURS[r.modes[i]]], labels=[name]),
                )
            if len(self._trail[name]) > 1:
                strips.append(np.array(self._trail[name]))
            k = sp_idx.get(name)
            if k is not None:
                rec.log(
                    f"/world/uav/{name}/setpoint",
                    rr.Points3D([r.setpoints.pos_m[k]], radii=0.025, colors=[(255, 255, 255)]),
                )
            rec.log(f"/health/{name}/battery_v", rr.Scalars(float(s.battery_v[i])))
            rec.log(f"/health/{name}/link_age_s", rr.Scalars(float(min(s.t_s - s.stamp_s[i], 10.0))))
            if r.terms is not None and active[i]:
                rec.log(f"/health/{name}/error_m", rr.Scalars(float(np.linalg.norm(r.terms.e_m[i]))))
        if strips and draw_trails:
            rec.log("/world/trails", rr.LineStrips3D(strips, radii=0.01, colors=[(200, 200, 200)]))
        tg = r.target.pos_m
        if np.all(np.isfinite(tg)):
            self._trail["target"].append(np.asarray(tg, float).copy())
            rec.log(
                "/world/target", rr.Points3D([tg], radii=TARGET_RADIUS_M, colors=[TARGET_COLOUR], labels=["target"])
            )
            if len(self._trail["target"]) > 1 and draw_trails:
                rec.log(
                    "/world/target/trail",
                    rr.LineStrips3D([np.array(self._trail["target"])], radii=0.015, colors=[TARGET_COLOUR]),
                )
        pts = s.pos_m[active]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts):
            c = pts.mean(axis=0)
            rec.log("/world/centre", rr.Points3D([c], radii=CENTRE_RADIUS_M, colors=[CENTRE_COLOUR], labels=["centre"]))
            rec.log("/swarm/centroid_error_m", rr.Scalars(float(np.linalg.norm(c[:2] - np.asarray(tg)[:2]))))
        if len(pts) > 1:
            d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
            rec.log("/swarm/min_distance_m", rr.Scalars(float(d[np.triu_indices(len(pts), 1)].min())))
        rec.log("/swarm/n_active", rr.Scalars(float(active.sum())))
        if r.terms is not None:
            rec.log("/swarm/lyapunov", rr.Scalars(float(r.terms.lyapunov)))
        rec.log("/timing/lateness_ms", rr.Scalars(r.lateness_s * 1e3))
        rec.log("/timing/work_ms", rr.Scalars(r.work_s * 1e3))


def open_live_view(names, mode: str, *, out_dir: str | Path | None = None, rate_hz: float = 20.0) -> RerunLiveView:
    """The `--viz[=MODE]` live view; headless `spawn` falls back to OUT_DIR/live.rrd."""
    fallback = Path(out_dir) / "live.rrd" if out_dir is not None else None
    return RerunLiveView(names, mode, fallback_rrd=fallback, rate_hz=rate_hz)


# --- replay ------------------------------------------------------------------------------------


def replay_timelines(a: TraceArrays, epoch_offset_ns: int | None) -> tuple[str, list]:
    """The timelines `/plots` is sent on, and the one the viewer should open on. The MCAP importer
    puts the log on `message_log_time` and `message_publish_time` (Unix time) and the viewer opens
    on the first: scalars only on other timelines showed as empty -1..1 plots. So the plots go on
    both (a tick's publish time = offset + t_s; its log time is within the tick's work of that),
    plus `run_time` (seconds since the first tick)."""
    import rerun as rr

    indexes = [rr.TimeColumn("run_time", duration=a.t_s - a.t_s[0])]  # dense (t_track_s may be NaN)
    if epoch_offset_ns is None:
        return "run_time", indexes
    ns = (epoch_offset_ns + np.round(a.t_s * 1e9).astype(np.int64)).astype("datetime64[ns]")
    for name in ("message_log_time", "message_publish_time"):
        indexes.append(rr.TimeColumn(name, timestamp=ns))
    return "message_log_time", indexes


def min_distance_m(pos_m: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Per tick, the smallest distance between two active UAVs (NaN with fewer than two); one
    pass per pair, so memory stays O(ticks) at 100 UAVs."""
    k, n = active.shape
    out = np.full(k, np.inf)
    for i in range(n - 1):
        d = np.linalg.norm(pos_m[:, i + 1 :, :] - pos_m[:, i : i + 1, :], axis=2)
        d = np.where(active[:, i : i + 1] & active[:, i + 1 :], d, np.inf)
        d = np.where(np.isnan(d), np.inf, d)
        out = np.minimum(out, d.min(axis=1) if d.shape[1] else out)
    return np.where(np.isfinite(out), out, np.nan)


def _columns_from_arrays(rec, a: TraceArrays, epoch_offset_ns: int | None) -> str:
    """The project's own data as scalar plots, sent column-wise (fast for long logs). Returns
    the timeline to open on (`replay_timelines`)."""
    import rerun as rr

    k = len(a.t_s)
    if k == 0:
        return "message_log_time"
    timeline, indexes = replay_timelines(a, epoch_offset_ns)

    def send(path: str, values: np.ndarray) -> None:
        rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=np.asarray(values, float)))

    for i, name in enumerate(a.names):
        for quantity in ("battery_v", "link_age_s", "setpoint_error_xy_m"):
            rec.log(f"/plots/{name}/{quantity}", rr.SeriesLines(names=name, colors=uav_colour(i)), static=True)
        send(f"/plots/{name}/battery_v", a.battery_v[:, i])
        send(f"/plots/{name}/link_age_s", np.clip(a.t_s - a.stamp_s[:, i], 0, 10))
        send(f"/plots/{name}/u_m_s2", a.u_m_s2[:, i, :])
        send(f"/plots/{name}/active", a.active[:, i].astype(float))
        send(f"/plots/{name}/mode", a.mode[:, i].astype(float))
        err = np.linalg.norm(a.est_pos_m[:, i, :2] - a.sp_pos_m[:, i, :2], axis=1)
        send(f"/plots/{name}/setpoint_error_xy_m", err)
    for path, (label, colour) in _SWARM_SERIES_REPLAY.items():
        rec.log(path, rr.SeriesLines(names=label, colors=colour), static=True)
    send("/plots/swarm/lyapunov", a.lyapunov)
    act = a.active
    cnt = act.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cen = np.where(act[..., None], a.est_pos_m, 0).sum(axis=1) / cnt[:, None]
    send("/plots/swarm/centroid_error_xy_m", np.linalg.norm(cen[:, :2] - a.target_pos_m[:, :2], axis=1))
    send("/plots/swarm/min_distance_m", min_distance_m(a.est_pos_m, act))
    send("/plots/swarm/n_active", cnt.astype(float))
    send("/plots/timing/lateness_ms", a.lateness_s * 1e3)
    send("/plots/timing/work_ms", a.work_s * 1e3)
    return timeline


_SWARM_SERIES_REPLAY = {
    "/plots/swarm/centroid_error_xy_m": ("centre error (x-y)", CENTRE_COLOUR),
    "/plots/swarm/min_distance_m": _SWARM_SERIES["min_distance_m"],
    "/plots/timing/lateness_ms": _SWARM_SERIES["lateness_ms"],
    "/plots/timing/work_ms": _SWARM_SERIES["work_ms"],
}


def _shapes_and_tracks(rec, a: TraceArrays) -> None:
    """What the importer's bare poses lack to be seen: a sphere at each `/<uav>/pose` (moved by the
    pose), the target and the formation centre, and each one's whole track under `/tracks` (in the
    poses' frame)."""
    import rerun as rr

    for i, name in enumerate(a.names):
        rec.log(
            f"/{name}/pose",
            rr.Ellipsoids3D(half_sizes=[[UAV_RADIUS_M] * 3], colors=[uav_colour(i)], fill_mode="solid", labels=[name]),
            static=True,
        )
    rec.log(
        "/target/pose",
        rr.Ellipsoids3D(
            half_sizes=[[TARGET_RADIUS_M] * 3], colors=[TARGET_COLOUR], fill_mode="solid", labels=["target"]
        ),
        static=True,
    )
    rec.log(
        "/formation/centre",
        rr.Ellipsoids3D(half_sizes=[[CENTRE_RADIUS_M] * 3], colors=[CENTRE_COLOUR], fill_mode="solid"),
        static=True,
    )
    rec.log("/tracks", rr.CoordinateFrame("world"), static=True)
    strips, colours = [], []
    for i, name in enumerate(a.names):
        p = a.est_pos_m[:, i, :]
        strips.append(p[np.all(np.isfinite(p), axis=1)])
        colours.append(uav_colour(i))
    tg = a.target_pos_m[np.all(np.isfinite(a.target_pos_m), axis=1)]
    strips.append(tg)
    colours.append(TARGET_COLOUR)
    rec.log("/tracks", rr.LineStrips3D(strips, radii=0.01, colors=colours), static=True)


def replay_eye(a: TraceArrays) -> tuple[np.ndarray, float]:
    """Where the replay's 3-D eye looks and how far back (a multiple of EYE_OFFSET_M): the middle of
    every logged UAV and target position, from far enough to see all of them."""
    pts = (
        np.concatenate([a.est_pos_m.reshape(-1, 3), a.target_pos_m.reshape(-1, 3)]) if len(a.t_s) else np.zeros((0, 3))
    )
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if not len(pts):
        return np.array([0.0, 0.0, 0.5]), 1.0
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float(np.linalg.norm(hi[:2] - lo[:2]))
    return (lo + hi) / 2, max(1.0, 0.8 * extent / float(np.linalg.norm(EYE_OFFSET_M)))


def send_log_to_rerun(
    log_path,
    arrays: TraceArrays,
    mode: str,
    *,
    epoch_offset_ns: int | None = None,
    out_dir: str | Path | None = None,
    wait: bool = False,
) -> dict:
    """Send a flight log to Rerun: the MCAP itself (poses, /tf, events, gs.* structs via Rerun's
    importer) plus the project's data as scalar plots under `/plots`. `mode` as for the live view;
    a headless `spawn` writes LOG.rrd next to the log. `wait` (web): serve until Ctrl-C."""
    import rerun as rr

    log_path = Path(log_path)
    rec = _recording(f"replay-{log_path.parent.name}-{log_path.stem}")
    fallback = (Path(out_dir) if out_dir else log_path.parent) / f"{log_path.stem}.rrd"
    timeline = "message_log_time" if epoch_offset_ns is not None and len(arrays.t_s) else "run_time"
    look_m, scale = replay_eye(arrays)
    blueprint = replay_blueprint(arrays.names, timeline, look_at_m=look_m, eye_scale=scale)
    sink = connect_sink(rec, mode, fallback, blueprint)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _shapes_and_tracks(rec, arrays)
    rec.log_file_from_path(log_path)
    _columns_from_arrays(rec, arrays, epoch_offset_ns)
    rec.flush()
    viewer = sink.pop("viewer", None)
    if viewer is not None and wait:
        viewer.wait()
    rec.disconnect()
    if viewer is not None and not wait:
        sink["pid"] = viewer.proc.pid
        sink["_viewer"] = viewer
    return sink
