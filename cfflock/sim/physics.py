"""The simulated drones' bodies: state, the mock LLC's dynamics rows per mode, the battery, integration.

Why apart from the firmware rules (`cfflock.sim.fleet.SimFleet`): this is the physics, which knows a drone's
mode only as "which dynamics row it integrates with"; deciding the mode (watchdogs, the HL planner, the
supervisor) is the firmware's. Pure state + explicit rng + explicit time, as the fleet.

The substep is vectorised: each drone's mode is folded into per-row coefficient arrays (stiffness,
damping, bias acceleration, limits, noise), rebuilt only when a mode changes, so every mode integrates
with the same few array operations (`cfflock.sim.kernels.integrate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from cfflock.sim.kernels import integrate, integrate_hl
from cfflock.sim.llc import LLC_MODELS, LLCModel
from cfflock.sim.noise import LpsNoise

G = 9.81
LEVEL_OUT_DRAG = 0.1  # 1/s: xy velocity decay with roll/pitch held at 0 (the drone drifts)
AIRBORNE_Z = 0.02  # m above ground: "airborne"
NOISE_CHUNK = 256  # substeps of process noise drawn at once


class DroneMode(IntEnum):
    """What drives the motors of one simulated drone."""

    LANDED = 0  # motors off, on the ground
    HL = 1  # high-level planner trajectory
    STREAM = 2  # streamed position set-points (CRTP priority)
    LEVEL_OUT = 3  # commander watchdog: set-point older than 0.5 s, xy uncontrolled, z held
    FALLING = 4  # motors off in the air
    LOCKED = 5  # supervisor locked: motors off, ignores everything until reboot


# plain ints: comparing numpy scalars with IntEnum members costs microseconds
_LANDED = int(DroneMode.LANDED)
_HL = int(DroneMode.HL)
_STREAM = int(DroneMode.STREAM)
_LEVEL_OUT = int(DroneMode.LEVEL_OUT)
_FALLING = int(DroneMode.FALLING)
_LOCKED = int(DroneMode.LOCKED)
_MOTORS_ON = (_HL, _STREAM, _LEVEL_OUT)


@dataclass(frozen=True)
class BatteryModel:
    """Linear open-circuit discharge plus a load sag while the motors run.

    Charge q ∈ [0, 1] falls by 1/capacity_s per second with motors on and ``idle_ratio`` of that with
    motors off; vbat = v_empty + (v_full − v_empty)·q − sag_flying·[motors on] − offset.
    """

    v_full: float = 4.15
    v_empty: float = 3.0
    capacity_s: float = 420.0  # seconds of flight from full to empty
    sag_flying: float = 0.25  # V under hover load
    idle_ratio: float = 0.02  # drain with motors off, relative to flying
    initial_charge: float = 1.0

    def voltage(self, charge: np.ndarray, motors_on: np.ndarray, offset: np.ndarray) -> np.ndarray:
        q = np.minimum(np.maximum(charge, 0.0), 1.0)  # = clip(charge, 0, 1), without clip's wrapper cost
        return self.v_empty + (self.v_full - self.v_empty) * q - self.sag_flying * motors_on - offset


class FleetPhysics:
    """n drone bodies on the fixed grid k·dt; `SimFleet` adds the firmware rules."""

    def __init__(
        self,
        starts: np.ndarray,
        llc: LLCModel | str,
        rng: np.random.Generator,
        dt: float = 0.005,
        battery: BatteryModel | None = None,
        ground_z: float = 0.0,
    ) -> None:
        starts = np.array(starts, dtype=float)
        if starts.ndim != 2 or starts.shape[1] != 3:
            raise ValueError(f"starts must be (n, 3), got {starts.shape}")
        self.llc = LLC_MODELS[llc] if isinstance(llc, str) else llc
        self.rng = rng
        self.dt = float(dt)
        self.ground_z = float(ground_z)
        self.battery = battery if battery is not None else BatteryModel()
        self.sensor: LpsNoise | None = None
        n = self.n = starts.shape[0]

        self.t = 0.0
        self._k = 0  # index of the grid point k·dt the state corresponds to
        self.pos = starts.copy()
        self.pos[:, 2] = np.maximum(self.pos[:, 2], self.ground_z)
        self.vel = np.zeros((n, 3))
        self.mode = np.zeros(n, dtype=np.int64)  # DroneMode values
        self.charge = np.full(n, self.battery.initial_charge)
        self.battery_offset = np.zeros(n)  # extra sag (V), for fault injection
        self._ref = self.pos.copy()

        # per-row dynamics coefficients, already multiplied by dt (see _set_rows)
        self._kp_dt = np.zeros((n, 3))
        self._kd_dt = np.zeros((n, 3))
        self._amax_dt = np.zeros((n, 3))
        self._namax_dt = np.zeros((n, 3))  # -_amax_dt
        self._bias_dt = np.zeros((n, 3))
        self._bias_on = False  # some row has a bias (a free fall)
        self._vmax = np.zeros((n, 3))
        self._nvmax = np.zeros((n, 3))  # -_vmax
        self._on = np.zeros(n, dtype=bool)  # motors on (mode in _MOTORS_ON)
        self._nstd_dt = np.zeros((n, 3))
        self._drain_dt = np.zeros(n)
        self._noise_on = self.llc.accel_noise > 0.0
        # process noise drawn NOISE_CHUNK substeps ahead; the stream is the same as one draw per substep
        self._nbuf = np.empty((NOISE_CHUNK if self._noise_on else 0, n, 3))
        self._nrow = len(self._nbuf)

    # ------------------------------------------------------------------ state views
    def airborne(self) -> np.ndarray:
        """(n,) bool: more than 2 cm above the ground."""
        return self.pos[:, 2] > self.ground_z + AIRBORNE_Z

    def motors_on(self) -> np.ndarray:
        return self._on.copy()

    def reference(self) -> np.ndarray:
        """(n,3) current LLC reference (set-point or planner output)."""
        return self._ref.copy()

    def estimates(self) -> np.ndarray:
        """(n,3) onboard estimates: truth + the sensor error at the current time."""
        if self.sensor is None:
            return self.pos.copy()
        return self.pos + self.sensor.sample(self.t)

    def estimate(self, i: int) -> np.ndarray:
        return self.estimates()[i]

    def yaw_deg(self, i: int) -> float:
        """Yaw is not simulated; the drones always face +x."""
        return 0.0

    def vbat(self, i: int) -> float:
        return float(
            self.battery.voltage(self.charge[i], bool(self._on[i]), self.battery_offset[i])
        )

    def vbats(self) -> np.ndarray:
        return self.battery.voltage(self.charge, self._on, self.battery_offset)

    # ------------------------------------------------------------------ integration
    def _substeps(self, k_stop: int, next_event: float) -> None:
        """Integrate towards grid point k_stop; the kernel stops early at `next_event` or a ground contact."""
        if self._noise_on and self._nrow >= len(self._nbuf):
            self.rng.standard_normal(out=self._nbuf)  # the same stream as one (n,3) draw per substep
            self._nrow = 0
        k0 = self._k
        self._k = integrate(
            k0, k_stop, self.dt, next_event, self.pos, self.vel,
            self._ref, self._kp_dt, self._kd_dt, self._amax_dt, self._namax_dt, self._bias_on, self._bias_dt,
            self._nstd_dt, self._vmax, self._nvmax, self._nbuf, self._nrow, self.charge, self._drain_dt,
            self.ground_z)
        if self._noise_on:
            self._nrow += self._k - k0

    def _substeps_hl(self, k_stop: int, next_event: float, hl_idx: np.ndarray, t0: np.ndarray, T: np.ndarray,
                     p0: np.ndarray, dp: np.ndarray, carry: np.ndarray, coef: np.ndarray) -> None:
        """`_substeps` while HL plans move drones `hl_idx`' references (`kernels.integrate_hl`): one call for
        many substeps instead of one call and one reference update per substep."""
        if self._noise_on and self._nrow >= len(self._nbuf):
            self.rng.standard_normal(out=self._nbuf)
            self._nrow = 0
        k0 = self._k
        self._k = integrate_hl(
            k0, k_stop, self.dt, next_event, self.pos, self.vel,
            self._ref, self._kp_dt, self._kd_dt, self._amax_dt, self._namax_dt, self._bias_on, self._bias_dt,
            self._nstd_dt, self._vmax, self._nvmax, self._nbuf, self._nrow, self.charge, self._drain_dt,
            self.ground_z, hl_idx, t0, T, p0, dp, carry, coef)
        if self._noise_on:
            self._nrow += self._k - k0

    def _set_rows(self, idx, mode: int) -> None:
        """Set the mode of drones ``idx`` and their dynamics rows (the rules' state is SimFleet._set_mode's)."""
        dt, llc = self.dt, self.llc
        self.mode[idx] = mode
        if mode in (_HL, _STREAM, _LEVEL_OUT):
            kp, kd = llc.kp, llc.kd
            if mode == _LEVEL_OUT:
                kp[:2] = 0.0
                kd[:2] = LEVEL_OUT_DRAG
            self._kp_dt[idx] = kp * dt
            self._kd_dt[idx] = kd * dt
            self._amax_dt[idx] = llc.amax * dt
            self._bias_dt[idx] = 0.0
            self._vmax[idx] = llc.vmax
            self._nstd_dt[idx] = llc.noise_std(dt) * dt if llc.accel_noise > 0 else 0.0
            self._drain_dt[idx] = dt / self.battery.capacity_s
        else:
            self._kp_dt[idx] = 0.0
            self._kd_dt[idx] = 0.0
            self._nstd_dt[idx] = 0.0
            self._drain_dt[idx] = self.battery.idle_ratio * dt / self.battery.capacity_s
            if mode == _FALLING:
                self._amax_dt[idx] = math.inf
                self._bias_dt[idx] = np.array([0.0, 0.0, -G * dt])
                self._vmax[idx] = math.inf
            else:  # LANDED, LOCKED: at rest
                self._amax_dt[idx] = 0.0
                self._bias_dt[idx] = 0.0
                self._vmax[idx] = 0.0
                self.vel[idx] = 0.0
                self._ref[idx] = self.pos[idx]
        self._on[idx] = mode in _MOTORS_ON
        np.negative(self._amax_dt, out=self._namax_dt)
        np.negative(self._vmax, out=self._nvmax)
        self._bias_on = bool(self._bias_dt.any())
