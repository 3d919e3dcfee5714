"""Power distribution, capping and battery compensation against the firmware's golden outputs.

Tolerance: motor values are integers (int32 / uint16) computed through float32; the README allows
+-1 where a float lands on a truncation boundary (compensated_float: 1e-5 relative).
"""

from __future__ import annotations

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware import layout as L
from gs_drivers.sim.crazyflie.firmware import power
from tests.golden import load_golden


def _golden() -> dict:
    return load_golden("power-distribution.json")


def _ctl(c: dict) -> np.ndarray:
    ctl = np.zeros(L.CT_WIDTH, np.float32)
    ctl[L.CT_THRUST] = c["thrust"]
    ctl[L.CT_ROLL], ctl[L.CT_PITCH], ctl[L.CT_YAW] = c["roll"], c["pitch"], c["yaw"]
    return ctl


def test_mix_and_cap_match_firmware():
    recs = _golden()["records"]
    cmd = np.zeros(4, np.int64)
    pwm = np.zeros(4, np.int64)
    for r in recs:
        power.power_distribution_legacy(_ctl(r["control"]), cmd)
        assert np.abs(cmd - r["uncapped"]).max() <= 1, r
        capped = power.power_distribution_cap(cmd, pwm)
        assert np.abs(pwm - r["pwm"]).max() <= 1, r
        assert capped == r["is_capped"]


def test_battery_compensation_matches_firmware():
    recs = _golden()["records"]
    cmd = np.zeros(4, np.int64)
    pwm = np.zeros(4, np.int64)
    for r in recs:
        for volts, want in r["with_battery_compensation"].items():
            power.power_distribution_legacy(_ctl(r["control"]), cmd)
            comp = [power.compensate_battery_voltage(int(c), float(volts)) for c in cmd]
            np.testing.assert_allclose(comp, want["compensated_float"], rtol=1e-5, atol=1e-3)
            capped = power.motors_from_control(_ctl(r["control"]), float(volts), cmd, pwm)
            assert np.abs(cmd - want["compensated_int32"]).max() <= 1, (volts, r)
            assert np.abs(pwm - want["pwm"]).max() <= 1, (volts, r)
            assert capped == want["is_capped"]


def test_motor_model_inverts_compensation():
    """A compensated command produces the thrust the firmware meant: cmd/65535 * THRUST_MAX."""
    for volts in (4.2, 3.7, 3.2):
        for cmd in (10000, 36000, 50000):
            ratio = power.compensate_battery_voltage(cmd, volts)
            want = cmd / 65535 * float(power.THRUST_MAX_N)
            assert power.motor_thrust_n(float(ratio), volts) == pytest.approx(want, rel=1e-3)
    assert power.motor_thrust_n(0.0, 4.2) == 0.0
