"""The safety layer between the controller and the radio.

It holds the little state the rules need (debounce timers, last accepted estimates, keep-alive schedule)
but does no I/O and reads no clock: the loop hands it the time and the flock's state each tick, and
executes the `Action`s it returns (land through the HL commander, emergency stop) itself.

Decisions (docs/safety.md): a single implausible estimate is rejected, not acted on (LPS outliers are
real); a drone is landed only when its estimates stay invalid for `INVALID_HOLD_S`. A drone that leaves
the flock (landing, lost) becomes a vertical cylinder of `lost_drone_radius` at its last known position,
so the flock's separation and obstacle terms reform the flock around the gap.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cfflock.radio.base import SUP_CAN_FLY, SUP_LOCKED, LinkState
from cfflock.safety import rules
from cfflock.vocab import AIRBORNE_STATES, CONTROLLED_STATES, GROUND, LANDED, LANDING, LOST, DroneState

if TYPE_CHECKING:
    from cfflock.mission import Mission

INVALID_HOLD_S = 0.3  # estimates rejected for this long → the drone is landed
JUMP_MARGIN_M = 0.35  # noise allowance on top of max_speed·dt before an estimate counts as a jump
FENCE_HOLD_S = 0.15  # outside the fence for this long (a few estimates) → land; one outlier is not a breach
# below the floor (the ground) and nowhere else outside for this long → land. Longer than FENCE_HOLD_S because
# LPS z noise near the ground is correlated over ~0.3 s (2 of 20 hover9 seeds read 0.3 m under the floor for
# 0.15 s at take-off) and the ground itself stops a drone there; a drifting estimator still trips it
FLOOR_HOLD_S = 1.0
PAUSES_KEPT_S = 30.0  # the loop's pauses are remembered this long (a drone silent for longer is long lost)


_REJECTED_BECAUSE = {
    rules.BAD_VARIANCE: "estimator variance above limit",
    rules.NON_FINITE: "non-finite estimate",
    rules.JUMP: "estimate jumped further than the drone can fly",
}


def _each(mask: np.ndarray) -> list[int] | np.ndarray:
    """Indices of a mask; most ticks nothing fires, and `any` is cheaper than an empty flatnonzero."""
    return np.flatnonzero(mask) if mask.any() else []


@dataclass(frozen=True)
class Action:
    kind: str  # land | estop | lost
    drone: int | None  # None: every drone
    reason: str
    cause: str  # geofence | link | estimate | battery | overrun | exception | abort


@dataclass
class Snapshot:
    t: float  # mission time
    est: np.ndarray
    est_t: np.ndarray  # receive time on the loop's clock (mission time + t_start)
    vbat: np.ndarray
    sup: np.ndarray
    states: list[DroneState]
    links: list[LinkState]


class SafetyLayer:
    def __init__(self, mission: Mission) -> None:
        self.m = mission
        self.cfg = mission.spec.safety
        self.fence = mission.spec.geofence
        n = mission.n
        self.n = n
        self.speed = np.zeros(n)
        self._invalid_since = np.full(n, np.inf)
        self._low_since = np.full(n, np.inf)
        self._crit_since = np.full(n, np.inf)
        self._out_since = np.full(n, np.inf)
        self._held = np.zeros(n, bool)
        self._short = np.zeros(n, bool)
        self._clamp = np.zeros(n, bool)
        self._filtering = False  # some filter acted on the last tick (its "started acting" flags are set)
        self.counts = {"held": 0, "shortened": 0, "clamped": 0}
        self._rejected = np.zeros(n, dtype=np.int64)
        self._heard_t = np.full(n, -np.inf)  # last packet of any kind: the link is judged on this
        self._last_raw = np.full((n, 3), np.nan)  # last position received, accepted or not
        self._frozen_since = np.full(n, np.inf)
        self._reason = [""] * n
        self._overrun_s = 0.0
        self._pauses: deque[tuple[float, float]] = deque(maxlen=256)  # the loop's own pauses (on_pause)
        self._next_keepalive = 0.0
        self._done: set[tuple[str, int | None, int]] = set()
        self._episode = np.zeros(n, dtype=np.int64)  # link losses so far, per drone
        self.t_offset = 0.0
        self.rejected_total = 0
        self._states_key: tuple[DroneState, ...] | None = None
        self._links_key: tuple[LinkState, ...] | None = None
        self._state_cache: tuple[np.ndarray, np.ndarray, np.ndarray] = ()  # type: ignore[assignment]
        self._link_cache: tuple[np.ndarray, np.ndarray] = ()  # type: ignore[assignment]

    # ----------------------------------------------------------------- inputs
    def on_estimates(self, idx: np.ndarray, pos: np.ndarray, t_recv: np.ndarray, var: np.ndarray | None,
                     prev: np.ndarray, prev_t: np.ndarray) -> np.ndarray:
        """Accept or reject new estimates; rejected ones leave the last accepted estimate in place.

        A live estimator in flight never repeats a position bit for bit: a repeat means a frozen estimate.
        Frozen estimates are still accepted (a drone resting on the ground in a noise-free simulation
        repeats too); check() lands a controlled drone whose estimate stays frozen for INVALID_HOLD_S."""
        code = rules.accept_estimates(
            idx, pos, t_recv, var, prev, prev_t, max_speed=self.cfg.max_speed, margin=JUMP_MARGIN_M,
            max_variance=self.cfg.max_variance, last_raw=self._last_raw, heard_t=self._heard_t,
            frozen_since=self._frozen_since, invalid_since=self._invalid_since, speed=self.speed)
        bad = code != rules.ACCEPTED
        if bad.any():
            for k in np.flatnonzero(bad):
                i = idx[k]
                self._rejected[i] += 1
                self.rejected_total += 1
                self._reason[i] = _REJECTED_BECAUSE[int(code[k])]
        return ~bad

    def on_missed_ticks(self, seconds: float) -> None:
        self._overrun_s = max(self._overrun_s, seconds)

    def on_pause(self, t0: float, t1: float) -> None:
        """The loop itself did not run from `t0` to `t1` (loop clock): a late tick, a stall. The drones' silence
        is judged without it (each pause counted up to link_timeout_s), so the ground station's own pause is
        never taken for lost links; a longer one is the loop-overrun rule's."""
        self._pauses.append((t0, t1))

    def _last_heard(self, est_t: np.ndarray, now: float) -> np.ndarray:
        """When each drone was last heard, for the link rule: never before the flight's first tick (preflight's
        packets are not a silence), and moved on by the loop's own pauses since then (`on_pause`)."""
        last = np.maximum(np.maximum(est_t, self._heard_t), self.t_offset)
        while self._pauses and self._pauses[0][1] < now - PAUSES_KEPT_S:
            self._pauses.popleft()
        if self._pauses:
            cap = self.cfg.link_timeout_s
            for a, b in self._pauses:
                last = last + np.clip(np.minimum(b, now) - np.maximum(a, last), 0.0, cap)
        return last

    # ----------------------------------------------------------------- per-tick decisions
    def _state_masks(self, states: list[DroneState]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(controlled, link watched, airborne, lost) masks; states change a few times per flight, so they are
        cached. A landing drone's link is watched too: a drone that goes silent while it lands is lost (a
        cylinder for the others, never a drone the landing queue or the end of the flight waits for)."""
        key = tuple(states)
        if key != self._states_key:
            self._states_key = key
            ctrl = np.array([st in CONTROLLED_STATES for st in key], bool)
            self._state_cache = (ctrl, ctrl | np.array([st == LANDING for st in key], bool),
                                 np.array([st in AIRBORNE_STATES for st in key], bool),
                                 np.array([st == LOST for st in key], bool))
        return self._state_cache

    def _link_masks(self, links: list[LinkState]) -> tuple[np.ndarray, np.ndarray]:
        key = tuple(links)
        if key != self._links_key:
            self._links_key = key
            self._link_cache = (np.array([ln in (LinkState.LOST, LinkState.FAILED, LinkState.CLOSED) for ln in key],
                                         bool), np.array([ln is LinkState.UP for ln in key], bool))
        return self._link_cache

    def check(self, s: Snapshot) -> list[Action]:
        out: list[Action] = []
        now = s.t + self.t_offset
        ctrl, watch, air, was_lost = self._state_masks(s.states)
        link_down, link_up = self._link_masks(s.links)

        def once(kind: str, drone: int | None, reason: str, cause: str, episode: int = 0) -> None:
            key = (cause, drone, episode)
            if key not in self._done:
                self._done.add(key)
                out.append(Action(kind, drone, reason, cause))

        if self._overrun_s > self.cfg.loop_overrun_s:  # reported even if the firmware already stopped them all
            once("land", None, f"control loop stalled for {self._overrun_s:.2f} s "
                 f"(limit {self.cfg.loop_overrun_s} s)", "overrun")
        self._overrun_s = 0.0

        # the link is judged on the last packet heard, so rejected estimates count as "estimate", not "link"
        tol = self.fence.outside_tolerance
        last = self._last_heard(s.est_t, now)
        anything, flags, age = rules.tick_decisions(
            now, s.est, last, last, s.vbat, ctrl, air, was_lost, link_down, link_up,
            self._invalid_since, self._frozen_since, (self._out_since, self._low_since, self._crit_since),
            link_timeout=self.cfg.link_timeout_s, invalid_hold=INVALID_HOLD_S, fence_lo=self.m.fence_min - tol,
            fence_hi=self.m.fence_max + tol, fence_hold=FENCE_HOLD_S, land_v=self.cfg.battery_land_v,
            crit_v=self.cfg.battery_critical_v, sustain=self.cfg.battery_sustain_s, watch=watch,
            floor_hold=FLOOR_HOLD_S)
        if not anything:  # the usual tick
            return out

        def has(bit: int) -> np.ndarray:
            return (flags & bit) != 0

        lost = has(rules.LOST)
        for i in _each(lost):
            link = s.links[i].value
            why = f"link {link}" if s.links[i] is not LinkState.UP else (
                f"no estimate for {age[i]:.2f} s (timeout {self.cfg.link_timeout_s} s)")
            once("lost", int(i), why, "link", int(self._episode[i]))

        # a lost drone that is heard again is landed through the HL commander (it held its last set-point);
        # it may be lost again later (a new episode)
        for i in _each(has(rules.BACK)):
            once("land", int(i), f"link back after a loss; landing (last packet {age[i]:.2f} s ago)", "link_back",
                 int(self._episode[i]))
            self._episode[i] += 1

        invalid = has(rules.INVALID)
        for i in _each(invalid & ~lost):
            once("land", int(i), f"{self._reason[i]} for {now - self._invalid_since[i]:.2f} s", "estimate")

        for i in _each(has(rules.FROZEN) & ~lost & ~invalid):
            once("land", int(i), f"estimate frozen (repeated bit for bit) for {now - self._frozen_since[i]:.2f} s",
                 "estimate")

        for i in _each(has(rules.OUTSIDE) & ctrl & ~lost):
            p = np.round(s.est[i], 2).tolist()
            if self.fence.on_breach == "land_all":
                once("land", None, f"drone {self.m.drones[i].id} at {p} outside the geofence", "geofence")
            else:
                once("land", int(i), f"estimate {p} outside the geofence by more than "
                     f"{self.fence.outside_tolerance} m", "geofence")

        vb = np.where(np.isfinite(s.vbat), s.vbat, np.inf)
        crit_air = has(rules.CRITICAL) & air
        if crit_air.any():
            i = int(np.flatnonzero(crit_air)[0])
            once("land", None, f"battery of {self.m.drones[i].id} critical ({vb[i]:.2f} V < "
                 f"{self.cfg.battery_critical_v} V)", "battery_critical")
        for i in _each(has(rules.LOW) & ctrl):
            once("land", int(i), f"battery {vb[i]:.2f} V below {self.cfg.battery_land_v} V for "
                 f"{self.cfg.battery_sustain_s} s", "battery")
        return out

    def filter(self, t: float, idx: np.ndarray, raw: np.ndarray, est: np.ndarray,
               last_safe: np.ndarray) -> tuple[np.ndarray, list[tuple[int, str, str]]]:
        """Whatever the controller produced, return finite set-points inside the fence."""
        sp, held, shortened = rules.sanitize(raw, est, last_safe, self.cfg.max_step)
        sp, clamped = rules.clamp_to_fence(sp, self.m.fence_min, self.m.fence_max, self.fence.margin)
        if not (self._filtering or held.any() or shortened.any() or clamped.any()):
            return sp, []  # the usual tick: no filter acts now, none acted on the last one
        self.counts["held"] += int(held.sum())
        self.counts["shortened"] += int(shortened.sum())
        self.counts["clamped"] += int(clamped.sum())
        events = []
        # report a filter only when it starts acting on a drone, not on every tick it keeps acting
        for mask, prev, kind, reason in (
            (held, self._held, "setpoint", "non-finite controller output; holding last safe set-point"),
            (shortened & ~held, self._short, "setpoint", f"step longer than max_step {self.cfg.max_step} m shortened"),
            (clamped, self._clamp, "geofence", "set-point clamped inside the fence"),
        ):
            for k in _each(mask & ~prev[idx]):
                events.append((int(k), kind, reason))
            prev[idx] = mask
        self._filtering = bool(self._held.any() or self._short.any() or self._clamp.any())
        return sp, events

    def estimate_frozen(self, i: int) -> bool:
        """Drone i's estimate repeats bit for bit now (the frozen-estimate timer runs)."""
        return bool(np.isfinite(self._frozen_since[i]))

    def keepalives_due(self, t: float, states: list[DroneState], also: np.ndarray | None = None) -> list[int]:
        """The emergency-stop watchdog keep-alive, sent by the safety layer, not the controller; `also` marks
        drones on the ground that were told to take off (their watchdog may be armed)."""
        if not self.cfg.watchdog or t + 1e-9 < self._next_keepalive:
            return []
        period = 1.0 / self.cfg.keepalive_hz  # a fixed schedule: no drift from float steps or late ticks
        self._next_keepalive = max(self._next_keepalive + period, t + 0.5 * period)
        # landed drones too: once armed, the firmware watchdog would lock them on the ground 1 s after landing
        _, _, air, _ = self._state_masks(states)
        key = self._states_key
        landed = np.fromiter((st == LANDED for st in key), bool, len(key)) if LANDED in key else False
        due = air | landed
        if also is not None and GROUND in key:
            due = due | (np.asarray(also, bool) & np.fromiter((st == GROUND for st in key), bool, len(key)))
        return np.flatnonzero(due).tolist()

    def obstacles_with_gaps(self, obstacles: np.ndarray, states: list[DroneState], est: np.ndarray) -> np.ndarray:
        gone = [i for i, st in enumerate(states) if st in (LANDING, LOST)]
        if not gone:
            return obstacles
        return np.vstack([obstacles, rules.gap_obstacles(est[gone], self.cfg.lost_drone_radius)])

    def preflight(self, est: np.ndarray, vbat: np.ndarray, sup: np.ndarray, ids: list[str]) -> str | None:
        """Go/no-go for the whole fleet before take-off."""
        problems = []
        for i, name in enumerate(ids):
            if not np.isfinite(vbat[i]) or vbat[i] < self.cfg.battery_launch_v:
                problems.append(f"{name} battery {vbat[i]:.2f} V < launch threshold {self.cfg.battery_launch_v} V")
            if sup[i] & SUP_LOCKED:
                problems.append(f"{name} supervisor locked (reboot needed)")
            elif not sup[i] & SUP_CAN_FLY:
                problems.append(f"{name} supervisor says it cannot fly")
        # drones wait on the floor, which is the fence's lower face: a noisy z below it is not a breach
        on_floor = np.column_stack([est[:, :2], np.maximum(est[:, 2], self.m.fence_min[2])])
        inside = ~rules.outside_fence(on_floor, self.m.fence_min, self.m.fence_max, self.fence.outside_tolerance)
        for i in np.flatnonzero(~inside):
            problems.append(f"{ids[i]} estimate {np.round(est[i], 2).tolist()} outside the geofence")
        return "; ".join(problems) or None
