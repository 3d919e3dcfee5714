"""Real cflib 0.1.34 against the simulated Crazyflie's full firmware tables: the whole TOC through the
cache, every param read, persistent params found, defaults, persistent store / state / clear, and a
stored value still there at the next connect (cflib's param.py speaking to our param_logic.c)."""

from __future__ import annotations

import threading

import pytest

from gs_drivers.sim.crazyflie.mock import start_mock
from gs_drivers.sim.crazyflie.toc import LOG_TOC_CRC, LOG_VARS, PARAM_TOC_CRC, PARAMS
from tests.integration._mock_helpers import mock_config, open_raw_cf

pytestmark = pytest.mark.integration


def _answer(call, *args):
    """Call a cflib param API that answers through a callback; return what it was called with."""
    got, done = [], threading.Event()
    call(*args, lambda name, value: (got.append(value), done.set()))
    assert done.wait(2.0), f"no answer to {call.__name__}{args}"
    return got[0]


def test_cflib_reads_the_full_tables_and_a_stored_persistent_param_survives_a_reconnect(tmp_path):
    mock = start_mock(mock_config(1), base_port=0)
    cf = None
    try:
        cf = open_raw_cf(mock.uris["cf1"], rw_cache=str(tmp_path))  # cold cache: every TOC item fetched
        assert (tmp_path / f"{LOG_TOC_CRC:08X}.json").is_file() and (tmp_path / f"{PARAM_TOC_CRC:08X}.json").is_file()
        toc = cf.param.toc.toc
        assert sum(len(g) for g in toc.values()) == len(PARAMS) == 335
        assert sum(len(g) for g in cf.log.toc.toc.values()) == len(LOG_VARS) == 567
        assert sum(e.is_persistent() for g in toc.values() for e in g.values()) == 136  # via the extended types
        assert cf.param.get_value("deck.bcFlow2") == "1" and cf.param.get_value("deck.bcLighthouse4") == "0"
        assert cf.param.get_value("stabilizer.controller") == "1"  # PID, resolved from 0 (auto) at boot
        assert _answer(cf.param.get_default_value, "hlCommander.vland") == pytest.approx(0.5)
        assert _answer(cf.param.get_default_value, "deck.bcFlow2") is None  # read-only: no default

        cf.param.set_value("pm.lowVoltage", "3.4")
        assert _answer(cf.param.persistent_store, "pm.lowVoltage") is True
        state = _answer(cf.param.persistent_get_state, "pm.lowVoltage")
        assert (
            state.is_stored and state.default_value == pytest.approx(3.2) and state.stored_value == pytest.approx(3.4)
        )
        cf.close_link()

        cf = open_raw_cf(mock.uris["cf1"], rw_cache=str(tmp_path))  # warm cache, same mock process
        assert float(cf.param.get_value("pm.lowVoltage")) == pytest.approx(3.4)
        assert _answer(cf.param.persistent_get_state, "pm.lowVoltage").stored_value == pytest.approx(3.4)
        assert _answer(cf.param.persistent_clear, "pm.lowVoltage") is True
        assert not _answer(cf.param.persistent_get_state, "pm.lowVoltage").is_stored
    finally:
        if cf is not None:
            cf.close_link()
        mock.stop()
