"""Screenshots of the Rerun web viewer in headless Chromium: the live view of a `gs fly` on the
mock (`--viz web`) and `gs replay LOG --rerun --web`, for docs/img/ and the browser tests.

    python tools/screenshots.py                 # both, into docs/img/ (about 2 minutes)
    python tools/screenshots.py live --out DIR  # one of them
    python tools/screenshots.py replay --log runs/X/log.mcap

Needs Debian's Chromium (/usr/bin/chromium), the `playwright` Python package (it drives that
browser; never downloads one) and the `rerun` CLI on PATH or beside the Python. The viewer renders
with software WebGL (SwiftShader: `--enable-unsafe-swiftshader`); the browser runs at nice 15 so
that its rendering does not starve the flight it shows on a small machine.

The helpers here (start a gs command and read its viewer URL, open the viewer, check the pixels of
its views) are also what tests/integration/test_rerun_browser.py uses.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",  # no GPU process: WebGL through SwiftShader in software
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = {"width": int(os.environ.get("GS_SHOT_W", 1280)), "height": int(os.environ.get("GS_SHOT_H", 800))}
URL_RE = re.compile(r"http://127\.0\.0\.1:\d+/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A\d+%2Fproxy")
# The blueprint's arrangement (groundstation.apps.liveview._layout): 3-D view on the left 3/5 above
# the event log (5:1), five plots stacked on the right. Fractions of the page, inside the margins.
VIEW_3D = (0.02, 0.10, 0.57, 0.72)  # x0, y0, x1, y1
PLOTS_X = (0.62, 0.99)
N_PLOTS = 5
TARGET_ORANGE = (255, 80, 0)


def missing() -> str | None:
    """Why the browser cannot run here (None: it can)."""
    if not Path(CHROMIUM).exists():
        return f"{CHROMIUM} is not installed (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install playwright; it uses the system Chromium)"
    return None


def gs_env() -> dict:
    """gs in this checkout; the rerun CLI found beside the Python or on PATH."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


class Gs:
    """A `gs ...` child printing a Rerun web viewer URL; its stderr is read on a thread."""

    def __init__(self, *args: str, env: dict | None = None):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "groundstation.apps.cli", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env or gs_env(),
        )
        self.lines: list[str] = []
        self._url = threading.Event()
        self.url: str | None = None
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            m = URL_RE.search(line)
            if m and self.url is None:
                self.url = m.group(0)
                self._url.set()
        self._url.set()

    def wait_url(self, timeout_s: float = 90.0) -> str:
        self._url.wait(timeout_s)
        if self.url is None:
            raise RuntimeError(f"gs printed no viewer URL (exit {self.proc.poll()}): {''.join(self.lines[-15:])}")
        return self.url

    def wait_for(self, needle: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(needle in line for line in self.lines):
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.2)
        return False

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def nice_chromium(folder: Path) -> str:
    """A launcher that execs the system Chromium at nice 15 (same process, so playwright's pipe
    to it is unchanged): its software rendering then yields the CPU to gs and the mock."""
    path = Path(folder) / "chromium-nice"
    path.write_text(f'#!/bin/sh\nexec nice -n {os.environ.get("GS_BROWSER_NICE", "15")} {CHROMIUM} "$@"\n')
    path.chmod(0o755)
    return str(path)


def launch(playwright, folder: Path):
    return playwright.chromium.launch(executable_path=nice_chromium(folder), args=CHROMIUM_ARGS)


def capture(page) -> np.ndarray:
    """The page as an RGB array (over the DevTools protocol: playwright's own screenshot waits
    for web fonts, which the busy wasm viewer can delay past its timeout)."""
    import base64
    import io

    from PIL import Image

    cdp = page.context.new_cdp_session(page)
    try:
        data = base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"])
    finally:
        cdp.detach()
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def save_png(img: np.ndarray, path: Path, width: int | None = None) -> Path:
    from PIL import Image

    im = Image.fromarray(img)
    if width and im.width > width:
        im = im.resize((width, round(im.height * width / im.width)), Image.LANCZOS)
    im = im.quantize(colors=128, method=Image.Quantize.MEDIANCUT)  # flat UI: a palette keeps it small
    path.parent.mkdir(parents=True, exist_ok=True)
    im.save(path, optimize=True)
    return path


def _crop(img: np.ndarray, box) -> np.ndarray:
    h, w = img.shape[:2]
    x0, y0, x1, y1 = box
    return img[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)]


def colour_mask(img: np.ndarray, rgb, tol: int = 40) -> np.ndarray:
    """Pixels within `tol` (per channel) of `rgb`, or of a darker/lighter shade of it (the 3-D
    view shades its spheres): same channel ratios, brightness 0.6..1.1."""
    px = img.astype(np.int32)
    ref = np.asarray(rgb, np.int32)
    hit = np.zeros(img.shape[:2], bool)
    for scale in (0.6, 0.75, 0.9, 1.0, 1.1):
        hit |= np.all(np.abs(px - np.clip(ref * scale, 0, 255)) <= tol, axis=2)
    return hit


def view_3d_shows(img: np.ndarray, colours, min_px: int = 30) -> dict:
    """How many pixels of each colour the 3-D view region holds."""
    region = _crop(img, VIEW_3D)
    return {tuple(c): int(colour_mask(region, c, tol=35).sum()) for c in colours}


def plot_line_spans(img: np.ndarray, colours) -> list[int]:
    """Per plot (top to bottom), the vertical extent in pixels of the line colours in the plot's
    right 60 % (the legend sits at the left): a drawn, varying series spans tens of pixels; an
    empty plot spans 0 and a constant one a pixel or two."""
    h = img.shape[0]
    top, bottom = 30 / h, 1 - 30 / h  # the top bar and the collapsed time panel
    spans = []
    for k in range(N_PLOTS):
        y0 = top + (bottom - top) * k / N_PLOTS
        y1 = top + (bottom - top) * (k + 1) / N_PLOTS
        x0 = PLOTS_X[0] + 0.4 * (PLOTS_X[1] - PLOTS_X[0])
        region = _crop(img, (x0, y0 + 0.03, PLOTS_X[1], y1 - 0.02))
        hit = np.zeros(region.shape[:2], bool)
        for c in colours:
            hit |= colour_mask(region, c, tol=30)
        rows = np.flatnonzero(hit.sum(axis=1) >= 2)
        spans.append(int(rows[-1] - rows[0] + 1) if len(rows) else 0)
    return spans


def wait_for_view(page, ready, timeout_s: float = 90.0, every_s: float = 2.0):
    """Capture the page every `every_s` until `ready(img)` holds; returns (img, ok). A page still
    loading cannot be captured yet: that counts as not ready."""
    from playwright.sync_api import Error

    deadline = time.monotonic() + timeout_s
    img = None
    while True:
        try:
            img = capture(page)
            if ready(img):
                return img, True
        except Error:
            pass
        if time.monotonic() > deadline:
            return img, False
        time.sleep(every_s)


def open_viewer(browser, url: str):
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(url, wait_until="commit", timeout=60_000)
    return page


# --- the documented command ---------------------------------------------------------------------


def live_fly_args(out: Path, uavs: int = 4, duration_s: float = 60) -> list[str]:
    # stale_s: the default 0.3 s link-loss detection would fail UAVs whenever the shared CPU stalls
    # the mock for a moment while the browser renders; the picture is of the view, not of that.
    return [
        "fly",
        "--uavs",
        str(uavs),
        "--duration",
        f"{duration_s:g}",
        "--viz",
        "web",
        "--quiet",
        "--out",
        str(out),
        "--set",
        "mock.base_port=0",
        "--set",
        "detection.stale_s=1.5",
    ]


def _shoot(gs: Gs, tmp: Path, what: str, ready, settle_s: float):
    """Open gs's viewer URL in the browser, wait until `ready(img)` (at most 120 s), let it draw for
    `settle_s` more, and return the page's picture; gs is stopped whatever happens."""
    from playwright.sync_api import sync_playwright

    try:
        url = gs.wait_url()
        with sync_playwright() as p:
            browser = launch(p, tmp)
            page = open_viewer(browser, url)
            t0 = time.monotonic()
            _, ok = wait_for_view(page, ready, 120)
            print(f"{what} {time.monotonic() - t0:.0f} s after the page opened ({ok})")
            time.sleep(settle_s)
            img = capture(page)
            browser.close()
        return img
    finally:
        gs.stop()


def shoot_live(out_dir: Path, tmp: Path, settle_s: float = 20.0) -> Path:
    from groundstation.apps.liveview import MODE_COLOURS, UAV_PALETTE
    from groundstation.core.types import UavMode

    tracking = MODE_COLOURS[UavMode.TRACKING]
    gs = Gs(*live_fly_args(tmp / "fly"))
    ready = lambda im: view_3d_shows(im, [tracking])[tracking] > 30  # noqa: E731
    img = _shoot(gs, tmp, "live: UAVs tracking in the 3-D view", ready, settle_s)  # settle: trails, plots
    print("live: 3-D", view_3d_shows(img, [tracking, TARGET_ORANGE]), "plots", plot_line_spans(img, UAV_PALETTE))
    return save_png(img, out_dir / "rerun-live.png")


def shoot_replay(out_dir: Path, tmp: Path, log: Path | None) -> Path:
    from groundstation.apps.liveview import UAV_PALETTE

    if log is None:
        subprocess.run(
            [sys.executable, "-m", "groundstation.apps.cli", "sim", "--scenario", "lab-s2", "--quiet", "--out"]
            + [str(tmp / "sim")],
            check=True,
            env=gs_env(),
        )
        log = tmp / "sim" / "log.mcap"
    gs = Gs("replay", str(log), "--rerun", "--web", "--quiet", "--out", str(tmp / "replay"))
    ready = lambda im: min(plot_line_spans(im, UAV_PALETTE)[:2]) > 10  # noqa: E731
    img = _shoot(gs, tmp, "replay: plots drawn", ready, 3.0)
    print("replay: 3-D", view_3d_shows(img, [TARGET_ORANGE]), "plots", plot_line_spans(img, UAV_PALETTE))
    return save_png(img, out_dir / "rerun-replay.png")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", nargs="*", help="live and/or replay (default: both)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img")
    ap.add_argument("--log", type=Path, help="the log for `replay` (default: a fresh `gs sim --scenario lab-s2`)")
    args = ap.parse_args(argv)
    if set(args.which) - {"live", "replay"}:
        ap.error(f"which: {args.which}: each must be live or replay")
    why = missing()
    if why:
        print(f"screenshots: {why}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(ROOT))
    with tempfile.TemporaryDirectory(prefix="gs-shots-") as tmp:
        for which in args.which or ["live", "replay"]:
            path = shoot_live(args.out, Path(tmp)) if which == "live" else shoot_replay(args.out, Path(tmp), args.log)
            print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
