"""What a virtual drone knows about itself: its Kalman filter's variances, its Loco deck's running mode and
its power manager's state (firmware estimator_kalman.c / kalman_core.c, locodeck.c, pm_stm32f4.c).

Why a room of its own: these are the onboard state machines behind the log variables a ground station
judges before and during a flight (estimator convergence, the positioning mode, a low battery), each with
its own clock; `logblocks` samples them, `firmware` resets them, the server ticks them. Nothing here reads
a clock: every method takes the time.

Modelled (numbers from the firmware where it has them, docs/vcf.md):
* variances: a reset sets the position variances to 1e4, 1e4, 1 (stdDevInitialPosition_xy 100, _z 1) and
  the velocity variances to 1e-4 (stdDevInitialVelocity 0.01); the filter bounds every entry at 100
  (MAX_COVARIANCE) from its first step. With positioning they converge exponentially to an assumed TDoA3
  steady state; without it they grow (process noise) up to the bound. Estimates themselves do not drift.
* loco.mode: the parameter is the requested mode (0 auto); in auto the deck tries TDoA2, then the next
  mode every second (LPS_AUTO_MODE_SWITCH_PERIOD), until ranging works, and locks to it; the log variable
  is the running mode. The anchors run TDoA3, so ranging works only in TDoA3 (and only where the drone
  sees anchors: `lps_on`).
* pm.state: low power (3) after 5 s below pm.lowVoltage; in low power, 5 s below pm.criticalLowVoltage
  shuts the drone down (DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC); the power manager runs at 10 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

ANCHOR_MODE = 3  # the virtual anchors run TDoA3
LPS_MODES = (1, 2, 3)  # TWR, TDoA2, TDoA3 (lpsMode_t)
LPS_AUTO_SWITCH_S = 1.0  # LPS_AUTO_MODE_SWITCH_PERIOD
VAR_POS_INIT = (1e4, 1e4, 1.0)  # stdDevInitialPosition_xy**2, _z**2 (kalman_core_params_defaults.h)
VAR_VEL_INIT = 1e-4  # stdDevInitialVelocity**2
MAX_COVARIANCE = 100.0  # kalman_core.c bounds P after every step
FIRST_STEP_S = 0.002  # the filter's first step after a reset (when the bound first applies)
VAR_POS_CONVERGED = (2e-3, 2e-3, 1e-3)  # assumed steady state with TDoA3 (m²): not from the firmware
VAR_VEL_CONVERGED = 5e-4  # assumed (m²/s²)
VAR_TAU_S = 0.13  # position variance within 0.001 of converged ~1.5 s after a reset (assumed)
VAR_VEL_TAU_S = 0.5
VAR_GROWTH = 0.05  # m²/s per axis without positioning (assumed: the velocity's uncertainty integrated)
VAR_VEL_GROWTH = 2.5e-4  # m²/s² per s: procNoiseAcc_xy 0.5 added every 1 ms step, (0.5·0.001)² × 1000
PM_PERIOD_S = 0.1  # pmTask: vTaskDelay(100)
PM_LOW_AFTER_S = 5.0  # PM_BAT_LOW_TIMEOUT
PM_CRITICAL_AFTER_S = 5.0  # PM_BAT_CRITICAL_LOW_TIMEOUT
PM_BATTERY, PM_LOW_POWER = 0, 3  # PMStates


@dataclass
class Estimator:
    """The Kalman variances as closed-form segments: one per reset or positioning change."""

    t0: float = 0.0
    pos0: tuple[float, float, float] = VAR_POS_INIT
    vel0: float = VAR_VEL_INIT
    fixed: bool = False  # positioning measurements reach the filter in this segment
    reset_here: bool = True  # the segment starts at a reset (the unbounded initial values show for one step)

    def reset(self, now: float) -> None:
        """kalman.resetEstimation: estimatorKalmanInit()."""
        self.t0, self.pos0, self.vel0, self.reset_here = now, VAR_POS_INIT, VAR_VEL_INIT, True

    def update(self, now: float, fixed: bool) -> None:
        if fixed != self.fixed:
            *pos, vel, _, _ = self.values(now)
            self.t0, self.pos0, self.vel0, self.fixed, self.reset_here = now, tuple(pos), vel, fixed, False

    def values(self, now: float) -> tuple[float, float, float, float, float, float]:
        """(varX, varY, varZ, varPX, varPY, varPZ) at `now`."""
        dt = max(0.0, now - self.t0)
        if self.reset_here and dt < FIRST_STEP_S:
            return (*self.pos0, self.vel0, self.vel0, self.vel0)  # type: ignore[return-value]
        p0 = [min(v, MAX_COVARIANCE) for v in self.pos0]
        if self.fixed:
            k, kv = math.exp(-dt / VAR_TAU_S), math.exp(-dt / VAR_VEL_TAU_S)
            pos = [c + (v - c) * k for v, c in zip(p0, VAR_POS_CONVERGED, strict=True)]
            vel = VAR_VEL_CONVERGED + (self.vel0 - VAR_VEL_CONVERGED) * kv
        else:
            pos = [min(MAX_COVARIANCE, v + VAR_GROWTH * dt) for v in p0]
            vel = min(MAX_COVARIANCE, self.vel0 + VAR_VEL_GROWTH * dt)
        return pos[0], pos[1], pos[2], vel, vel, vel


@dataclass
class LocoDeck:
    """locodeck.c handleModeSwitch: the requested mode (param) and the running one (log)."""

    running: int = 0  # lpsMode_auto until the deck task starts
    searching: bool = True
    next_switch: float = -math.inf  # -inf: the search initialises at the next tick

    def tick(self, now: float, requested: int, lps_on: bool) -> None:
        if requested != 0:
            self.searching, self.next_switch = True, -math.inf  # resetAutoSearchMode
            if requested in LPS_MODES:
                self.running = requested
            return
        if not self.searching:
            return
        if self.next_switch == -math.inf:  # modeAutoSearchDoInitialize: try TDoA2 first
            self.running, self.next_switch = 2, now + LPS_AUTO_SWITCH_S
        elif now > self.next_switch:
            if self.ranging_ok(lps_on):
                self.searching = False  # found: lock to it
            else:
                self.running = self.running % len(LPS_MODES) + 1  # 2 -> 3 -> 1 -> 2 ...
                self.next_switch = now + LPS_AUTO_SWITCH_S

    def ranging_ok(self, lps_on: bool) -> bool:
        return lps_on and self.running == ANCHOR_MODE


@dataclass
class PowerManager:
    """pm_stm32f4.c pmTask: low power after 5 s below the low voltage, shutdown after 5 s critically low."""

    low_ts: float = 0.0  # last time above pm.lowVoltage
    crit_ts: float = 0.0  # last time above pm.criticalLowVoltage
    state: int = PM_BATTERY
    off: bool = False  # shut down (pmSystemShutdown): needs a power cycle

    def tick(self, now: float, vbat: float, low_v: float, crit_v: float) -> bool:
        """One pm task step; True when this step shuts the drone down."""
        if self.off:
            return False
        if vbat > low_v:
            self.low_ts = now
        if vbat > crit_v:
            self.crit_ts = now
        self.state = PM_LOW_POWER if now - self.low_ts > PM_LOW_AFTER_S else PM_BATTERY
        if self.state == PM_LOW_POWER and now - self.crit_ts > PM_CRITICAL_AFTER_S:
            self.off = True
            return True
        return False


@dataclass
class Onboard:
    """One drone's onboard state machines, and when they last ran."""

    estimator: Estimator = field(default_factory=Estimator)
    loco: LocoDeck = field(default_factory=LocoDeck)
    pm: PowerManager = field(default_factory=PowerManager)
    lps_on: bool = True  # the drone sees the anchors (a control request can take them away)
    next_tick: float = -math.inf

    @staticmethod
    def booted(now: float) -> Onboard:
        """State right after power-on at `now`: the filter just reset, the deck not searching yet."""
        ob = Onboard()
        ob.estimator.reset(now)
        ob.pm.low_ts = ob.pm.crit_ts = now
        return ob

    def tick(self, now: float, requested_mode: int, vbat: float, low_v: float, crit_v: float) -> bool:
        """Run the deck, the filter's positioning flag and the power manager; True when it shuts down."""
        if now < self.next_tick:
            return False
        self.next_tick = now + PM_PERIOD_S
        self.loco.tick(now, requested_mode, self.lps_on)
        self.estimator.update(now, self.loco.ranging_ok(self.lps_on))
        return self.pm.tick(now, vbat, low_v, crit_v)
