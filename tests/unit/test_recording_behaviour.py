"""The recorder under pressure and failure, and the replay's controller re-run."""

import dataclasses
import threading
import time

import numpy as np
import pytest

from groundstation.analysis.replay import config_from_log, recompute_controller
from groundstation.config import load_config
from groundstation.core.errors import RecordingError
from groundstation.record.reader import read_controller_terms, read_log
from groundstation.record.synthetic import names_for, synthetic_records
from groundstation.record.trace import TickRecord
from groundstation.record.writer import open_recorder


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def ticks(n_uav, n):
    return [r for r in synthetic_records(n_uav, n) if isinstance(r, TickRecord)]


def test_a_full_queue_drops_records_instead_of_blocking_the_tick(tmp_path, cfg):
    small = dataclasses.replace(cfg, recording=dataclasses.replace(cfg.recording, queue_max_records=2))
    rec = open_recorder(tmp_path / "q.mcap", small, names_for(2))
    gate, busy = threading.Event(), threading.Event()
    real_write = rec._write

    def stuck_write(item):
        busy.set()
        gate.wait(timeout=10)
        real_write(item)

    rec._write = stuck_write
    recs = ticks(2, 10)
    rec.put(recs[0])
    assert busy.wait(timeout=5)  # the writer holds record 0
    t0 = time.perf_counter()
    for r in recs[1:]:
        rec.put(r)
    assert time.perf_counter() - t0 < 1.0  # never blocks on the stuck writer (10 s): today 0.7 ms
    assert rec.dropped == 7  # 1 being written + 2 queued kept
    gate.set()
    rec.close()
    arrays, _, meta = read_log(tmp_path / "q.mcap")
    assert list(arrays.t_s) == [recs[0].t_s, recs[1].t_s, recs[2].t_s]
    assert meta["recording"]["dropped"] == "7"


def test_a_failing_write_keeps_what_was_written_and_close_raises_recording_error(tmp_path, cfg):
    rec = open_recorder(tmp_path / "f.mcap", cfg, names_for(2))
    recs = ticks(2, 6)
    for r in recs[:3]:
        rec.put(r)
    bad = dataclasses.replace(recs[3], modes=recs[3].modes[:1])  # one mode for two UAVs
    rec.put(bad)
    rec.put(recs[4])
    with pytest.raises(RecordingError, match="writing failed"):
        rec.close()
    arrays, _, meta = read_log(tmp_path / "f.mcap")
    assert len(arrays.t_s) == 3 and meta["read"]["complete"] == "true"


def test_recompute_with_the_logs_own_parameters_is_exact(tmp_path, cfg):
    from groundstation.core.controller import ControlParams

    params = ControlParams.from_config(cfg.controller)
    with open_recorder(tmp_path / "p.mcap", cfg, names_for(3)) as rec:
        for r in synthetic_records(3, 80, params=params):
            (rec.put if isinstance(r, TickRecord) else rec.event)(r)
    arrays, _, _ = read_log(tmp_path / "p.mcap")
    got = recompute_controller(arrays, read_controller_terms(tmp_path / "p.mcap"), cfg)
    assert got["reproduced"] and all(v == 0.0 for v in got["max_abs_diff"].values())
    wrong = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, k2=cfg.controller.k2 * 3))
    assert not recompute_controller(arrays, read_controller_terms(tmp_path / "p.mcap"), wrong)["reproduced"]


def test_a_config_from_an_older_log_missing_a_new_key_is_completed_with_defaults(cfg, caplog):
    old = cfg.to_dict()
    del old["replay"]["cutoff_hz"]
    got = config_from_log(old, "old.mcap (config.yaml)")
    assert got.replay.cutoff_hz == cfg.replay.cutoff_hz
    assert "completed the logged config" in caplog.text


def test_a_log_cut_mid_chunk_reads_back_the_complete_chunks(tmp_path, cfg):
    small = dataclasses.replace(cfg, recording=dataclasses.replace(cfg.recording, chunk_size_bytes=20_000))
    path = tmp_path / "cut.mcap"
    with open_recorder(path, small, names_for(3), threaded=False) as rec:
        for r in ticks(3, 200):
            rec.put(r)
    full, _, _ = read_log(path)
    data = path.read_bytes()
    (tmp_path / "half.mcap").write_bytes(data[: len(data) // 2])
    half, _, meta = read_log(tmp_path / "half.mcap")
    assert meta["read"]["complete"] == "false"
    k = len(half.t_s)
    assert 20 < k < 200
    assert np.array_equal(half.est_pos_m, full.est_pos_m[:k], equal_nan=True)
