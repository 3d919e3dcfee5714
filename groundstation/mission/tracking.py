"""The track phase's command: the pure controller on this tick's snapshot (or on the reference
trajectory), turned into setpoints for the tracking UAVs, plus hold setpoints for the held ones.
Owns what tracking carries from tick to tick: the reference and the hold positions."""

from __future__ import annotations

import numpy as np

from groundstation.core.controller import ControlParams, ControlTerms, control
from groundstation.core.kernels import count_nonzero
from groundstation.core.setpoints import (
    Reference,
    hold_setpoints,
    measured_setpoints,
    reference_setpoints,
    step_reference,
)
from groundstation.core.types import SetpointBatch, SwarmSnapshot, TargetState


def finite(a: np.ndarray) -> np.ndarray:
    """`a` with non-finite entries (UAVs never heard from) set to 0."""
    ok = np.isfinite(a)
    return a if count_nonzero(ok) == ok.size else np.where(ok, a, 0.0)


def _concat(a: SetpointBatch, b: SetpointBatch) -> SetpointBatch:
    return SetpointBatch(
        a.names + b.names,
        a.kind,
        np.concatenate([a.pos_m, b.pos_m]),
        np.concatenate([a.vel_m_s, b.vel_m_s]),
        np.concatenate([a.acc_m_s2, b.acc_m_s2]),
        np.concatenate([a.yaw_deg, b.yaw_deg]),
    )


class Tracker:
    """`hold_pos` where each held UAV is kept; `operator_hold` which of them the operator (or a
    collision response) holds, as opposed to a stale target; `reference` the reference trajectory
    (controller.feedback: reference)."""

    def __init__(self, config, names: tuple[str, ...], emit):
        self.c = config.controller
        self.names = names
        self._emit = emit
        n = len(names)
        self.params = ControlParams.from_config(config.controller, n)
        self.dt_s = 1.0 / config.scheduler.rate_hz
        self.reference: Reference | None = None
        self.hold_pos = np.zeros((n, 3))
        self.operator_hold = np.zeros(n, bool)

    def start(self, snap: SwarmSnapshot) -> None:
        """Tracking starts from where the UAVs are."""
        self.restart_reference(snap)
        self.hold_pos = finite(snap.pos_m).copy()

    def restart_reference(self, snap: SwarmSnapshot) -> None:
        """The reference restarts from where every UAV is (after a stale target)."""
        self.reference = Reference.seeded(finite(snap.pos_m), finite(snap.vel_m_s))

    def hold(self, i: int, snap: SwarmSnapshot) -> None:
        """UAV i is held where it is (operator hold, collision response)."""
        self.hold_pos[i] = finite(snap.pos_m[i])
        self.operator_hold[i] = True

    def separate(self, i: int, j: int, pos_m: np.ndarray, distance_m: float, movable: np.ndarray) -> None:
        """Move the hold points of a pair found too close apart, in x-y along their line, to `distance_m`:
        holding them where they are would keep them too close (the reference they trailed was not).
        Only `movable` UAVs (those held for it) move; one alone takes the whole step."""
        p, q = finite(pos_m[i]), finite(pos_m[j])
        d = q[:2] - p[:2]
        r = float(np.hypot(*d))
        if r >= distance_m or not (movable[i] or movable[j]):
            return
        u = d / r if r > 1e-6 else np.array([1.0, 0.0])
        gap = distance_m - r
        share_i = 0.5 if (movable[i] and movable[j]) else (1.0 if movable[i] else 0.0)
        self.hold_pos[i, :2] = p[:2] - u * gap * share_i
        self.hold_pos[j, :2] = q[:2] + u * gap * (1.0 - share_i)

    def release(self, i: int, snap: SwarmSnapshot) -> None:
        """UAV i tracks again, its reference restarting from where it is."""
        self.operator_hold[i] = False
        if self.reference is not None:
            self.reference = self.reference.reseed(
                np.arange(len(self.names)) == i, finite(snap.pos_m), finite(snap.vel_m_s)
            )

    def hold_where_they_are(self, flying: np.ndarray, snap: SwarmSnapshot) -> None:
        """The target went stale: the flying UAVs not already held are held where they are."""
        self.hold_pos = np.where((flying & ~self.operator_hold)[:, None], finite(snap.pos_m), self.hold_pos)

    def hold_batch(self, mask: np.ndarray) -> SetpointBatch:
        return hold_setpoints(self.names, self.hold_pos, np.flatnonzero(mask), self.c.setpoint)

    def command(
        self,
        snap: SwarmSnapshot,
        tgt: TargetState,
        active: np.ndarray,
        held: np.ndarray,
        obstacles: np.ndarray | None,
        t_s: float,
    ) -> tuple[ControlTerms, np.ndarray, np.ndarray, SetpointBatch]:
        """Terms, the controller's input state (position, velocity) and the setpoints (not yet
        limited): `active` UAVs are commanded, `held` ones are obstacles in the sum, held in place."""
        c = self.c
        any_held = bool(count_nonzero(held))
        in_sum = active | held if any_held else active
        idx = active.nonzero()[0]
        pos_meas = finite(snap.pos_m)
        vel_meas = finite(snap.vel_m_s)
        if c.feedback == "reference":
            ref = self._checked_reference(active, pos_meas, vel_meas, t_s)
            if any_held:
                ref = ref.reseed(held, self.hold_pos, np.zeros_like(vel_meas))
            terms = control(
                ref.pos_m, ref.vel_m_s, in_sum, tgt.pos_m, tgt.vel_m_s, tgt.acc_m_s2, self.params, obstacles
            )
            self.reference, acc, _ = step_reference(ref, terms.u_m_s2, active, self.dt_s, c.max_speed_m_s)
            batch = reference_setpoints(self.names, ref, acc, idx, c.setpoint, c.position_gain_1_s)
            ctrl_pos, ctrl_vel = ref.pos_m, ref.vel_m_s
        else:
            terms = control(pos_meas, vel_meas, in_sum, tgt.pos_m, tgt.vel_m_s, tgt.acc_m_s2, self.params, obstacles)
            batch, _ = measured_setpoints(
                self.names,
                pos_meas,
                vel_meas,
                terms.u_m_s2,
                idx,
                self.dt_s,
                c.setpoint,
                c.max_speed_m_s,
                c.position_gain_1_s,
            )
            ctrl_pos, ctrl_vel = pos_meas, vel_meas
        if any_held:
            batch = _concat(batch, self.hold_batch(held))
        return terms, ctrl_pos, ctrl_vel, batch

    def _checked_reference(self, active: np.ndarray, pos_meas: np.ndarray, vel_meas: np.ndarray, t_s: float):
        """The reference, with a `deviation` event for each active UAV too far from it (reseeded
        there when controller.reseed_on_deviation)."""
        c = self.c
        ref = self.reference
        d = ref.pos_m - pos_meas
        dev = np.sqrt((d * d).sum(axis=1))  # np.linalg.norm(d, axis=1), exactly, without its overhead
        bad = active & (dev > c.deviation_alarm_m)
        if count_nonzero(bad):
            for i in bad.nonzero()[0]:
                self._emit(
                    t_s, "deviation", self.names[i], f"{self.names[i]}: {dev[i]:.2f} m from its reference", "warning"
                )
            if c.reseed_on_deviation:
                ref = ref.reseed(bad, pos_meas, vel_meas)
        return ref
