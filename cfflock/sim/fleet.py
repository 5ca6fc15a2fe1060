"""Simulated Crazyflie fleet: the firmware's commander/supervisor rules on top of the planner and the physics.

Pure state + explicit rng + explicit time: nothing here reads a clock, sleeps or starts a thread. Time
advances only through ``advance_to(t)``; commands act at the current ``t`` and take effect from the next
integration substep (zero-order hold). Substeps lie on the fixed global grid k·dt, so results do not
depend on how ``advance_to`` calls are chunked. The bodies, the dynamics rows per mode and the battery are
`cfflock.sim.physics`, the high-level planner `cfflock.sim.planner`; timers (watchdogs, relax grace, HL
trajectory ends, disarming) are checked only when the earliest pending deadline has passed.

Firmware rules modelled (crazyflie-firmware 2026.08, table in docs/vcf.md): CRTP set-points beat the HL
planner and their priority lasts until notify-setpoint-stop (commander.c; no timeout since d9fc6f99);
notify-setpoint-stop hands over to HL or drops the drone; the commander watchdog (0.5 s level-out, 2 s free
fall then lock); stop set-point; latched emergency stop, shown as locked one supervisor tick (25 Hz) after
the free fall starts; the emergency-stop watchdog; arming (a platform setting: CF2.1 brushed auto-arms, the
CF2.1 Brushless and the Bolt need an arming request, disarm 30 s after arming without flying and 3 s after
landing); crash on hard ground contact.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from cfflock.sim.llc import LLC_MODELS, LLCModel
from cfflock.sim.noise import LpsNoise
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
)
from cfflock.sim.planner import EBUSY, LANDED_Z, PLAN_OK, PLAN_REFUSED, HLPlanner  # noqa: F401 - re-exported
from cfflock.sim.supervisor import (  # noqa: F401 - re-exported
    _EPS,
    ESTOP_WDT_S,
    FLYING_HYSTERESIS_S,
    LANDING_TIMEOUT_S,
    PREFLIGHT_TIMEOUT_S,
    SUP_TICK_S,
    Supervisor,
    _lock_time,
    _sup_tick_at,
)

if TYPE_CHECKING:
    from cfflock.mission import Mission

WDT_LEVEL_OUT_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_SHUTDOWN_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN
RELAX_GRACE_S = 0.02  # after notify-setpoint-stop, the HL command must follow within ~one tick
CRASH_SPEED = 0.5  # m/s vertical impact speed above which a fall is a crash


class SimFleet(Supervisor, HLPlanner):
    """n simulated Crazyflies; see the module docstring and docs/mock.md.

    ``arming_required``: the platform needs `arm(i, True)` before its motors may run (CF2.1 Brushless, Bolt:
    CONFIG_MOTORS_REQUIRE_ARMING); False is a brushed CF2.1, which arms itself.
    """

    def __init__(
        self,
        starts: np.ndarray,
        llc: LLCModel | str,
        rng: np.random.Generator,
        dt: float = 0.005,
        battery: BatteryModel | None = None,
        ground_z: float = 0.0,
        arming_required: bool = False,
    ) -> None:
        super().__init__(starts, llc, rng, dt, battery, ground_z)
        n = self.n
        self.arming_required = bool(arming_required)
        self.crashes = np.zeros(n, dtype=np.int64)  # crash count (kept across reboots)
        self.crashed = np.zeros(n, dtype=bool)  # supervisor "crashed" bit, cleared by reboot
        self.last_setpoint_t = np.full(n, -math.inf)
        self._doomed = np.zeros(n, dtype=bool)  # free fall that ends LOCKED (watchdog, e-stop)
        self._lock_t = np.full(n, math.inf)  # when the supervisor shows a doomed drone locked
        self._estop = np.zeros(n, dtype=bool)  # latched emergency stop
        self._wd_armed = np.zeros(n, dtype=bool)
        self._wd_last = np.full(n, -math.inf)
        self._armed = np.full(n, not self.arming_required)
        self._disarm_t = np.full(n, math.inf)  # preflight / landing timeout of an arming-required platform
        # supervisor state Flying lasts FLYING_HYSTERESIS_S after the motors stop (a landed drone still "flies"),
        # then Landed for LANDING_TIMEOUT_S, then Reset: `_fly_until` is the end of that hysteresis
        self._fly_until = np.full(n, -math.inf)
        self._lock_at = np.full(n, math.inf)  # an e-stop requested in the Landed state locks at its Reset
        self._set_mode(np.arange(n), _LANDED)

    def require_arming(self) -> None:
        """Make this a platform that needs an arming request (set up before the first command)."""
        self.arming_required = True
        self._armed[:] = False
        self._next_event = -math.inf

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
            elif self._landing_poll:
                self._touchdowns(tk)
            if self._hl_idx.size and not self._landing_poll:  # HL plans move references every substep: compiled
                self._substeps_hl(k_end, self._next_event, np.ascontiguousarray(self._hl_idx, np.int64), self._hl_t0,
                                  self._hl_T, self._hl_p0, self._hl_dp, self._hl_carry, self._hl_c)
            else:  # a touchdown is polled every substep (and a plan's reference moved) in Python
                stop = self._k + 1 if self._hl_idx.size else k_end
                if self._hl_idx.size:
                    self._update_hl_ref(tk, self._hl_idx)
                self._substeps(stop, min(self._next_event, tk + 0.5 * self.dt) if self._landing_poll
                               else self._next_event)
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
        # estop watchdog first: it latches and overrides everything. The supervisor checks it at its 25 Hz tick;
        # in the Landed state it is not acted on until the landing timeout's Reset (then it locks)
        landed_state = self.in_landed_state(tk)
        expired = self._wd_armed & ~self._estop & (tk + _EPS >= _sup_tick_at(self._wd_last + ESTOP_WDT_S))
        for i in np.flatnonzero(expired & ~landed_state):
            self._do_emergency_stop(int(i), tk)
        for i in np.flatnonzero((tk + _EPS >= self._lock_at) & ~landed_state):
            self._lock_at[i] = math.inf
            self._set_mode(int(i), _LOCKED)
        stream_like = self._stream_like()
        for i in np.flatnonzero(stream_like & ~self._crtp & (tk - self._relax_t >= RELAX_GRACE_S)):
            # relaxed priority, no HL command followed: the stopped planner outputs motors-off
            self._motors_off(int(i))
        stream_like = self._stream_like()
        for i in np.flatnonzero(stream_like & self._crtp & (tk + _EPS >= _sup_tick_at(self.last_setpoint_t
                                                                                        + WDT_SHUTDOWN_S))):
            self._doomed[i] = True
            self._lock_t[i] = _lock_time(tk)
            self._motors_off(int(i), force_fall=True)
        for i in np.flatnonzero((self.mode == _STREAM) & self._crtp & (age > WDT_LEVEL_OUT_S)):
            self._set_mode(int(i), _LEVEL_OUT)
        # HL trajectory ends (a hidden plan ends too, but its set-points never reach the drone)
        ended = self._hl_running & (tk >= self._hl_t0 + self._hl_T)
        if ended.any():
            idx = np.flatnonzero(ended)
            self._update_hl_ref(tk, idx[self.mode[idx] == _HL])
            self._hl_running[idx] = False
            self._hl_idx = np.flatnonzero(self._hl_running & (self.mode == _HL))
        landing, touched = self._touchdowns(tk)
        if self.arming_required:  # supervisor.c preflight and landing timeouts disarm the platform
            for i in np.flatnonzero(self._armed & (self.mode == _LANDED) & (tk >= self._disarm_t)):
                self._armed[i] = False
        # next deadline (a lower bound is enough: an early check just finds nothing to do)
        m = self.mode
        flying_stream = self._stream_like()
        inf = math.inf
        cands = [
            np.where((m == _STREAM) & self._crtp, self.last_setpoint_t + WDT_LEVEL_OUT_S, inf),
            np.where(flying_stream & self._crtp, _sup_tick_at(self.last_setpoint_t + WDT_SHUTDOWN_S) - _EPS, inf),
            np.where(flying_stream & ~self._crtp, self._relax_t + RELAX_GRACE_S, inf),
            # an expired watchdog of a drone in the Landed state is looked at again at its Reset
            np.where(self._wd_armed & ~self._estop & ~(expired & landed_state),
                     _sup_tick_at(self._wd_last + ESTOP_WDT_S) - _EPS, inf),
            np.where(self._wd_armed & ~self._estop & expired & landed_state,
                     self._fly_until + LANDING_TIMEOUT_S - _EPS, inf),
            np.where(landed_state & np.isfinite(self._lock_at), self._fly_until + LANDING_TIMEOUT_S - _EPS,
                     self._lock_at - _EPS),
            np.where(self._hl_running, self._hl_t0 + self._hl_T, inf),
        ]
        if self.arming_required:
            cands.append(np.where(self._armed & (m == _LANDED), self._disarm_t, inf))
        nxt = min(float(c.min()) for c in cands)
        self._next_event = nxt if nxt > tk else tk + 0.5 * self.dt

    # ------------------------------------------------------------------ mode bookkeeping
    def _stream_like(self) -> np.ndarray:
        return (self.mode == _STREAM) | (self.mode == _LEVEL_OUT)

    def _set_mode(self, idx, mode: int) -> None:
        """Set the mode of drones ``idx``: their dynamics rows, and the planner state a mode change ends."""
        t_now = self._k * self.dt
        was = self.mode[idx]
        if mode not in _MOTORS_ON:  # the motors stop: "flying" for the hysteresis, unless the supervisor cut them
            self._fly_until[idx] = np.where(np.isin(was, _MOTORS_ON) & ~self._doomed[idx],
                                            t_now + FLYING_HYSTERESIS_S, self._fly_until[idx])
        if self.arming_required:
            if mode == _LANDED:  # disarmed at the Reset that ends the Landed state
                self._disarm_t[idx] = np.where(was != _LANDED, np.maximum(self._fly_until[idx], t_now)
                                               + LANDING_TIMEOUT_S, self._disarm_t[idx])
            elif mode in _MOTORS_ON:
                self._disarm_t[idx] = math.inf
        self._set_rows(idx, mode)
        if mode in (_LANDED, _LOCKED):
            self._hl_running[idx] = False
            self._doomed[idx] = False
            self._lock_t[idx] = math.inf
            if mode == _LOCKED and self._any_hidden:
                self._forget_hidden(idx)
        if mode != _HL and not self._any_hidden:
            self._hl_running[idx] = False
        elif mode != _HL:
            self._hl_running[idx] &= self._hl_hidden[idx]  # a hidden plan is not ended by the drone's mode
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

    def _accepts(self, i: int) -> bool:
        """False while locked or in a latched free fall."""
        return self.mode[i] != _LOCKED and not self._doomed[i]

    def _can_fly(self, i: int) -> bool:
        """supervisorCanFly(): not locked or falling, and armed (the planner is blocked otherwise)."""
        return self._accepts(i) and bool(self._armed[i])

    # ------------------------------------------------------------------ low-level commander
    def position_setpoint(self, i: int, xyz, yaw_deg: float = 0.0) -> None:
        """Streamed set-point: takes CRTP priority (stops the HL planner); yaw is ignored."""
        if not self._can_fly(i):
            return
        if self._any_hidden and self._hl_hidden[i]:
            self._forget_hidden(i)
        self._ref[i] = xyz
        self.last_setpoint_t[i] = self.t
        if self.mode[i] != _STREAM or not self._crtp[i]:
            self._crtp[i] = True
            self._relax_t[i] = math.inf
            self._set_mode(i, _STREAM)

    def position_setpoints(self, idx, xyz) -> None:
        """``position_setpoint(i, xyz[k])`` for every ``i = idx[k]`` (distinct drones) in one call."""
        self.position_setpoints_at(idx, xyz, None)

    def position_setpoints_at(self, idx, xyz, t: np.ndarray | None) -> None:
        """`position_setpoints`, each set-point received at its own time `t[k]` within the current substep
        (None: now), as the mock's batched commands deliver them (cfflock.sim.batches)."""
        idx = np.asarray(idx, dtype=np.intp).reshape(-1)
        xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
        acc = (self.mode[idx] != _LOCKED) & ~self._doomed[idx] & self._armed[idx]
        j = idx[acc]
        if j.size == 0:
            return
        if self._any_hidden:
            hidden = j[self._hl_hidden[j]]
            if t is None or hidden.size:  # as `position_setpoint` one by one: only a hidden plan is forgotten
                self._forget_hidden(hidden)
        self._ref[j] = xyz[acc]
        self.last_setpoint_t[j] = self.t if t is None else np.asarray(t, float)[acc]
        sw = j[(self.mode[j] != _STREAM) | ~self._crtp[j]]
        if sw.size:
            self._crtp[sw] = True
            self._relax_t[sw] = math.inf
            self._set_mode(sw, _STREAM)

    def notify_setpoint_stop(self, i: int) -> None:
        """Relax priority (commanderRelaxPriority): a plan the priority held is flown now; otherwise the next
        HL command takes over, and without one within 20 ms the stopped planner drops the drone."""
        if not self._accepts(i) or not self._crtp[i]:
            return
        self._crtp[i] = False
        if self._hl_hidden[i]:
            self._fly_plan(i)
        elif self.mode[i] in (_STREAM, _LEVEL_OUT):
            self._relax_t[i] = self.t
            self._next_event = -math.inf

    def stop_setpoint(self, i: int) -> None:
        """Stop set-point (also cflib close_link's zero thrust): motors off now (falls if airborne); it holds
        the streaming priority, which lasts; not latched."""
        if not self._accepts(i):
            return
        if self._hl_hidden[i]:
            self._forget_hidden(i)
        self._crtp[i] = True
        self.last_setpoint_t[i] = self.t
        self._motors_off(i)


def build_fleet(mission: Mission, rng: np.random.Generator, llc: LLCModel | None = None) -> SimFleet:
    """The simulated drones of a mission, on the ground at their spawn points.

    `llc` replaces the mission's `sim.llc` table entry (the bench's "what if the LLC overshot more"); the
    mission's `sim.accel_noise` still applies on top. The sensor gets its own generator (spawned from
    `rng`), so the noise mode never changes the LLC's process-noise draws and paper-vs-lps comparisons stay
    paired per seed."""
    sim = mission.spec.sim
    llc = LLC_MODELS[sim.llc] if llc is None else llc
    if sim.accel_noise is not None:
        from dataclasses import replace

        llc = replace(llc, accel_noise=sim.accel_noise)
    starts = np.array([d.spawn for d in mission.drones], float)
    fleet = SimFleet(starts, llc, rng, dt=sim.dt)
    noise = sim.noise
    if noise.mode == "lps" and noise.sigma > 0:
        fleet.sensor = LpsNoise(
            mission.n, sigma=noise.sigma, sigma_z=noise.sigma * 1.2, tau=noise.tau,
            outlier_rate=noise.outlier_rate, bias=noise.bias, rng=rng.spawn(1)[0],
        )
    return fleet
