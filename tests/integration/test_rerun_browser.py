"""The Rerun web viewer looked at in a real browser (Debian's headless Chromium, software WebGL,
driven by playwright: tools/screenshots.py), and the `rerun --serve-web` children of `--viz web`
ending with gs on every stop signal.

Pixels, not files: the 3-D view region must hold the target's orange and the UAVs' colours, and
the plot regions lines that are not flat (before the blueprint and the timeline fix, every plot
was an empty -1..1 axis and the 3-D view a thumbnail)."""

import importlib.util
import signal
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("gs_screenshots", ROOT / "tools" / "screenshots.py")
shots = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = shots
_spec.loader.exec_module(shots)

FIXTURE_LOG = ROOT / "tests" / "data" / "gs_log_1_3uav_60ticks.mcap"


@pytest.fixture
def gs_env(tmp_path, monkeypatch):
    """gs of this checkout with the rerun CLI on PATH, its analytics files out of $HOME."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg_config"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg_data"))
    try:
        from groundstation.apps.liveview import rerun_executable

        rerun = Path(rerun_executable())
    except Exception as exc:  # noqa: BLE001 - any reason the CLI is missing skips
        pytest.skip(f"no rerun CLI: {exc}")
    env = shots.gs_env()
    env["PATH"] = f"{rerun.parent}:{env['PATH']}"
    return env


@pytest.fixture
def browser(tmp_path):
    why = shots.missing()
    if why:
        pytest.skip(why)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = shots.launch(p, tmp_path)
        yield b
        b.close()


def _listening(port: int) -> bool:
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            if state == "0A" and int(local.split(":")[1], 16) == port:
                return True
    return False


def _ports(url: str) -> tuple[int, int]:
    import re

    m = re.search(r"127\.0\.0\.1:(\d+)/\?url=.*%3A(\d+)%2Fproxy", url)
    return int(m.group(1)), int(m.group(2))


def _serve_web_pids(grpc_port: int) -> list[int]:
    """The `rerun --serve-web` processes serving gRPC on `grpc_port` (from /proc: ps truncates)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            args = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"--serve-web" in args and str(grpc_port).encode() in args:
            found.append(int(d.name))
    return found


def test_gs_replay_rerun_web_opens_arranged_with_the_swarm_target_and_plots_drawn(tmp_path, gs_env, browser):
    """Before: an automatic grid of small panels, every plot an empty -1..1 axis (the plots were on
    timelines the viewer did not open on), the 3-D view a thumbnail with three dots."""
    from groundstation.apps.liveview import UAV_PALETTE

    gs = shots.Gs("replay", str(FIXTURE_LOG), "--rerun", "--web", "--quiet", "--out", str(tmp_path), env=gs_env)
    try:
        page = shots.open_viewer(browser, gs.wait_url())

        def drawn(img):
            spans = shots.plot_line_spans(img, UAV_PALETTE)
            return shots.view_3d_shows(img, [shots.TARGET_ORANGE])[shots.TARGET_ORANGE] > 50 and max(spans) > 10

        img, ok = shots.wait_for_view(page, drawn, timeout_s=120)
        shots.save_png(img, tmp_path / "replay.png")
        assert ok, (
            f"3-D {shots.view_3d_shows(img, [shots.TARGET_ORANGE])}, plot spans {shots.plot_line_spans(img, UAV_PALETTE)}"
        )
        in_3d = shots.view_3d_shows(img, UAV_PALETTE[:3])
        assert sum(n > 20 for n in in_3d.values()) >= 2, in_3d  # the UAVs' spheres and tracks, each its colour
        spans = shots.plot_line_spans(img, UAV_PALETTE)
        assert spans[0] > 10, spans  # per-UAV distance to setpoint: drawn, and it varies
    finally:
        assert gs.stop(signal.SIGTERM) == 128 + signal.SIGTERM


@pytest.mark.slow  # a real-time flight seen in the browser: a minute or more on a loaded 2-core machine
def test_the_live_web_view_of_gs_fly_shows_the_uavs_in_their_mode_colours_the_target_and_plots(
    tmp_path, gs_env, browser
):
    from groundstation.apps.liveview import MODE_COLOURS, UAV_PALETTE
    from groundstation.core.types import UavMode

    flying = [MODE_COLOURS[UavMode.TAKING_OFF], MODE_COLOURS[UavMode.TRACKING]]
    gs = shots.Gs(*shots.live_fly_args(tmp_path / "fly", uavs=3, duration_s=60), env=gs_env)
    try:
        page = shots.open_viewer(browser, gs.wait_url())

        def drawn(img):
            in_3d = shots.view_3d_shows(img, [*flying, shots.TARGET_ORANGE])
            plotted = shots.plot_line_spans(img, UAV_PALETTE)
            return in_3d[shots.TARGET_ORANGE] > 30 and max(in_3d[c] for c in flying) > 30 and max(plotted) > 10

        img, ok = shots.wait_for_view(page, drawn, timeout_s=240)
        shots.save_png(img, tmp_path / "live.png")
        assert ok, (
            f"3-D {shots.view_3d_shows(img, [*flying, shots.TARGET_ORANGE])}, plots {shots.plot_line_spans(img, UAV_PALETTE)}"
        )
    finally:
        gs.stop(signal.SIGTERM)  # the flight may be over by now (a slow viewer): the view is the subject here


@pytest.mark.parametrize(
    ("command", "sig"),
    [
        ("fly", signal.SIGTERM),
        pytest.param("fly", signal.SIGINT, marks=pytest.mark.slow),  # slow: the same handler as SIGTERM
        pytest.param("fly", signal.SIGHUP, marks=pytest.mark.slow),
        pytest.param("sim", signal.SIGTERM, marks=pytest.mark.slow),
        pytest.param("sim", signal.SIGHUP, marks=pytest.mark.slow),
    ],
    ids=["fly-SIGTERM", "fly-SIGINT", "fly-SIGHUP", "sim-SIGTERM", "sim-SIGHUP"],
)
def test_viz_web_ends_its_viewer_processes_and_ports_with_gs(tmp_path, gs_env, command, sig):
    """`--viz web` starts `rerun --serve-web` (two processes, its own session, two loopback
    ports); whatever signal stops gs, they end with it and the ports are free."""
    if command == "fly":
        args = shots.live_fly_args(tmp_path / "run", uavs=2, duration_s=60)
    else:
        args = ["sim", "--uavs", "3", "--duration", "3600", "--viz", "web", "--quiet", "--out", str(tmp_path / "run")]
    gs = shots.Gs(*args, env=gs_env)
    try:
        web, grpc = _ports(gs.wait_url())
        assert _listening(web) and _listening(grpc)
        pids = _serve_web_pids(grpc)
        assert pids, "no rerun --serve-web process found"
        code = gs.stop(sig, timeout_s=60)
    finally:
        if gs.proc.poll() is None:
            gs.proc.kill()
    said = "".join(gs.lines[-15:])
    assert f"gs: {signal.Signals(sig).name}:" in said or (sig == signal.SIGINT and "gs: interrupted" in said), said
    # gs fly lands on the signal and exits 128+n; a stop before the formation was up (this flight
    # is seconds old) can end not `completed`: EXIT_UNSAFE (1). Either way gs ended on the signal.
    assert code == 128 + sig or (command == "fly" and code == 1), said
    deadline = time.monotonic() + 10
    while (_listening(web) or _listening(grpc) or _serve_web_pids(grpc)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _listening(web) and not _listening(grpc), "a viewer port is still bound after gs ended"
    assert _serve_web_pids(grpc) == [], "rerun --serve-web outlived gs"
