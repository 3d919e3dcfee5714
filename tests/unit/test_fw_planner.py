"""The re-implemented planner (gs_drivers.sim.crazyflie.firmware.planner) against the firmware's own output.

Every case of the golden planner.json is replayed at the same float32 instants: the return codes and
the state after each command, then per row valid / state / finished exactly and every float column.
Tolerance 1e-6 m (or rad, ...) absolute + 1e-5 relative, the golden README's: the firmware ran on
x86-64 host floating point and we evaluate the same float32 expressions in the same order, so the
only differences are numpy's float32 sin/cos against libm's sinf/cosf (measured: 4.5e-7 worst, on
the figure-8's omega); invalid rows must have a NaN position (the firmware leaves the rest undefined).
"""

from __future__ import annotations

import numpy as np
import pytest

from gs_drivers.sim.crazyflie.firmware import planner as P
from tests.golden import load_golden

F = np.float32


def _cases():
    return load_golden("planner.json")["cases"]


def _issue(pl: P.Planner, case: dict, cmd: dict, t) -> int | None:
    a = cmd["args"]
    fn = a["function"]
    if fn in ("plan_takeoff", "plan_land"):
        f = pl.takeoff if fn == "plan_takeoff" else pl.land
        return f(a["curr_pos"], a["curr_yaw"], a["hover_height"], a["hover_yaw"], a["duration"], F(a["t"]))
    if fn == "plan_go_to":
        return pl.go_to(a["relative"], a["linear"], a["hover_pos"], a["hover_yaw"], a["duration"], F(a["t"]))
    if fn == "plan_go_to_from":
        c = a["curr_eval"]
        ev = P.TrajEval(P._v(c["pos"]), P._v(c["vel"]), P._v(c["acc"]), np.zeros(3, F), P._v(c["omega"]), F(c["yaw"]))
        return pl.go_to_from(ev, a["relative"], a["linear"], a["hover_pos"], a["hover_yaw"], a["duration"], F(a["t"]))
    if fn == "plan_stop":
        pl.stop()
        return None
    assert fn == "plan_start_trajectory", fn
    pieces = np.array(case["trajectory_pieces"]["pieces"], F)
    traj = P.Trajectory(
        pieces[:, 1:].reshape(-1, 4, 8), pieces[:, 0], t_begin=F(a["t_begin"]), timescale=F(a["timescale"])
    )
    return pl.start_trajectory(
        traj, a["reversed"], a["relative_position"], a["relative_yaw"], a["start_from"], a["start_yaw"]
    )


def _replay(case: dict, compiled: bool = True, every: int = 1):
    pl, pending, rows, codes = P.Planner(compiled), list(case["commands"]), [], []
    for ref_row in case["rows"][::every]:
        t = F(ref_row[0])
        while pending and F(pending[0]["t"]) <= t:
            cmd = pending.pop(0)
            codes.append((cmd["command"], _issue(pl, case, cmd, t), int(pl.state)))
        ev = pl.current_goal(t)
        rows.append(
            [
                int(ev.valid),
                int(pl.state),
                int(pl.is_finished(t)),
                *ev.pos,
                *ev.vel,
                *ev.acc,
                *ev.jerk,
                ev.yaw,
                *ev.omega,
            ]
        )
    return np.array(rows, float), codes


def test_every_golden_planner_case_matches_the_firmware_sample_by_sample():
    cases = _cases()
    assert len(cases) == 15
    for case in cases:
        got, codes = _replay(case)
        assert codes == [(c["command"], c["return_code"], c["state_after"]) for c in case["commands"]], case["name"]
        ref = np.array([[np.nan if v is None else v for v in r[1:]] for r in case["rows"]], float)
        np.testing.assert_array_equal(got[:, :3], ref[:, :3], err_msg=f"{case['name']}: valid/state/finished")
        valid = ref[:, 0] == 1
        np.testing.assert_allclose(got[valid, 3:], ref[valid, 3:], rtol=1e-5, atol=1e-6, err_msg=case["name"])
        assert np.isnan(got[~valid, 3:6]).all(), case["name"]


def test_the_numpy_planner_gives_the_compiled_planners_every_golden_sample_bit_for_bit():
    # An ideal fleet of a few UAVs runs the numpy twins (no numba to load): they must not change a bit.
    for case in _cases():  # every 7th row (the commands still come at their times): ~1,000 samples
        got, codes = _replay(case, compiled=False, every=7)
        ref, ref_codes = _replay(case, compiled=True, every=7)
        assert codes == ref_codes, case["name"]
        np.testing.assert_array_equal(
            got.astype(F).view(np.uint32), ref.astype(F).view(np.uint32), err_msg=case["name"]
        )


def test_the_numpy_evaluation_equals_the_compiled_kernel_bit_for_bit_on_random_pieces():
    rng = np.random.default_rng(3)
    kernel = P._compiled()._piecewise_eval
    for k in range(300):
        n = int(rng.integers(1, 4))
        coeffs = (rng.normal(size=(n, 4, 8)) * rng.uniform(0.01, 10.0)).astype(F)
        durations = rng.uniform(0.2, 1.5, n).astype(F)
        shift = rng.normal(size=3)
        params = np.array(
            (rng.uniform(0, 0.5), rng.uniform(0.5, 2.0), *shift, rng.uniform(-7, 7), k % 2, rng.uniform(-0.5, 4.0)), F
        )
        got, ref = np.empty(16, F), np.empty(16, F)
        P._piecewise_eval_np(coeffs, durations, params, got)
        kernel(coeffs, durations, params, ref)
        np.testing.assert_array_equal(got.view(np.uint32), ref.view(np.uint32), err_msg=f"case {k}: {params}")


def test_a_finished_landing_returns_its_last_sample_once_then_idle():
    pl = P.Planner()
    assert pl.land((0, 0, 1), 0.0, 0.0, 0.0, 1.0, F(0.0)) == 0
    assert pl.land((0, 0, 1), 0.0, 0.0, 0.0, 1.0, F(0.5)) == 1  # refused while LANDING
    last = pl.current_goal(F(1.0))
    assert last.valid and pl.state == P.PlanState.IDLE and abs(last.pos[2]) < 1e-6
    assert not pl.current_goal(F(1.01)).valid
    assert pl.takeoff((0, 0, 0), 0.0, 1.0, 0.0, 1.0, F(2.0)) == 0


def test_yaw_goes_the_short_way_round_and_is_not_wrapped():
    pl = P.Planner()
    pl.takeoff((0, 0, 0), -3.0, 1.0, -3.0, 1.0, F(0.0))
    pl.go_to(False, False, (0, 0, 1), 3.0, 1.0, F(2.0))
    end = pl.current_goal(F(5.0))
    assert end.yaw == pytest.approx(-3.0 - (2 * np.pi - 6.0), abs=1e-5)  # -3.283, below -pi


def test_a_reversed_trajectory_starts_at_the_end_and_finishes_at_the_start():
    # one straight piece x: 0 -> 1 in 1 s (x = t); reversed, relative to (5, 0, 0)
    coeffs = np.zeros((1, 4, 8), F)
    coeffs[0, 0, 1] = 1.0
    traj = P.Trajectory(coeffs, [1.0], t_begin=F(10.0), timescale=F(2.0))
    pl = P.Planner()
    pl.start_trajectory(traj, True, True, False, (5, 0, 0), 0.0)
    assert pl.current_goal(F(10.0)).pos[0] == pytest.approx(5.0, abs=1e-6)
    mid = pl.current_goal(F(11.0))  # timescale 2: halfway back, at half the speed
    assert mid.pos[0] == pytest.approx(4.5, abs=1e-6) and mid.vel[0] == pytest.approx(-0.5, abs=1e-6)
    end = pl.current_goal(F(12.5))
    assert end.pos[0] == pytest.approx(4.0, abs=1e-6) and end.vel[0] == 0.0 and pl.is_finished(F(12.5))
