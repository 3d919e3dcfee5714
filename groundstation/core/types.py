"""Frozen data types shared by the core and the drivers.

Everything is in the world frame (x, y on the floor, z up, metres) unless a name says `local`.
Arrays are read-only once a value is built, so a snapshot cannot be changed behind the tick's back.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.frozen import fast_init


def frozen_array(values, dtype=float) -> np.ndarray:
    """Copy `values` into a new read-only array."""
    arr = np.array(values, dtype=dtype, copy=True)
    arr.setflags(write=False)
    return arr


class UavMode(enum.Enum):
    """The mission's view of one UAV."""

    IDLE = "idle"
    TAKING_OFF = "taking_off"
    TRACKING = "tracking"
    HOLDING = "holding"
    FAILED = "failed"
    LANDING = "landing"
    LANDED = "landed"


class SetpointKind(enum.Enum):
    """How a setpoint is sent to a Crazyflie (cflib commander)."""

    POSITION = "position"  # send_position_setpoint(x, y, z, yaw_deg)
    FULL_STATE = "full_state"  # send_full_state_setpoint(pos, vel, acc, quat, rates)


class FailMode(enum.Enum):
    """What an injected failure does to a UAV."""

    LAND = "land"  # the UAV lands by itself (the paper's lab test)
    MOTORS = "motors"  # the motors stop: the UAV drops
    LINK = "link"  # its link goes silent (simulated world only)


@dataclass(frozen=True)
class UavSample:
    """The latest state of one UAV as its link last reported it (what a mailbox holds)."""

    pos_m: tuple[float, float, float]
    vel_m_s: tuple[float, float, float]
    stamp_s: float  # clock time the estimate arrived at the ground station
    battery_v: float = float("nan")
    is_flying: bool = False
    can_fly: bool = True
    is_locked: bool = False
    is_tumbled: bool = False


@fast_init
@dataclass(frozen=True)
class SwarmSnapshot:
    """One consistent view of the whole swarm, frozen at the start of a tick."""

    t_s: float
    names: tuple[str, ...]
    pos_m: np.ndarray  # (N, 3) world
    vel_m_s: np.ndarray  # (N, 3) world
    stamp_s: np.ndarray  # (N,) clock time of each estimate; -inf if never received
    battery_v: np.ndarray  # (N,)
    is_flying: np.ndarray  # (N,) bool
    is_locked: np.ndarray  # (N,) bool
    is_tumbled: np.ndarray  # (N,) bool

    @property
    def age_s(self) -> np.ndarray:
        return self.t_s - self.stamp_s

    @staticmethod
    def from_samples(t_s: float, names: tuple[str, ...], samples: list[UavSample | None]) -> SwarmSnapshot:
        n = len(names)
        pos = np.full((n, 3), np.nan)
        vel = np.full((n, 3), np.nan)
        stamp = np.full(n, -np.inf)
        vbat = np.full(n, np.nan)
        flying = np.zeros(n, bool)
        locked = np.zeros(n, bool)
        tumbled = np.zeros(n, bool)
        for i, s in enumerate(samples):
            if s is None:
                continue
            pos[i] = s.pos_m
            vel[i] = s.vel_m_s
            stamp[i] = s.stamp_s
            vbat[i] = s.battery_v
            flying[i] = s.is_flying
            locked[i] = s.is_locked
            tumbled[i] = s.is_tumbled
        for a in (pos, vel, stamp, vbat, flying, locked, tumbled):
            a.setflags(write=False)
        return SwarmSnapshot(t_s, names, pos, vel, stamp, vbat, flying, locked, tumbled)


@fast_init
@dataclass(frozen=True)
class TargetState:
    """The target's estimated state in the world frame at the time `t_s` it was asked for."""

    t_s: float
    pos_m: np.ndarray  # (3,), z = 0 on the floor
    vel_m_s: np.ndarray  # (3,)
    acc_m_s2: np.ndarray  # (3,)
    age_s: float  # how old the newest measurement behind it is
    valid: bool = True
    reason: str = ""


@fast_init
@dataclass(frozen=True)
class SetpointBatch:
    """One setpoint per named UAV for one tick; sent from one place (`SwarmLink.send`)."""

    names: tuple[str, ...]
    kind: SetpointKind
    pos_m: np.ndarray  # (M, 3)
    vel_m_s: np.ndarray  # (M, 3)
    acc_m_s2: np.ndarray  # (M, 3)
    yaw_deg: np.ndarray = field(default=None)  # (M,)

    def __post_init__(self):
        if self.yaw_deg is None:
            object.__setattr__(self, "yaw_deg", np.zeros(len(self.names)))
