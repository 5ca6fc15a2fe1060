"""The one interface every radio implements: the real cflib adapter, the in-process mock, the UDP fleet.

It is shaped by how cflib really behaves (cflib-notes §4, §7): estimates arrive asynchronously per drone
with timestamps; every command is fire-and-forget; links are slow to open, can die or go silent; take-off
and landing go through the high-level commander. Nothing here may block the flight loop: `poll()` only
drains what has arrived, and commands only enqueue.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class LinkState(enum.Enum):
    CONNECTING = "connecting"
    UP = "up"
    LOST = "lost"  # was up, then died (socket error, cflib connection_lost)
    FAILED = "failed"  # never came up within the deadline
    CLOSED = "closed"



# supervisor.info bits (cflib-notes §4, "Variables to log")
SUP_CAN_BE_ARMED = 1 << 0
SUP_ARMED = 1 << 1
SUP_AUTO_ARMED = 1 << 2
SUP_CAN_FLY = 1 << 3
SUP_FLYING = 1 << 4
SUP_TUMBLED = 1 << 5
SUP_LOCKED = 1 << 6
SUP_CRASHED = 1 << 7
SUP_HL_ACTIVE = 1 << 8
SUP_HL_TRAJ_FINISHED = 1 << 9

#: HL commander result codes (crtp_commander_high_level.c, planner.c): the answer's byte 3
HL_OK, HL_REFUSED, HL_EBUSY = 0, 1, 16
HL_CMD_TAKEOFF2 = 7
#: A take-off is confirmed when the estimate is within max(TAKEOFF_TOL_M, TAKEOFF_TOL_FRAC · height) of the
#: commanded height and the supervisor flies: LPS z noise is σ ≈ 0.12 m, so a tighter band would miss a drone
#: that is at height on one noisy sample (the flight's judge and preflight share this one rule).
TAKEOFF_TOL_M = 0.3
TAKEOFF_TOL_FRAC = 0.25


def takeoff_tolerance(height: float) -> float:
    return max(TAKEOFF_TOL_M, TAKEOFF_TOL_FRAC * height)


def takeoff_status(z: float, supervisor: int, height: float, hl_result: int | None = None) -> tuple[bool, str]:
    """Whether a drone's take-off is confirmed, from what its estimates carry, and if not, why.

    Confirmed: the estimated height is within `takeoff_tolerance` of the commanded one and supervisor.info
    says flying (bit 4). The reason names the firmware's answer when there is one (`HlReplies`): refused by
    the planner (it was not idle), or EBUSY (the supervisor blocks it: locked, not armed)."""
    flying = bool(supervisor & SUP_FLYING)
    if flying and abs(z - height) <= takeoff_tolerance(height):
        return True, ""
    if hl_result == HL_EBUSY:
        why = f"take-off refused: the supervisor blocks the planner (EBUSY, supervisor.info 0x{supervisor:03x})"
    elif hl_result == HL_REFUSED:
        why = "take-off refused: the planner was not idle"
    elif supervisor & SUP_LOCKED:
        why = f"supervisor locked (0x{supervisor:03x})"
    elif not flying:
        why = (f"not flying (supervisor.info 0x{supervisor:03x}), estimate at {z:.2f} m"
               + ("; planned but not flown - a streaming priority left by an earlier set-point?"
                  if supervisor & SUP_HL_ACTIVE else ""))
    else:
        why = f"at {z:.2f} m, commanded {height:.2f} m"
    return False, why


@dataclass(slots=True)
class Estimate:
    """One log packet as the ground station received it (not frozen: a frozen init costs 3 µs, and a 50 Hz
    fleet of 30 makes 1500 of these a second; nothing downstream mutates one)."""

    drone: int  # index in mission order
    t_recv: float  # ground-station clock time of arrival, s
    t_drone: float  # drone timestamp, s
    pos: np.ndarray  # (3,) position estimate, m
    yaw_deg: float
    vbat: float  # V
    supervisor: int  # supervisor.info bits
    var: np.ndarray | None = None  # kalman position variance (3,), when logged


@dataclass(slots=True)
class EstimateBatch:
    """Estimates as arrays, one row per packet in arrival order: what the loop ingests every tick.

    The mock delivers a whole log sample of the fleet as one batch; at 50 Hz and 30 drones, building and
    unpacking 1500 `Estimate` objects a second was a visible share of a simulation's time."""

    drone: np.ndarray  # (m,) intp
    t_recv: np.ndarray  # (m,)
    t_drone: np.ndarray  # (m,)
    pos: np.ndarray  # (m,3)
    vbat: np.ndarray  # (m,)
    supervisor: np.ndarray  # (m,) int64
    var: np.ndarray | None = None  # (m,3); NaN rows for packets without variance

    def __len__(self) -> int:
        return len(self.drone)

    @staticmethod
    def of(ests: list[Estimate]) -> EstimateBatch:
        var = None
        if any(e.var is not None for e in ests):
            var = np.array([np.full(3, np.nan) if e.var is None else np.asarray(e.var, float) for e in ests])
        return EstimateBatch(
            np.array([e.drone for e in ests], np.intp), np.array([e.t_recv for e in ests], float),
            np.array([e.t_drone for e in ests], float), np.array([e.pos for e in ests], float).reshape(-1, 3),
            np.array([e.vbat for e in ests], float), np.array([e.supervisor for e in ests], np.int64), var)

    @staticmethod
    def concat(batches: list[EstimateBatch]) -> EstimateBatch:
        if len(batches) == 1:
            return batches[0]
        if not batches:
            return EstimateBatch.of([])
        var = None
        if any(b.var is not None for b in batches):
            var = np.concatenate([np.full((len(b), 3), np.nan) if b.var is None else b.var for b in batches])
        return EstimateBatch(*(np.concatenate([getattr(b, f) for b in batches]) for f in
                               ("drone", "t_recv", "t_drone", "pos", "vbat", "supervisor")), var)

    def estimates(self) -> list[Estimate]:
        var = self.var
        return [Estimate(int(self.drone[k]), float(self.t_recv[k]), float(self.t_drone[k]), self.pos[k].copy(), 0.0,
                         float(self.vbat[k]), int(self.supervisor[k]),
                         None if var is None or not np.isfinite(var[k]).all() else var[k].copy())
                for k in range(len(self))]


@dataclass(frozen=True)
class LinkInfo:
    state: LinkState
    detail: str = ""


@runtime_checkable
class Radio(Protocol):
    """Every call returns at once; implementations queue work on their own threads where it could stall."""

    def open(self, deadline_s: float) -> dict[int, LinkInfo]:
        """Open every link in parallel; returns per drone within `deadline_s` whatever happened."""
        ...

    def poll(self) -> list[Estimate]:
        """Estimates received since the last call, in arrival order."""
        ...

    def poll_batch(self) -> EstimateBatch:
        """`poll()` as one batch of arrays (the flight loop's call)."""
        ...

    def send_position(self, i: int, xyz: np.ndarray, yaw_deg: float = 0.0) -> None: ...

    def send_positions(self, idx: np.ndarray, xyz: np.ndarray) -> None:
        """`send_position(idx[k], xyz[k], 0)` for every k: one call per tick for the whole flock."""
        ...

    def takeoff(self, i: int, height: float, duration_s: float) -> None: ...

    def land(self, i: int, height: float, duration_s: float) -> None: ...

    def go_to(self, i: int, xyz: np.ndarray, duration_s: float) -> None: ...

    def notify_setpoint_stop(self, i: int) -> None: ...

    def emergency_stop(self, i: int) -> None: ...

    def keepalive(self, i: int) -> None:
        """The supervisor's emergency-stop watchdog keep-alive (1 s timeout once armed)."""
        ...

    def link(self, i: int) -> LinkInfo: ...

    def close(self) -> None:
        """Close every link. Only call with every drone on the ground: closing cuts motors."""
        ...

    def truth(self) -> np.ndarray | None:
        """Ground-truth positions (n, 3) in simulation; None on real hardware."""
        ...


# ------------------------------------------------------------------ optional capabilities
# A radio may offer more than `Radio`; each extra is its own Protocol so a caller asks
# `isinstance(radio, EstimatorReset)` instead of probing attributes. `CflibRadio` has them all, `MockRadio` none.
@runtime_checkable
class EstimatorReset(Protocol):
    """The drone's estimator can be reset and its Kalman variance is logged (the preflight convergence check)."""

    def reset_estimator(self, i: int) -> None:
        """kalman.resetEstimation 1 -> 0; returns at once."""
        ...

    def has_variance(self, i: int) -> bool:
        """True once drone i's variance log block runs (its estimates then carry `var`)."""
        ...


@runtime_checkable
class ParamAccess(Protocol):
    """Firmware parameters by full name (`loco.mode`), as cflib caches them after connecting."""

    def param(self, i: int, name: str) -> str | None:
        """The value as text, or None when it is not in the TOC (or not known yet)."""
        ...

    def set_param(self, i: int, name: str, value: float | int) -> None:
        """Queue a write; returns at once."""
        ...


@runtime_checkable
class HlReplies(Protocol):
    """The HL commander's answers (cflib ignores them): (command, result code, receive time) of the last one."""

    def hl_reply(self, i: int) -> tuple[int, int, float] | None: ...


@runtime_checkable
class Arming(Protocol):
    """The supervisor's arming request (CF2.1 Brushless and Bolt: CONFIG_MOTORS_REQUIRE_ARMING). A platform
    needs it when its supervisor.info shows neither armed (bit 1) nor auto-armed (bit 2); it is armed once
    bits 1 and 3 (can fly) are set."""

    def arm(self, i: int) -> None:
        """Queue the arming request; returns at once."""
        ...


@runtime_checkable
class PositioningMode(Protocol):
    """The positioning system's running mode as the drone logs it (`loco.mode` log variable: 1 TWR, 2 TDoA2,
    3 TDoA3; 0 before the deck started). The `loco.mode` parameter is only the request (0 = auto)."""

    def loco_mode(self, i: int) -> int | None: ...


@runtime_checkable
class PowerState(Protocol):
    """The power-management state `pm.state` (0 battery, 1 charging, 2 charged, 3 low power, 4 shutdown)."""

    def pm_state(self, i: int) -> int | None: ...


class RadioUnavailable(Exception):
    """No radio can be used (no Crazyradio plugged in, cflib missing): a one-line message for the user."""
