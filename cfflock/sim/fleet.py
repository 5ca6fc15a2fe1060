"""Simulated Crazyflie fleet: the firmware's commander/supervisor rules on top of the drones' physics.

Pure state + explicit rng + explicit time: nothing here reads a clock, sleeps or starts a thread. Time
advances only through ``advance_to(t)``; commands act at the current ``t`` and take effect from the next
integration substep (zero-order hold). Substeps lie on the fixed global grid k·dt, so results do not
depend on how ``advance_to`` calls are chunked. The bodies, the dynamics rows per mode and the battery are
`cfflock.sim.physics`; timers (watchdogs, relax grace, HL trajectory ends) are checked only when the
earliest pending deadline has passed.

Firmware rules modelled (cflib-notes §7): CRTP set-points beat the HL planner; notify-setpoint-stop hands
over to HL or drops the drone; the commander watchdog (0.5 s level-out, 2 s free fall then lock);
stop set-point; latched emergency stop; the emergency-stop watchdog; crash on hard ground contact.
"""

from __future__ import annotations

import math

import numpy as np

from cfflock.sim.kernels import telemetry
from cfflock.sim.llc import LLCModel
from cfflock.sim.physics import (  # noqa: F401 - DroneMode: imported from here by every user of the fleet
    _FALLING,
    _HL,
    _LANDED,
    _LEVEL_OUT,
    _LOCKED,
    _MOTORS_ON,
    _STREAM,
    AIRBORNE_Z,
    BatteryModel,
    DroneMode,
    FleetPhysics,
)

WDT_LEVEL_OUT_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_SHUTDOWN_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN
ESTOP_WDT_S = 1.0  # DEFAULT_EMERGENCY_STOP_WATCHDOG_TIMEOUT
RELAX_GRACE_S = 0.02  # after notify-setpoint-stop, the HL command must follow within ~one tick
LANDED_Z = 0.05  # m above ground: an HL land that ends this low switches the motors off
CRASH_SPEED = 0.5  # m/s vertical impact speed above which a fall is a crash


class SimFleet(FleetPhysics):
    """n simulated Crazyflies; see the module docstring and docs/mock.md."""

    def __init__(
        self,
        starts: np.ndarray,
        llc: LLCModel | str,
        rng: np.random.Generator,
        dt: float = 0.005,
        battery: BatteryModel | None = None,
        ground_z: float = 0.0,
    ) -> None:
        super().__init__(starts, llc, rng, dt, battery, ground_z)
        n = self.n
        self.crashes = np.zeros(n, dtype=np.int64)  # crash count (kept across reboots)
        self.crashed = np.zeros(n, dtype=bool)  # supervisor "crashed" bit, cleared by reboot
        self.last_setpoint_t = np.full(n, -math.inf)
        self._crtp = np.zeros(n, dtype=bool)  # CRTP priority held (else HL/lowest)
        self._relax_t = np.full(n, math.inf)  # notify-setpoint-stop time, pending an HL command
        self._doomed = np.zeros(n, dtype=bool)  # free fall that ends LOCKED (watchdog, e-stop)
        self._estop = np.zeros(n, dtype=bool)  # latched emergency stop
        self._wd_armed = np.zeros(n, dtype=bool)
        self._wd_last = np.full(n, -math.inf)
        self._hl_p0 = self.pos.copy()
        self._hl_dp = np.zeros((n, 3))
        self._hl_t0 = np.zeros(n)
        self._hl_T = np.ones(n)
        self._hl_running = np.zeros(n, dtype=bool)
        self._hl_land = np.zeros(n, dtype=bool)  # running/finished trajectory is a land to the ground
        self._hl_idx = np.zeros(0, dtype=np.int64)
        self._next_event = -math.inf
        self._set_mode(np.arange(n), _LANDED)

    # ------------------------------------------------------------------ supervisor view
    @property
    def locked(self) -> np.ndarray:
        return self.mode == _LOCKED

    def hl_finished(self) -> np.ndarray:
        """(n,) bool: the HL planner is idle or its trajectory has ended (supervisor bit 9)."""
        return ~self._hl_running

    def telemetry(self) -> tuple[np.ndarray, np.ndarray]:
        """(vbat, supervisor bits) of every drone in one compiled pass: what each log packet carries."""
        vb = np.empty(self.n)
        sup = np.empty(self.n, np.int64)
        b = self.battery
        telemetry(self.mode, self._on, self.pos, self.ground_z + AIRBORNE_Z, self.crashed, self._hl_running,
                  self.charge, self.battery_offset, b.v_empty, b.v_full, b.sag_flying, vb, sup)
        return vb, sup

    def supervisor_info(self, i: int) -> int:
        """The drone's ``supervisor.info`` bit field (cflib-notes §4)."""
        m = int(self.mode[i])
        locked = m == _LOCKED
        bits = 0
        if not locked:
            bits |= (1 << 0) | (1 << 1) | (1 << 3)  # can be armed, armed (CF2.1 auto-arms), can fly
        if m in _MOTORS_ON and self.pos[i, 2] > self.ground_z + AIRBORNE_Z:
            bits |= 1 << 4
        if locked:
            bits |= 1 << 6
        if self.crashed[i]:
            bits |= 1 << 7
        if m == _HL:
            bits |= 1 << 8
        if not self._hl_running[i]:
            bits |= 1 << 9
        return bits

    # ------------------------------------------------------------------ time
    def advance_to(self, t: float) -> None:
        """Integrate up to the last grid point k·dt ≤ t; ``self.t`` becomes ``t``."""
        t = float(t)
        if t < self.t - 1e-12:
            raise ValueError(f"advance_to({t}) is before the current time {self.t}")
        k_end = int(math.floor(t / self.dt + 1e-9))
        while self._k < k_end:
            tk = self._k * self.dt
            if tk >= self._next_event:
                self._handle_events(tk)
            # an HL trajectory moves the reference every substep: one substep at a time while one runs
            stop = self._k + 1 if self._hl_idx.size else k_end
            if self._hl_idx.size:
                self._update_hl_ref(tk, self._hl_idx)
            self._substeps(stop, self._next_event)
            z = self.pos[:, 2]
            if z.min() < self.ground_z:
                self._ground_contact(np.flatnonzero(z < self.ground_z))
        self.t = max(self.t, t)

    def _ground_contact(self, idx: np.ndarray) -> None:
        gz = self.ground_z
        for i in idx[self.mode[idx] == _FALLING]:
            impact = -self.vel[i, 2]
            self.pos[i, 2] = gz
            if impact > CRASH_SPEED:
                self.crashes[i] += 1
                self.crashed[i] = True
            lock = impact > CRASH_SPEED or self._doomed[i]
            self._set_mode(i, _LOCKED if lock else _LANDED)
        self.pos[idx, 2] = gz
        self.vel[idx, 2] = np.maximum(self.vel[idx, 2], 0.0)

    def _handle_events(self, tk: float) -> None:
        """Apply every timer whose deadline has passed at grid time tk, then find the next deadline."""
        age = tk - self.last_setpoint_t
        # estop watchdog first: it latches and overrides everything
        for i in np.flatnonzero(self._wd_armed & ~self._estop & (tk - self._wd_last > ESTOP_WDT_S)):
            self._do_emergency_stop(int(i))
        stream_like = self._stream_like()
        for i in np.flatnonzero(stream_like & ~self._crtp & (tk - self._relax_t >= RELAX_GRACE_S)):
            # relaxed priority, no HL command followed: the stopped planner outputs motors-off
            self._motors_off(int(i))
        stream_like = self._stream_like()
        for i in np.flatnonzero(stream_like & self._crtp & (age > WDT_SHUTDOWN_S)):
            self._doomed[i] = True
            self._motors_off(int(i), force_fall=True)
        for i in np.flatnonzero((self.mode == _STREAM) & self._crtp & (age > WDT_LEVEL_OUT_S)):
            self._set_mode(int(i), _LEVEL_OUT)
        # HL trajectory ends
        ended = self._hl_running & (tk >= self._hl_t0 + self._hl_T)
        if ended.any():
            idx = np.flatnonzero(ended)
            self._update_hl_ref(tk, idx)
            self._hl_running[idx] = False
            self._hl_idx = np.flatnonzero(self._hl_running & (self.mode == _HL))
        landing = (self.mode == _HL) & self._hl_land & ~self._hl_running
        touched = landing & (self.pos[:, 2] < self.ground_z + LANDED_Z)
        for i in np.flatnonzero(touched):
            self.pos[i, 2] = self.ground_z
            self._set_mode(int(i), _LANDED)
        # next deadline (a lower bound is enough: an early check just finds nothing to do)
        m = self.mode
        flying_stream = self._stream_like()
        inf = math.inf
        cands = [
            np.where((m == _STREAM) & self._crtp, self.last_setpoint_t + WDT_LEVEL_OUT_S, inf),
            np.where(flying_stream & self._crtp, self.last_setpoint_t + WDT_SHUTDOWN_S, inf),
            np.where(flying_stream & ~self._crtp, self._relax_t + RELAX_GRACE_S, inf),
            np.where(self._wd_armed & ~self._estop, self._wd_last + ESTOP_WDT_S, inf),
            np.where(self._hl_running, self._hl_t0 + self._hl_T, inf),
        ]
        nxt = min(float(c.min()) for c in cands)
        if (landing & ~touched).any():
            nxt = tk  # poll a landing every substep until it touches down
        self._next_event = nxt if nxt > tk else tk + 0.5 * self.dt

    # ------------------------------------------------------------------ mode bookkeeping
    def _stream_like(self) -> np.ndarray:
        return (self.mode == _STREAM) | (self.mode == _LEVEL_OUT)

    def _set_mode(self, idx, mode: int) -> None:
        """Set the mode of drones ``idx``: their dynamics rows, and the planner state a mode change ends."""
        self._set_rows(idx, mode)
        if mode in (_LANDED, _LOCKED):
            self._hl_running[idx] = False
            self._doomed[idx] = False
        if mode != _HL:
            self._hl_running[idx] = False
        self._hl_idx = np.flatnonzero(self._hl_running & (self.mode == _HL))
        self._next_event = -math.inf

    def _motors_off(self, i: int, force_fall: bool = False) -> None:
        self._hl_running[i] = False
        self._relax_t[i] = math.inf
        if force_fall or self.pos[i, 2] > self.ground_z + AIRBORNE_Z:
            self._set_mode(i, _FALLING)
            if self.pos[i, 2] <= self.ground_z and self._doomed[i]:
                self._set_mode(i, _LOCKED)
        else:
            self._set_mode(i, _LANDED)

    def _do_emergency_stop(self, i: int) -> None:
        self._estop[i] = True
        self._doomed[i] = True
        self._crtp[i] = False
        if self.mode[i] in (_LANDED, _LOCKED) or self.pos[i, 2] <= self.ground_z:
            self._set_mode(i, _LOCKED)
        else:
            self._motors_off(i, force_fall=True)

    def _accepts(self, i: int) -> bool:
        """False while locked or in a latched free fall."""
        return self.mode[i] != _LOCKED and not self._doomed[i]

    # ------------------------------------------------------------------ high-level commander
    def _planner_pos(self, i: int) -> np.ndarray:
        """Where a new HL trajectory starts: the planner's output if HL flies, else the current state."""
        if self.mode[i] == _HL:
            return self._ref[i].copy()
        return self.pos[i].copy()

    def _hl_accepts(self, i: int) -> bool:
        # a CRTP set-point holds priority until relaxed (or until it is older than the shutdown timeout)
        return self._accepts(i) and (not self._crtp[i] or self.t - self.last_setpoint_t[i] > WDT_SHUTDOWN_S)

    def _start_hl(self, i: int, goal, duration: float, land: bool) -> None:
        p0 = self._planner_pos(i)
        self._crtp[i] = False
        self._relax_t[i] = math.inf
        if self.mode[i] != _HL:
            self._ref[i] = p0
            self._set_mode(i, _HL)
        self._hl_p0[i] = p0
        self._hl_dp[i] = np.asarray(goal, dtype=float) - p0
        self._hl_t0[i] = self.t
        self._hl_T[i] = max(float(duration), 1e-3)
        self._hl_running[i] = True
        self._hl_land[i] = land
        self._hl_idx = np.flatnonzero(self._hl_running & (self.mode == _HL))
        self._next_event = -math.inf

    def _update_hl_ref(self, tk: float, idx: np.ndarray) -> None:
        # minimum-jerk (quintic) profile: zero velocity and acceleration at both ends
        s = np.clip((tk - self._hl_t0[idx]) / self._hl_T[idx], 0.0, 1.0)
        s = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
        self._ref[idx] = self._hl_p0[idx] + self._hl_dp[idx] * s[:, None]

    def hl_takeoff(self, i: int, height: float, duration: float) -> None:
        """Take off to absolute height ``height`` above the current xy (also a vertical go-to in HL)."""
        if self._hl_accepts(i):
            p = self._planner_pos(i)
            self._start_hl(i, [p[0], p[1], height], duration, land=False)

    def hl_land(self, i: int, height: float, duration: float) -> None:
        """Descend to absolute ``height``; ending within 5 cm of the ground switches the motors off."""
        if self._hl_accepts(i) and self.mode[i] != _LANDED:
            p = self._planner_pos(i)
            self._start_hl(i, [p[0], p[1], height], duration, land=height < self.ground_z + LANDED_Z)

    def hl_goto(self, i: int, xyz, duration: float) -> None:
        if self._hl_accepts(i) and self.mode[i] != _LANDED:
            self._start_hl(i, xyz, duration, land=False)

    def hl_stop(self, i: int) -> None:
        """HL stop turns the motors off (it does not hover)."""
        if self._hl_accepts(i) and self.mode[i] in (_HL, _STREAM, _LEVEL_OUT):
            self._crtp[i] = False
            self._motors_off(i)

    # ------------------------------------------------------------------ low-level commander
    def position_setpoint(self, i: int, xyz, yaw_deg: float = 0.0) -> None:
        """Streamed set-point: takes CRTP priority (stops the HL planner); yaw is ignored."""
        if not self._accepts(i):
            return
        self._ref[i] = xyz
        self.last_setpoint_t[i] = self.t
        if self.mode[i] != _STREAM or not self._crtp[i]:
            self._crtp[i] = True
            self._relax_t[i] = math.inf
            self._set_mode(i, _STREAM)

    def position_setpoints(self, idx, xyz) -> None:
        """``position_setpoint(i, xyz[k])`` for every ``i = idx[k]`` (distinct drones) in one call."""
        idx = np.asarray(idx, dtype=np.intp).reshape(-1)
        xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
        acc = (self.mode[idx] != _LOCKED) & ~self._doomed[idx]
        j = idx[acc]
        if j.size == 0:
            return
        self._ref[j] = xyz[acc]
        self.last_setpoint_t[j] = self.t
        sw = j[(self.mode[j] != _STREAM) | ~self._crtp[j]]
        if sw.size:
            self._crtp[sw] = True
            self._relax_t[sw] = math.inf
            self._set_mode(sw, _STREAM)

    def notify_setpoint_stop(self, i: int) -> None:
        """Relax priority: the next HL command takes over; without one within 20 ms the drone drops."""
        if not self._accepts(i) or not self._crtp[i]:
            return
        self._crtp[i] = False
        if self.mode[i] in (_STREAM, _LEVEL_OUT):
            self._relax_t[i] = self.t
            self._next_event = -math.inf

    def stop_setpoint(self, i: int) -> None:
        """Stop set-point: motors off now (falls if airborne); not latched."""
        if not self._accepts(i):
            return
        self._crtp[i] = True
        self.last_setpoint_t[i] = self.t
        self._motors_off(i)

    # ------------------------------------------------------------------ supervisor
    def emergency_stop(self, i: int) -> None:
        """Latched: free fall, then LOCKED on the ground whatever follows, until reboot."""
        if self.mode[i] != _LOCKED and not self._estop[i]:
            self._do_emergency_stop(i)

    def estop_watchdog(self, i: int) -> None:
        """Keep-alive; the first one arms a 1 s dead-man switch that stays armed until reboot."""
        if self.mode[i] == _LOCKED or self._estop[i]:
            return
        if not self._wd_armed[i]:
            self._wd_armed[i] = True
            self._next_event = -math.inf
        self._wd_last[i] = self.t

    def reboot(self, i: int) -> None:
        """Power cycle: LANDED at the current xy on the ground, every latch and timer cleared."""
        self.pos[i, 2] = self.ground_z
        self._estop[i] = False
        self._doomed[i] = False
        self._crtp[i] = False
        self._relax_t[i] = math.inf
        self._wd_armed[i] = False
        self._wd_last[i] = -math.inf
        self.crashed[i] = False
        self.last_setpoint_t[i] = -math.inf
        self._set_mode(i, _LANDED)
