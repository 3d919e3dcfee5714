"""Run the six paper scenarios (seeded) and record or compare what they produce.

    python tools/paper_fingerprint.py record DIR     # gs sim each scenario into DIR/<name>/
    python tools/paper_fingerprint.py compare A B    # exit 1 if any summary or tick array differs

What is compared: the exit code, summary.json without its wall-clock fields (and with the run
folder's own path masked), and every tick array of the log as gs's own reader returns it, except
the two that measure the machine (lateness_s, work_s), plus the events.
Used to show that a restructuring changed no behaviour: record before, record after, compare.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

SCENARIOS = ("matlab-s1", "matlab-s2", "gazebo-s1", "gazebo-s2", "lab-s1", "lab-s2")
SEED = 7
WALL_FIELDS = ("wall", "elapsed", "realtime", "timing", "late")  # substrings of machine-dependent keys
MACHINE_ARRAYS = ("lateness_s", "work_s")


def _read_log(path: Path):
    try:
        from groundstation.record.reader import read_log
    except ImportError:  # the layout before the restructuring
        from groundstation.recording import read_log
    return read_log(path)


def record(out: Path) -> None:
    for name in SCENARIOS:
        run = out / name
        cmd = [
            str(Path(sys.executable).parent / "gs"),
            "sim",
            "--scenario",
            name,
            "--seed",
            str(SEED),
            "--quiet",
            "--out",
            str(run),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        (out / f"{name}.exit").write_text(f"{proc.returncode}\n")
        arrays, _, _ = _read_log(run / "log.mcap")
        fields = {
            k: getattr(arrays, k) for k in arrays.__dataclass_fields__ if k not in ("names", "events") + MACHINE_ARRAYS
        }
        fields["names"] = np.array(arrays.names)
        fields["events"] = np.array([f"{e.t_s:.6f}|{e.kind}|{e.uav}|{e.level}|{e.message}" for e in arrays.events])
        np.savez(out / f"{name}.npz", **fields)
        print(f"{name}: exit {proc.returncode}, {len(arrays.t_s)} ticks")


def _strip(d):
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if not any(w in k for w in WALL_FIELDS)}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def _summary(run_root: Path, name: str):
    return _strip(json.loads((run_root / name / "summary.json").read_text().replace(str(run_root), "<DIR>")))


def compare(a: Path, b: Path) -> int:
    bad = 0
    for name in SCENARIOS:
        ea, eb = (a / f"{name}.exit").read_text(), (b / f"{name}.exit").read_text()
        za, zb = np.load(a / f"{name}.npz"), np.load(b / f"{name}.npz")
        diffs = [] if ea == eb else [f"exit {ea.strip()} vs {eb.strip()}"]
        if _summary(a, name) != _summary(b, name):
            diffs.append("summary.json")
        for k in sorted(set(za.files) | set(zb.files)):
            if k not in za.files or k not in zb.files:
                diffs.append(f"{k} missing on one side")
            elif not np.array_equal(za[k], zb[k], equal_nan=za[k].dtype.kind == "f"):
                diffs.append(k)
        print(
            f"{name:10s} {'same' if not diffs else 'DIFFERS: ' + ', '.join(diffs)}"
            f" ({len(za['t_s'])} ticks, {len(za.files)} arrays)"
        )
        bad += bool(diffs)
    return 1 if bad else 0


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "record":
        record(Path(argv[1]))
        return 0
    if len(argv) == 3 and argv[0] == "compare":
        return compare(Path(argv[1]), Path(argv[2]))
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
