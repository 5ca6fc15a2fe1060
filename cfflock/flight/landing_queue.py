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
from cfflock.vocab import AIRBORNE_STATES, FINAL_STATES, FLOCK, HOVER, LANDING, LOST, QUEUED, TAKEOFF

NEAR_GROUND_M = 0.35  # a landing drone this low no longer blocks its column (it does claim its spot)
SETTLE_S = 1.5  # a queued drone whose hold moved waits this long before it descends (LLC A: 1.3 s to reach)


class LandingQueue:
    """`FleetState`'s landing queue (see the module docstring); it uses the fleet's attributes (state, est,
    est_smooth, last_sent, radio, journal, ...), which `FleetState.__init__` sets."""

    def queue_landing(self, reason: str, kind: str) -> None:
        """Land the whole flock, lowest drone of each column first (cfflock.landing)."""
        self.controller_on = False
        self.landing_all = True
        for i in range(self.n):
            if self.state[i] in (TAKEOFF, HOVER, FLOCK):
                if self.state[i] == TAKEOFF and np.all(np.isfinite(self.est[i])):
                    self.last_sent[i] = self.est[i]  # an aborted take-off holds where it is, not at the top
                self.state[i] = QUEUED
        self._queue_reason, self._queue_kind = reason, kind
        self.release_landings()

    def release_landings(self) -> None:
        """Queued drones first move clear of drones already on the ground, then land column by column."""
        if QUEUED not in self.state:
            return
        waiting = np.array([s == QUEUED for s in self.state])
        # a drone about to touch down (landing, below NEAR_GROUND_M) no longer blocks its column: the drone
        # above needs a whole land duration to come down; it does claim its touchdown spot. (Releasing the
        # drone above as soon as the one below starts descending was tried: pairs came within 0.07 m.)
        pos = self.est_smooth
        landing = np.array([s == LANDING for s in self.state])
        # a lost drone never holds the queue: it blocks no column, and it is avoided as a cylinder at every
        # height where it was last seen, which is also where it comes down if its firmware stops it
        lost = np.array([s == LOST for s in self.state])
        near = landing & (pos[:, 2] < NEAR_GROUND_M)
        airborne = np.array([s in AIRBORNE_STATES for s in self.state]) & ~near & ~lost
        touchdown = np.array([s in FINAL_STATES for s in self.state]) | landing | lost  # where drones come down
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
        for i in np.flatnonzero(waiting & has_spot & (off > SPOT_TOLERANCE_M)):
            self._hold_xy(i, spots[i], t)  # streamed by stream_holds at the held altitude
        for i in np.flatnonzero(waiting & ~has_spot & np.isfinite(pos).all(-1)):
            self._hold_xy(i, pos[i, :2], t)  # no free spot now: stop where it is, not at a stale target
        for i in np.flatnonzero(may_descend(pos, waiting & at_spot, airborne)):
            self.state[i] = FLOCK  # streaming until the handover below
            self.land_drone(int(i), self._queue_reason, kind=self._queue_kind)

    def _hold_xy(self, i: int, xy: np.ndarray, t: float) -> None:
        """Move queued drone i's held set-point in xy (and note when, for SETTLE_S)."""
        if np.all(np.isfinite(self.last_sent[i])):
            if np.hypot(*(self.last_sent[i, :2] - xy)) > 1e-3:
                self._moved_t[i] = t
            self.last_sent[i, :2] = xy

    def stream_holds(self) -> None:
        """Streaming drones outside the flock (lost, waiting to land) keep receiving their last set-point:
        the firmware levels out after 0.5 s and cuts the motors after 2 s without one."""
        if LOST not in self.state and QUEUED not in self.state:
            return
        queued = np.array([s == QUEUED for s in self.state])
        airborne = np.array([s in AIRBORNE_STATES and s != LOST for s in self.state])
        # queued drones are kept apart from every airborne drone, as SPC's separation did while they flocked
        hold = keep_apart(self.est, self.last_sent, queued, airborne) if queued.any() else self.last_sent
        for i in range(self.n):
            if self.state[i] in (LOST, QUEUED) and self.radio.link(i).state is LinkState.UP:
                if self.state[i] == QUEUED and not np.all(np.isfinite(self.last_sent[i])):
                    continue
                self.radio.send_position(i, hold[i], 0.0)
