"""Bitcraze's own tools, unchanged, against the simulated Crazyflie: cflib 0.1.34's examples and cfclient.

    .venv/bin/python tools/bitcraze_tools.py install            # once (about 2 minutes, 300 MB)
    .venv/bin/python tools/bitcraze_tools.py run [NAME ...]     # every example (or those named), a table
    .venv/bin/python tools/bitcraze_tools.py cfclient [--seconds 10] [--screenshot FILE] [--fly]
    .venv/bin/python tools/bitcraze_tools.py list | where

`install` makes a separate venv under the cache folder ($GS_BITCRAZE_CACHE, default
~/.cache/gs/bitcraze), never the project's: cflib==0.1.34 and cfclient from the package index, and
the examples folder of cflib 0.1.34's source distribution. Nothing is written into the repository.

`run` serves one simulated Crazyflie on loopback (what `gs mock --uavs 1` serves, in this process
so the true position can be sampled), points each example at it through the environment variable
the examples read (`CFLIB_URI`, cflib.utils.uri_helper.uri_from_env), runs it with the Bitcraze
venv's Python in the example's own folder (they write ./cache there) with a timeout, and checks its
exit code, that no traceback was printed, what it should print, and for the flying ones the true
height (took off, came down). tests/bitcraze/ (`pytest -m bitcraze`) runs the same checks.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

CFLIB_VERSION = "0.1.34"
REPO = Path(__file__).resolve().parents[1]
CFCLIENT_DRIVER = Path(__file__).resolve().with_name("bitcraze_cfclient_driver.py")


def cache_dir() -> Path:
    return Path(os.environ.get("GS_BITCRAZE_CACHE", Path.home() / ".cache" / "gs" / "bitcraze"))


def venv_python() -> Path:
    return cache_dir() / "venv" / "bin" / "python"


def examples_dir() -> Path:
    return cache_dir() / "examples"


def installed() -> str | None:
    """None when the tools are installed, else what is missing (the reason a test skips)."""
    if not venv_python().is_file():
        return f"no Bitcraze venv at {venv_python()}: run `python tools/bitcraze_tools.py install`"
    if not (examples_dir() / "logging" / "basiclog.py").is_file():
        return f"no cflib examples at {examples_dir()}: run `python tools/bitcraze_tools.py install`"
    return None


def install() -> None:
    """The venv, cflib==CFLIB_VERSION and cfclient, and the examples from cflib's sdist."""
    root = cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    if not venv_python().is_file():
        subprocess.run([sys.executable, "-m", "venv", str(root / "venv")], check=True)
    pip = [str(venv_python()), "-m", "pip"]
    subprocess.run([*pip, "install", f"cflib=={CFLIB_VERSION}", "cfclient"], check=True)
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [*pip, "download", f"cflib=={CFLIB_VERSION}", "--no-binary", ":all:", "--no-deps", "-d", tmp], check=True
        )
        [sdist] = Path(tmp).glob("cflib-*.tar.gz")
        with tarfile.open(sdist) as tar:
            members = [m for m in tar.getmembers() if m.name.startswith(f"cflib-{CFLIB_VERSION}/examples/")]
            tar.extractall(tmp, members=members, filter="data")
        shutil.rmtree(examples_dir(), ignore_errors=True)
        shutil.copytree(Path(tmp) / f"cflib-{CFLIB_VERSION}" / "examples", examples_dir())
    print(f"installed: {venv_python()} (cflib {CFLIB_VERSION}, cfclient), examples in {examples_dir()}")


# --- the examples and what each must show ----------------------------------------------------------


@dataclass(frozen=True)
class Example:
    name: str
    path: str  # under the examples folder
    timeout_s: float
    expect: tuple[str, ...] = ()  # regexes its stdout must match
    min_lines: tuple[str, int] = ("", 0)  # (regex, count): a log example prints this many samples
    flies_to_m: float | None = None  # the true height it must reach, then come back below 0.1 m
    min_xy_span_m: float = 0.0  # x extent + y extent of the true path (a figure 8 is not a hover)
    args: tuple[str, ...] = ()
    why: str = ""


EXAMPLES = (
    Example(
        "basiclog",
        "logging/basiclog.py",
        30,
        ("Connected to", "Disconnected from"),
        (r"\]\[Stabilizer\]: stateEstimate\.x", 40),
        why="5 s of a 100 ms block",
    ),
    Example(
        "basiclog_sync",
        "logging/basiclog_sync.py",
        40,
        min_lines=(r"\]\[<cflib.crazyflie.log.LogConfig", 700),
        why="10 s of a 10 ms block, listening only",
    ),
    Example(
        "basicparam",
        "parameters/basicparam.py",
        40,
        ("Have fetched all parameter values", r"Value read with get\(\) is", r"Read back: pid_attitude.pitch_kd=0.123"),
    ),
    Example(
        "persistent_params",
        "parameters/persistent_params.py",
        60,
        ("-- All persistent parameters --", "Persisted ring.effect!", "Cleared ring.effect!"),
    ),
    Example("persistent_params_from_file", "parameters/persistent_params_from_file.py", 40),
    Example(
        "sbs_connect_log_param",
        "step-by-step/sbs_connect_log_param.py",
        30,
        ("stabilizer.estimator set at number: 2", "stabilizer.estimator set at number: 1"),
    ),
    Example(
        "sbs_motion_commander",
        "step-by-step/sbs_motion_commander.py",
        40,
        ("Deck is attached!",),
        (r"\{'stateEstimate.x'", 200),
        flies_to_m=0.4,
    ),
    Example(
        "motion_commander_demo",
        "autonomy/motion_commander_demo.py",
        90,
        ("Doing other work",),
        flies_to_m=0.25,
        min_xy_span_m=1.5,  # forward 0.8 m and back, a half circle of 0.5 m radius, ... (2.6 m seen)
    ),
    Example(
        "autonomous_sequence",
        "autonomy/autonomous_sequence.py",
        90,
        ("success!",),
        flies_to_m=1.1,  # its position setpoints climb to 1.2 m
        min_xy_span_m=1.5,  # then a 1 m box at that height (2.0 m seen)
    ),
    Example(
        "autonomous_sequence_high_level",
        "autonomy/autonomous_sequence_high_level.py",
        60,
        (r"The sequence is 7\.\d seconds long",),
        flies_to_m=0.9,
        min_xy_span_m=2.0,  # the figure 8 is about 2 m by 1 m (3.0 m seen)
        why="uploads the figure 8 to trajectory memory, takes off to 1 m, flies it, lands",
    ),
)
BY_NAME = {e.name: e for e in EXAMPLES}


@dataclass
class Outcome:
    name: str
    ok: bool
    rc: int | None
    elapsed_s: float
    problems: list[str] = field(default_factory=list)
    max_z_m: float = 0.0
    final_z_m: float = 0.0
    xy_span_m: float = 0.0
    stdout: str = ""
    stderr: str = ""


def _sample_truth(mock, stop: threading.Event, out: list) -> None:
    while not stop.is_set():
        out.append(mock.true_positions()[0].copy())
        stop.wait(0.05)


def run_example(ex: Example, uri: str, mock=None) -> Outcome:
    """Run `ex` against `uri` (the mock serving it: its true position is sampled) and judge it."""
    script = examples_dir() / ex.path
    env = os.environ | {"CFLIB_URI": uri, "PYTHONUNBUFFERED": "1"}
    env.pop("PYTHONPATH", None)
    truth: list = []
    stop = threading.Event()
    sampler = threading.Thread(target=_sample_truth, args=(mock, stop, truth), daemon=True) if mock else None
    t0 = time.monotonic()
    if sampler:
        sampler.start()
    rc: int | None
    try:
        p = subprocess.run(
            [str(venv_python()), script.name, *ex.args],
            cwd=script.parent,
            env=env,
            capture_output=True,
            text=True,
            timeout=ex.timeout_s,
        )
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as exc:
        rc = None
        out = (exc.stdout or b"").decode(errors="replace") if isinstance(exc.stdout, bytes) else exc.stdout or ""
        err = (exc.stderr or b"").decode(errors="replace") if isinstance(exc.stderr, bytes) else exc.stderr or ""
    stop.set()
    if sampler:
        sampler.join()
    o = Outcome(ex.name, False, rc, time.monotonic() - t0, stdout=out, stderr=err)
    _judge(ex, o, truth)
    return o


def _judge(ex: Example, o: Outcome, truth: list) -> None:
    if o.rc is None:
        o.problems.append(f"still running after {ex.timeout_s:.0f} s (killed)")
    elif o.rc != 0:
        o.problems.append(f"exit code {o.rc}")
    tracebacks = (o.stderr + o.stdout).split("Traceback (most recent call last):")[1:]
    for exc in dict.fromkeys(_traceback_last_line(t) for t in tracebacks):
        o.problems.append(f"traceback: {exc}")
    for line in re.findall(r"^.*(?:not in TOC|Unable to find variable).*$", o.stdout + o.stderr, re.M)[:3]:
        o.problems.append(line.strip()[:160])
    for pattern in ex.expect:
        if not re.search(pattern, o.stdout, re.M):
            o.problems.append(f"never printed /{pattern}/")
    pattern, count = ex.min_lines
    if count:
        n = len(re.findall(pattern, o.stdout))
        if n < count:
            o.problems.append(f"{n} log samples printed, expected >= {count}")
    if truth:
        import numpy as np

        pos = np.array(truth)
        o.max_z_m = float(pos[:, 2].max())
        o.final_z_m = float(pos[-1, 2])
        o.xy_span_m = float(np.ptp(pos[:, 0]) + np.ptp(pos[:, 1]))
    if ex.flies_to_m is not None:
        if o.max_z_m < ex.flies_to_m:
            o.problems.append(f"never flew: true height at most {o.max_z_m:.2f} m, expected >= {ex.flies_to_m} m")
        elif o.final_z_m > 0.1:
            o.problems.append(f"did not come down: true height {o.final_z_m:.2f} m at the end")
    if o.xy_span_m < ex.min_xy_span_m:
        o.problems.append(f"true path spans {o.xy_span_m:.2f} m in x + y, expected >= {ex.min_xy_span_m} m")
    o.ok = not o.problems


def start_mock_for_tools(seed: int = 7):
    """One simulated Crazyflie on a free loopback port, as `gs mock --uavs 1 --no-robot` serves it."""
    sys.path.insert(0, str(REPO))
    from groundstation.config import load_config
    from gs_drivers.sim.crazyflie.mock import start_mock

    cfg = load_config(uavs=1, overrides=[f"sim.seed={seed}"])
    return start_mock(cfg, base_port=0)


def run_cfclient(uri: str, seconds: float, screenshot: Path, mock=None, fly: bool = False) -> dict:
    """cfclient offscreen against `uri` for `seconds` (tools/bitcraze_cfclient_driver.py), then with
    `fly` arm, take off and land from its flight tab; its summary, with the true heights if `mock`."""
    cfg_home = cache_dir() / "cfclient-config"  # cfclient's config (appdirs): kept out of the user's own
    env = os.environ | {"QT_QPA_PLATFORM": "offscreen", "XDG_CONFIG_HOME": str(cfg_home), "PYTHONUNBUFFERED": "1"}
    env.pop("PYTHONPATH", None)
    truth: list = []
    stop = threading.Event()
    sampler = threading.Thread(target=_sample_truth, args=(mock, stop, truth), daemon=True) if mock else None
    if sampler:
        sampler.start()
    try:
        p = subprocess.run(
            [str(venv_python()), str(CFCLIENT_DRIVER), uri, str(seconds), str(screenshot), *(["fly"] if fly else [])],
            env=env,
            capture_output=True,
            text=True,
            timeout=seconds + 90,
        )
    finally:
        stop.set()
        if sampler:
            sampler.join()
    summary = {"connected": False, "exceptions": ["cfclient printed no summary"], "warnings": []}
    for line in p.stdout.splitlines():
        if line.startswith("CFCLIENT-SUMMARY "):
            summary = json.loads(line.split(" ", 1)[1])
    # cflib's packet thread prints the tracebacks of its callbacks (cfclient's tabs) to stderr
    tracebacks = [_traceback_last_line(t) for t in p.stderr.split("Traceback (most recent call last):")[1:]]
    tracebacks += [_traceback_last_line(t) for t in summary["exceptions"]]
    missing = sorted({m for w in summary["warnings"] for m in re.findall(r"Unable to find variable \[(.+?)\]", w)})
    heights = [float(x[2]) for x in truth] or [0.0]
    return summary | {
        "rc": p.returncode,
        "tracebacks": tracebacks,
        "missing_log_vars": missing,
        "max_z_m": max(heights),
        "final_z_m": heights[-1],
    }


def _traceback_last_line(text: str) -> str:
    """The exception line of a traceback: its first unindented line after the frames."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith((" ", "Traceback"))]
    return lines[0][:200] if lines else text[:200]


def _cmd_run(names: list[str]) -> int:
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        print(f"unknown example(s) {unknown}; known: {list(BY_NAME)}")
        return 2
    mock = start_mock_for_tools()
    failed = 0
    try:
        uri = mock.uris["cf1"]
        print(f"gs mock: {uri}")
        for ex in [BY_NAME[n] for n in names] or EXAMPLES:
            o = run_example(ex, uri, mock)
            failed += not o.ok
            verdict = "ok  " if o.ok else "FAIL"
            print(
                f"{verdict} {ex.name:32s} {o.elapsed_s:5.1f} s  max z {o.max_z_m:4.2f} m  "
                f"xy span {o.xy_span_m:4.2f} m  {'; '.join(o.problems)}"
            )
    finally:
        mock.stop()
    return 1 if failed else 0


def _cmd_cfclient(seconds: float, screenshot: Path, fly: bool) -> int:
    mock = start_mock_for_tools()
    try:
        s = run_cfclient(mock.uris["cf1"], seconds, screenshot, mock, fly)
    finally:
        mock.stop()
    s.pop("warnings")
    print(json.dumps(s, indent=2))
    return 0 if s["connected"] and not s["tracebacks"] and not s["missing_log_vars"] else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("install", help="the Bitcraze venv and the examples, under the cache folder")
    r = sub.add_parser("run", help="run the examples against a simulated Crazyflie")
    r.add_argument("names", nargs="*", help="examples to run (default: all)")
    c = sub.add_parser("cfclient", help="cfclient offscreen against a simulated Crazyflie")
    c.add_argument("--seconds", type=float, default=10.0)
    c.add_argument("--screenshot", type=Path, default=Path("cfclient.png"))
    c.add_argument("--fly", action="store_true", help="then arm, take off and land from its flight tab")
    sub.add_parser("list", help="the examples run")
    sub.add_parser("where", help="the cache folder")
    a = ap.parse_args(argv)
    if a.cmd == "install":
        install()
        return 0
    if a.cmd == "where":
        print(cache_dir())
        return 0
    if a.cmd == "list":
        for e in EXAMPLES:
            print(f"{e.name:32s} {e.path}")
        return 0
    missing = installed()
    if missing:
        print(missing)
        return 2
    if a.cmd == "run":
        return _cmd_run(a.names)
    return _cmd_cfclient(a.seconds, a.screenshot.resolve(), a.fly)


if __name__ == "__main__":
    sys.exit(main())
