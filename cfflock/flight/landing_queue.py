"""The landing queue: a flock-wide landing goes down column by column, each drone clear of the others.

A mixin of `FleetState` (its own module for size: the queue is the most intricate part of the fleet's
rules). Queued drones stream a hold set-point (`stream_holds`), pushed apart from every airborne drone
(`cfflock.landing.keep_apart`); they first side-step to a touchdown spot clear of drones on, or coming to,
the ground (`landing_spots`), settle there, and descend when no airborne drone is below them in their
column (`may_descend`), handed over to their HL commander (`FleetState.land_drone`). Lost drones never hold
the queue: they block no column and are avoided as cylinders at every height.
"""

from __future__ import annotations

import numpy as np

from cfflock.landing import SPOT_TOLERANCE_M, keep_apart, landing_spots, may_descend
from cfflock.radio.base import LinkState
from cfflock.vocab import (
    AIRBORNE_STATES,
    FINAL_STATES,
    FLOCK,
    HOVER,
    LANDED,
    LANDING,
    LOST,
    QUEUED,
    TAKEOFF,
    DroneState,
)

NEAR_GROUND_M = 0.35  # a landing drone this low no longer blocks its column (it does claim its spot)
SETTLE_S = 1.5  # a queued drone whose hold moved waits this long before it descends (LLC A: 1.3 s to reach)


class LandingQueue:
    """`FleetState`'s landing queue (see the module docstring); it uses the fleet's attributes (state, est,
    est_smooth, last_sent, radio, journal, ...), which `FleetState.__init__` sets."""

    def queue_landing(self, reason: str, kind: str) -> None:
        """Land the whole flock, lowest drone of each column first (cfflock.landing).

        A flocking drone holds where it is (its smoothed estimate), not at SPC's last set-point: that point
        lies up to N·ε from the drone, and two drones flying to their last set-points crossed paths (0.062 m
        apart in ground truth, 300 drones of missions/swarm.yaml, 0.7 s after the land event)."""
        self.controller_on = False
        self.landing_all = True
        for i in range(self.n):
            if self.state[i] in (TAKEOFF, HOVER, FLOCK):
                if self.state[i] == TAKEOFF and np.all(np.isfinite(self.est[i])):
                    self.last_sent[i] = self.est[i]  # an aborted take-off holds where it is, not at the top
                elif self.state[i] == FLOCK and np.all(np.isfinite(self.est_smooth[i])):
                    self.last_sent[i] = self.est_smooth[i]
                self.state[i] = QUEUED
        self._queue_reason, self._queue_kind = reason, kind
        self.release_landings()

    def _masks(self) -> dict[str, np.ndarray]:
        """Per-state masks of the fleet; states change a few times a tick at most, so they are cached."""
        key = tuple(self.state)
        if key != self._masks_key:
            self._masks_key = key
            code = np.array([_CODE[s] for s in key], np.int8)
            self._masks_val = {name: np.isin(code, [_CODE[s] for s in group]) for name, group in _GROUPS.items()}
        return self._masks_val

    def release_landings(self) -> None:
        """Queued drones first move clear of drones already on the ground, then land column by column."""
        if QUEUED not in self.state:
            return
        mk = self._masks()
        waiting = mk["queued"].copy()
        # a drone about to touch down (landing, below NEAR_GROUND_M) no longer blocks its column: the drone
        # above needs a whole land duration to come down; it does claim its touchdown spot. (Releasing the
        # drone above as soon as the one below starts descending was tried: pairs came within 0.07 m.)
        pos = self.est_smooth
        landing = mk["landing"]
        # a lost drone never holds the queue: it blocks no column, and it is avoided as a cylinder at every
        # height where it was last seen, which is also where it comes down if its firmware stops it
        lost = mk["lost"]
        near = landing & (pos[:, 2] < NEAR_GROUND_M)
        airborne = mk["airborne"] & ~near & ~lost
        touchdown = mk["final"] | landing | lost  # where drones come down
        margin = self.m.spec.geofence.margin
        bounds = (self.m.fence_min[:2] + margin, self.m.fence_max[:2] - margin)
        spots = landing_spots(pos, waiting, pos[touchdown, :2], airborne, descending=landing, bounds=bounds,
                              prefer=np.where(waiting[:, None], self._spot, np.nan), everywhere=lost)
        self._spot = np.where(waiting[:, None], spots, np.nan)
        has_spot = np.all(np.isfinite(spots), axis=1)
        off = np.linalg.norm(spots - pos[:, :2], axis=1)
        t = self.journal.t
        # a drone that was moved (side-step, or stopped) descends only once its hold stayed put for SETTLE_S:
        # the smoothed estimate lags a moving drone (0.45 m at a side-step's speed), so a drone passing
        # its spot, or whose spot became "here" while it still moved, looked settled and came down 0.13 m from
        # a landed one (landing_check --wide, paper_obs3 30 drones seed 1)
        settled = t - self._moved_t >= SETTLE_S
        at_spot = has_spot & (off <= SPOT_TOLERANCE_M) & settled | ~np.all(np.isfinite(pos), axis=1)
        step = np.flatnonzero(waiting & has_spot & (off > SPOT_TOLERANCE_M))
        self._hold_xy(step, spots[step], t)  # streamed by stream_holds at the held altitude
        stop = np.flatnonzero(waiting & ~has_spot & np.isfinite(pos).all(-1))
        self._hold_xy(stop, pos[stop, :2], t)  # no free spot now: stop where it is, not at a stale target
        for i in np.flatnonzero(may_descend(pos, waiting & at_spot, airborne)):
            self.state[i] = FLOCK  # streaming until the handover below
            self.land_drone(int(i), self._queue_reason, kind=self._queue_kind)

    def _hold_xy(self, idx: np.ndarray, xy: np.ndarray, t: float) -> None:
        """Move queued drones' held set-points in xy (and note when, for SETTLE_S); drones without a held
        set-point keep none."""
        ok = np.isfinite(self.last_sent[idx]).all(axis=1)
        idx, xy = idx[ok], xy[ok]
        d = self.last_sent[idx, :2] - xy
        self._moved_t[idx[np.hypot(d[:, 0], d[:, 1]) > 1e-3]] = t
        self.last_sent[idx, :2] = xy

    def stream_holds(self) -> None:
        """Streaming drones outside the flock (lost, waiting to land) keep receiving their last set-point:
        the firmware levels out after 0.5 s and cuts the motors after 2 s without one."""
        if LOST not in self.state and QUEUED not in self.state:
            return
        mk = self._masks()
        queued = mk["queued"]
        airborne = mk["airborne"] & ~mk["lost"]
        # queued drones are kept apart from every airborne drone, as SPC's separation did while they flocked
        hold = keep_apart(self.est, self.last_sent, queued, airborne) if queued.any() else self.last_sent
        held = np.isfinite(self.last_sent).all(axis=1)
        # a lost drone is streamed only if it was on streamed set-points: a hold would pre-empt an HL plan
        cand = np.flatnonzero((queued | (mk["lost"] & self.streaming)) & held)
        up = [i for i in cand.tolist() if self.radio.link(i).state is LinkState.UP]
        if up:  # one call: the mock queues them as one batch, cflib sends them one by one as before
            idx = np.array(up, np.intp)
            self.stream(idx, hold[idx])


_CODE = {s: k for k, s in enumerate(DroneState)}
_GROUPS = {"queued": (QUEUED,), "landing": (LANDING,), "lost": (LOST,), "airborne": AIRBORNE_STATES,
           "final": FINAL_STATES, "moving": (TAKEOFF, LANDING, LOST), "landed": (LANDED,)}
