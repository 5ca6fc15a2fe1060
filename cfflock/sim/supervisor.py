"""The simulated drones' supervisor (firmware supervisor.c, supervisor_state_machine.c, crtp_supervisor.c).

A mixin of `cfflock.sim.fleet.SimFleet`, its own room because the supervisor's timing is what decides whether a
ground station's verdict is true: the flying bit stays set 2 s after the motors stop (thrust hysteresis), the
Landed state ignores an emergency-stop condition until the landing timeout's Reset (3 s later, when it locks),
the watchdogs are seen at the supervisor's 25 Hz tick and the lock shows one tick after the cut, while the drone
still falls. Pure state + explicit time, as the fleet; the state arrays are the fleet's.
"""

from __future__ import annotations

import math

import numpy as np

from cfflock.sim.kernels import telemetry
from cfflock.sim.physics import _LANDED, _LOCKED, _MOTORS_ON

ESTOP_WDT_S = 1.0  # DEFAULT_EMERGENCY_STOP_WATCHDOG_TIMEOUT
SUP_TICK_S = 0.04  # RATE_SUPERVISOR: the supervisor's state machine runs at 25 Hz
PREFLIGHT_TIMEOUT_S = 30.0  # PREFLIGHT_TIMEOUT_MS: armed but not flying -> disarmed
LANDING_TIMEOUT_S = 3.0  # LANDING_TIMEOUT_MS: Landed -> Reset (disarmed; an e-stop condition locks there)
FLYING_HYSTERESIS_S = 2.0  # IS_FLYING_HYSTERESIS_THRESHOLD: "flying" until 2 s without thrust over idle
_EPS = 1e-9  # deadlines on the supervisor's 40 ms grid meet the 5 ms substep grid up to float rounding


class Supervisor:
    """The supervisor's view and commands of `SimFleet` (see the module docstring)."""

    @property
    def locked(self) -> np.ndarray:
        return self.mode == _LOCKED

    @property
    def armed(self) -> np.ndarray:
        return self._armed & ~self._doomed & (self.mode != _LOCKED)

    def telemetry(self) -> tuple[np.ndarray, np.ndarray]:
        """(vbat, supervisor bits) of every drone in one compiled pass: what each log packet carries."""
        vb = np.empty(self.n)
        sup = np.empty(self.n, np.int64)
        b = self.battery
        telemetry(self.mode, self._on, self._fly_until, self.crashed, self._hl_running,
                  self._hl_hidden, self._doomed, self._lock_t, self._armed, self.t, self.arming_required,
                  self.charge, self.battery_offset, b.v_empty, b.v_full, b.sag_flying, vb, sup)
        return vb, sup

    def supervisor_info(self, i: int) -> int:
        """The drone's ``supervisor.info`` bit field (supervisor.c `updateLogData`); idle CF2.1: 0x20E. One
        formulation for every consumer: the telemetry kernel's."""
        return int(self.telemetry()[1][i])

    def in_landed_state(self, t: float) -> np.ndarray:
        """(n,) bool: the supervisor's Landed state (after the flying hysteresis, before the landing timeout's
        Reset), in which an emergency-stop condition is not acted on (supervisor_state_machine.c)."""
        return (self.mode == _LANDED) & (self._fly_until <= t + _EPS) & (t + _EPS < self._fly_until + LANDING_TIMEOUT_S)

    def _do_emergency_stop(self, i: int, t: float | None = None) -> None:
        t = self.t if t is None else t
        self._estop[i] = True  # latched (crtp_supervisor.c), as the watchdog's condition until a keep-alive
        if bool(self.in_landed_state(t)[i]):  # the Landed state ignores it; its Reset locks
            self._lock_at[i] = self._fly_until[i] + LANDING_TIMEOUT_S
            self._next_event = -math.inf
            return
        self._doomed[i] = True
        self._fly_until[i] = -math.inf  # ExceptFreeFall is not Flying
        self._lock_t[i] = _lock_time(t)
        self._crtp[i] = False
        if self._hl_hidden[i]:
            self._forget_hidden(i)
        if self.mode[i] in (_LANDED, _LOCKED) or self.pos[i, 2] <= self.ground_z:
            self._set_mode(i, _LOCKED)
        else:
            self._motors_off(i, force_fall=True)

    def arm(self, i: int, do_arm: bool) -> tuple[bool, bool]:
        """supervisorRequestArming: (success, armed). Arming succeeds on the ground before the platform is
        armed; disarming a drone whose motors run stops them. An auto-arming CF2.1 re-arms at once."""
        armed = bool(self._armed[i]) and self._accepts(i)
        if do_arm == armed:
            return True, armed
        if do_arm:
            if not self._accepts(i) or self.mode[i] != _LANDED:
                return False, armed
            self._armed[i] = True
            self._disarm_t[i] = self.t + PREFLIGHT_TIMEOUT_S
            self._next_event = -math.inf
            return True, True
        if self.mode[i] in _MOTORS_ON:
            self._motors_off(i)
        self._armed[i] = not self.arming_required
        return True, bool(self._armed[i])

    def emergency_stop(self, i: int) -> None:
        """Latched: free fall (locked one supervisor tick later), LOCKED on the ground, until reboot."""
        if self.mode[i] != _LOCKED and not self._estop[i]:
            self._do_emergency_stop(i)

    def power_off(self, i: int) -> None:
        """The battery shut the drone down (pm_stm32f4.c): motors off at once, nothing accepted until reboot."""
        self.emergency_stop(i)

    def estop_watchdog(self, i: int) -> None:
        """Keep-alive; the first one arms a 1 s dead-man switch that stays armed until reboot."""
        if self.mode[i] == _LOCKED or self._estop[i]:
            return
        if not self._wd_armed[i]:
            self._wd_armed[i] = True
            self._next_event = -math.inf
        self._wd_last[i] = self.t

    def estop_watchdogs(self, idx, t: np.ndarray) -> None:
        """`estop_watchdog(i)` for every `i = idx[k]` (distinct drones), each received at `t[k]` in the current
        substep (cfflock.sim.batches)."""
        idx = np.asarray(idx, dtype=np.intp)
        ok = (self.mode[idx] != _LOCKED) & ~self._estop[idx]
        j = idx[ok]
        if not self._wd_armed[j].all():
            self._wd_armed[j] = True
            self._next_event = -math.inf
        self._wd_last[j] = np.asarray(t, float)[ok]

    def reboot(self, i: int) -> None:
        """Power cycle: LANDED at the current xy on the ground, every latch and timer cleared."""
        self.pos[i, 2] = self.ground_z
        self._estop[i] = False
        self._doomed[i] = False
        self._lock_t[i] = math.inf
        self._crtp[i] = False
        self._relax_t[i] = math.inf
        self._wd_armed[i] = False
        self._wd_last[i] = -math.inf
        self.crashed[i] = False
        self.last_setpoint_t[i] = -math.inf
        if self._hl_hidden[i]:
            self._forget_hidden(i)
        self._armed[i] = not self.arming_required
        self._disarm_t[i] = math.inf
        self._lock_at[i] = math.inf
        self._set_mode(i, _LANDED)
        self._fly_until[i] = -math.inf


def _lock_time(t: float) -> float:
    """The supervisor runs at 25 Hz: the free fall (ExceptFreeFall) begins at its tick at or after `t`, and
    Locked follows one tick later, while the drone still falls."""
    return (math.ceil(t / SUP_TICK_S - _EPS) + 1) * SUP_TICK_S


def _sup_tick_at(t):
    """The supervisor tick at or after `t` (scalar or array): when it sees a deadline pass."""
    return np.ceil(np.asarray(t) / SUP_TICK_S - _EPS) * SUP_TICK_S
