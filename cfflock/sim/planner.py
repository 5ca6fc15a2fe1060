"""The simulated drones' high-level planner (firmware planner.c, crtp_commander_high_level.c) on the bodies.

Why a room of its own: the planner has state the commander's priority does not (a plan can run, or be
planned but not flown), and its acceptance rules are the firmware's, separate from the supervisor and
watchdog rules in `cfflock.sim.fleet.SimFleet`, which derives from this class. Pure state + explicit time.

Rules (crazyflie-firmware 2026.08, cited in docs/vcf.md):
* a take-off is planned only when the planner is idle (planner.c `plan_takeoff`: "not idle" answers 1); a
  land is refused while a land runs; every command answers EBUSY while the supervisor blocks the planner
  (cannot fly: locked, falling, not armed);
* while a streaming set-point holds the commander's priority (it lasts until notify-setpoint-stop,
  commander.c), an HL command is planned but its set-points are ignored: the drone does not move, the
  supervisor shows "HL active", and a later notify-setpoint-stop hands the drone to that plan;
* a streaming set-point stops the planner (commander.c `commanderSetSetpoint`), forgetting such a plan.
"""

from __future__ import annotations

import math

import numpy as np

from cfflock.sim.kernels import plan_gotos
from cfflock.sim.llc import LLCModel
from cfflock.sim.physics import _HL, _LANDED, _MOTORS_ON, BatteryModel, FleetPhysics

LANDED_Z = 0.05  # m above ground: an HL land that ends this low switches the motors off
PLAN_OK = 0
PLAN_REFUSED = 1  # plan_takeoff: planner not idle; plan_land: already landing
EBUSY = 16  # the planner is blocked by the supervisor (crtpCommanderBlock: cannot fly)


class HLPlanner(FleetPhysics):
    """The planner's state per drone; `SimFleet` adds the commander, supervisor and watchdog rules."""

    def __init__(self, starts: np.ndarray, llc: LLCModel | str, rng: np.random.Generator, dt: float,
                 battery: BatteryModel | None, ground_z: float) -> None:
        super().__init__(starts, llc, rng, dt, battery, ground_z)
        n = self.n
        self._crtp = np.zeros(n, dtype=bool)  # CRTP priority held (else HL/lowest); see SimFleet
        self._relax_t = np.full(n, math.inf)  # notify-setpoint-stop time, pending an HL command
        self._hl_p0 = self.pos.copy()
        self._hl_dp = np.zeros((n, 3))
        self._hl_t0 = np.zeros(n)
        self._hl_T = np.ones(n)
        self._hl_running = np.zeros(n, dtype=bool)  # a plan is being evaluated (flown or hidden) and not over
        self._hl_land = np.zeros(n, dtype=bool)  # running/finished trajectory is a land to the ground
        self._hl_hidden = np.zeros(n, dtype=bool)  # planned while the streaming priority held it: not flown
        # a go_to planned while the reference moves starts with its velocity and acceleration (planner.c
        # plan_go_to: from the current goal); c1 = v0·T, c2 = a0·T²/2 of the quintic in normalised time
        self._hl_carry = np.zeros(n, dtype=bool)
        self._hl_c = np.zeros((n, 5, 3))  # its coefficients c1..c5 (offset from p0 = Σ c_k s^k)
        self._any_hidden = False
        self._hl_idx = np.zeros(0, dtype=np.int64)
        self._next_event = -math.inf  # a lower bound of the next timer deadline (SimFleet._handle_events)
        self._landing_poll = False  # a drone is on its way down from a land: touchdowns are checked every substep

    # ------------------------------------------------------------------ hooks SimFleet provides
    def _can_fly(self, i: int) -> bool:
        raise NotImplementedError

    def _set_mode(self, idx, mode: int) -> None:
        raise NotImplementedError

    def _motors_off(self, i: int, force_fall: bool = False) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ planner state
    def _touchdowns(self, tk: float) -> tuple[np.ndarray, np.ndarray]:
        """A drone whose HL landing ended touches down once it is below LANDED_Z: polled every substep while one
        is on its way (`_landing_poll`), without the other timers (their deadline `_next_event` stays; a
        touchdown's mode change resets it). Returns the (landing, touched) masks."""
        landing = (self.mode == _HL) & self._hl_land & ~self._hl_running
        touched = landing & (self.pos[:, 2] < self.ground_z + LANDED_Z)
        for i in np.flatnonzero(touched):
            self.pos[i, 2] = self.ground_z
            self._set_mode(int(i), _LANDED)
        self._landing_poll = bool((landing & ~touched).any())
        return landing, touched

    def hl_finished(self) -> np.ndarray:
        """(n,) bool: the HL planner is idle or its trajectory has ended (supervisor bit 9)."""
        return ~self._hl_running

    def _planner_idle(self, i: int) -> bool:
        """planner.c: IDLE until a plan starts; a finished take-off or go-to still holds (FLYING)."""
        return self.mode[i] != _HL and not self._hl_hidden[i]

    def _planner_pos(self, i: int) -> np.ndarray:
        """Where a new HL trajectory starts: the planner's output if HL flies, else the current state."""
        if self.mode[i] == _HL:
            return self._ref[i].copy()
        return self.pos[i].copy()

    def _forget_hidden(self, idx) -> None:
        """A streaming set-point stopped the planner: a plan it held but never flew is gone."""
        self._hl_running[idx] = False
        self._hl_hidden[idx] = False
        self._any_hidden = bool(self._hl_hidden.any())
        self._next_event = -math.inf

    def _plan(self, i: int, goal, duration: float, land: bool, carry: bool = False) -> None:
        """Plan a trajectory from the planner's position; fly it unless the streaming priority holds. `carry`
        (a go_to): from the planner's current velocity and acceleration too, as the firmware's plan_go_to,
        so go_tos sent every control tick make one smooth reference instead of a stop every tick."""
        T = max(float(duration), 1e-3)
        if carry and self.mode[i] == _HL:  # from the reference, with its velocity and acceleration (plan_gotos)
            plan_gotos(np.array([i], np.int64), np.array([self.t]), np.array([T]),
                       np.asarray(goal, dtype=float).reshape(1, 3), self._ref, self._hl_t0, self._hl_T, self._hl_c,
                       self._hl_p0, self._hl_dp, self._hl_carry, self._hl_running)
        else:  # from rest (a take-off, a land, a go_to of a drone HL does not fly: its rates are zero)
            p0 = self._planner_pos(i)
            self._hl_p0[i] = p0
            self._hl_dp[i] = np.asarray(goal, dtype=float) - p0
            self._hl_t0[i] = self.t
            self._hl_T[i] = T
            self._hl_carry[i] = False
        self._hl_running[i] = True
        self._hl_land[i] = land
        if self._crtp[i]:  # commander.c: the HL set-points have a lower priority than the streamed one
            self._hl_hidden[i] = True
            self._any_hidden = True
        else:
            self._fly_plan(i)
        self._next_event = -math.inf

    def hl_gotos_at(self, idx, xyzd, t) -> None:
        """`hl_goto(idx[k], xyzd[k, :3], xyzd[k, 3])` for distinct drones, each received at `t[k]` within the
        current substep (the mock's batched commands, cfflock.sim.batches): the drones an HL plan flies (the
        flock's go_to every tick) are planned in one vectorised pass with `_plan`'s arithmetic, any other one
        alone."""
        idx = np.asarray(idx, dtype=np.intp).reshape(-1)
        xyzd = np.asarray(xyzd, dtype=float).reshape(-1, 4)
        t = np.asarray(t, dtype=float).reshape(-1)
        fast = (self.mode[idx] == _HL) & ~self._crtp[idx] & ~self._hl_hidden[idx]
        fast &= np.array([self._can_fly(int(i)) for i in idx[fast]], bool) if fast.any() else fast
        now = self.t
        for k in np.flatnonzero(~fast).tolist():  # one at a time, at its own time (within this substep)
            self.t = float(t[k])
            self.hl_goto(int(idx[k]), xyzd[k, :3], float(xyzd[k, 3]))
        self.t = now
        if not fast.any():
            return
        j, tj = np.ascontiguousarray(idx[fast], np.int64), np.ascontiguousarray(t[fast])
        T = np.maximum(xyzd[fast, 3], 1e-3)
        # from the reference (an HL-flown drone's planner position), with its velocity and acceleration, compiled
        # for the flock's go_to every tick
        plan_gotos(j, tj, T, np.ascontiguousarray(xyzd[fast, :3]), self._ref, self._hl_t0, self._hl_T, self._hl_c,
                   self._hl_p0, self._hl_dp, self._hl_carry, self._hl_running)
        self._hl_land[j] = False
        self._relax_t[j] = math.inf
        self._hl_idx = np.flatnonzero(self._hl_running & (self.mode == _HL))
        # these drones already fly HL plans: their modes and watchdogs are as they were, a relax timer only went
        # away, so the one new deadline is the new plans' end (the old next event stays a lower bound)
        self._next_event = min(self._next_event, float((tj + T).min()))

    def _fly_plan(self, i: int) -> None:
        """The planner's set-points drive drone i from now on (HL mode)."""
        self._crtp[i] = False
        self._relax_t[i] = math.inf
        if self._hl_hidden[i]:
            self._hl_hidden[i] = False
            self._any_hidden = bool(self._hl_hidden.any())
        if self.mode[i] != _HL:
            self._set_mode(i, _HL)
            self._hl_running[i] = self.t < self._hl_t0[i] + self._hl_T[i]  # _set_mode keeps it only in HL
            self._update_hl_ref(self.t, np.array([i]))
        self._hl_idx = np.flatnonzero(self._hl_running & (self.mode == _HL))

    def _update_hl_ref(self, tk: float, idx: np.ndarray) -> None:
        # minimum-jerk (quintic) profile: zero velocity and acceleration at both ends
        s = np.clip((tk - self._hl_t0[idx]) / self._hl_T[idx], 0.0, 1.0)
        carry = self._hl_carry[idx]
        if carry.any():  # some start moving (a go_to replanned in flight): Σ c_k s^k, by Horner
            j, u = idx[carry], s[carry][:, None]
            c = self._hl_c[j]
            self._ref[j] = self._hl_p0[j] + u * (c[:, 0] + u * (c[:, 1] + u * (c[:, 2] + u * (c[:, 3] + u * c[:, 4]))))
            idx, s = idx[~carry], s[~carry]
        s = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        self._ref[idx] = self._hl_p0[idx] + self._hl_dp[idx] * s[:, None]

    # ------------------------------------------------------------------ commands (reply codes as the firmware's)
    def hl_takeoff(self, i: int, height: float, duration: float) -> int:
        """Take off to absolute ``height`` above the planner's xy; only from an idle planner."""
        if not self._can_fly(i):
            return EBUSY
        if not self._planner_idle(i):
            return PLAN_REFUSED
        p = self._planner_pos(i)
        self._plan(i, [p[0], p[1], height], duration, land=False)
        return PLAN_OK

    def hl_land(self, i: int, height: float, duration: float) -> int:
        """Descend to absolute ``height``; ending within 5 cm of the ground switches the motors off."""
        if not self._can_fly(i):
            return EBUSY
        if self._hl_land[i] and self._hl_running[i] and (self.mode[i] == _HL or self._hl_hidden[i]):
            return PLAN_REFUSED
        if self.mode[i] == _LANDED:
            return PLAN_OK  # a land on the ground plans a trajectory at the ground: nothing moves
        p = self._planner_pos(i)
        self._plan(i, [p[0], p[1], height], duration, land=height < self.ground_z + LANDED_Z)
        return PLAN_OK

    def hl_goto(self, i: int, xyz, duration: float) -> int:
        if not self._can_fly(i):
            return EBUSY
        if self.mode[i] != _LANDED:
            self._plan(i, xyz, duration, land=False, carry=True)
        return PLAN_OK

    def hl_stop(self, i: int) -> int:
        """HL stop turns the motors off unless a streamed set-point holds the priority (it does not hover);
        it always stops the planner."""
        if self._hl_hidden[i]:
            self._forget_hidden(i)
        elif self._can_fly(i) and not self._crtp[i] and self.mode[i] in _MOTORS_ON:
            self._motors_off(i)
        return PLAN_OK
