"""The ground station's view of every drone and the rules that move it from state to state.

Estimates come in (`ingest`), the state machine advances on them (`update`), the timeline and the safety
layer's actions move drones (`take_off`, `join_flock`, `apply`), and a landing flock goes down column by
column through the landing queue (`queue_landing`, `release_landings`), each drone handed over to its
high-level commander (`land_drone`). Everything here talks to the radio only through `Radio`.

What a drone reports decides its state, not what it was told: a take-off counts once the drone is near the
commanded height with the supervisor's flying bit set (`takeoff.confirmed`); a landing counts once the
supervisor says it no longer flies and it is low, or the HL land's duration has passed (an estimate may be
frozen in the air); a locked supervisor is a drone its firmware stopped. Each such finding that is not a
plain landing is a journal event, so every drone that does not end `landed` has one with its reason.
"""

from __future__ import annotations

import numpy as np

from cfflock.flight.handover import AIRBORNE_AGAIN_M, Handover
from cfflock.flight.journal import Journal
from cfflock.flight.landing_queue import NEAR_GROUND_M, LandingQueue
from cfflock.mission import Mission
from cfflock.radio.base import (
    HL_CMD_TAKEOFF2,
    HL_OK,
    SUP_FLYING,
    SUP_LOCKED,
    EstimateBatch,
    HlReplies,
    LinkState,
    Radio,
    takeoff_status,
)
from cfflock.safety.layer import Action, SafetyLayer, Snapshot
from cfflock.vocab import (
    AIRBORNE_STATES,
    FINAL_STATES,
    FLOCK,
    GROUND,
    HOVER,
    LANDED,
    LANDING,
    LOST,
    TAKEOFF,
    DroneState,
    Fate,
)

SPEED_WINDOW_S = 0.5  # the displayed speed is the displacement over at least this long: robust to LPS noise
SMOOTH_TAU_S = 0.5  # time constant of the smoothed estimates used for landing decisions
# a take-off is confirmed by radio.base.takeoff_status; one not confirmed TAKEOFF_GRACE_S after the take-off's
# duration is given up
TAKEOFF_GRACE_S = 2.0


class FleetState(Handover, LandingQueue):
    """Per drone: the last accepted estimate, battery, supervisor bits, state and set-points."""

    def __init__(self, mission: Mission, radio: Radio, safety: SafetyLayer, journal: Journal) -> None:
        self.m = mission
        self.radio = radio
        self.safety = safety
        self.journal = journal
        n = self.n = mission.n
        self.ids = [d.id for d in mission.drones]
        self.hover = np.array([d.hover for d in mission.drones])
        self.est = np.array([d.spawn for d in mission.drones], float)
        self.est_t = np.full(n, -np.inf)  # receive time on the loop's clock
        self.vbat = np.full(n, np.nan)
        self.sup = np.zeros(n, dtype=np.int64)
        self.state: list[DroneState] = [GROUND] * n
        self.links: list[LinkState] = [LinkState.CLOSED] * n  # as of the last safety snapshot
        self.controller_on = False  # the flock members get the controller's set-points
        self.t_start = 0.0  # mission time 0 on the clock: estimates from before it do not count as airborne
        self.last_sent = self.hover.copy()
        self.raw = np.full((n, 3), np.nan)
        self.sent = np.full((n, 3), np.nan)
        self.est_smooth = np.full((n, 3), np.nan)
        self.speed = np.zeros(n)
        self.land_duration = mission.spec.safety.land_duration_s  # the timeline's land event may set it
        self._members_key: tuple[DroneState, ...] = ()
        self._members = np.zeros(n, bool)
        self._masks_key: tuple[DroneState, ...] | None = None  # LandingQueue._masks
        self._masks_val: dict[str, np.ndarray] = {}
        self._spot = np.full((n, 2), np.nan)  # side-step targets of queued drones, kept while they stay free
        self._moved_t = np.full(n, -np.inf)  # when a queued drone's held set-point last moved in xy
        self._speed_ref_t = np.full(n, -np.inf)
        self._speed_ref_p = self.est.copy()
        self._queue_reason, self._queue_kind = "timeline", "timeline"
        self.landing_all = False  # a flock-wide landing is under way (the timeline's, or a safety rule's)
        self.flown = np.zeros(n, bool)  # told to take off (its firmware watchdog may be armed)
        self.takeoff_z = self.hover[:, 2].copy()  # the commanded take-off height
        self.takeoff_t = np.full(n, np.inf)  # mission time of the take-off command
        self.takeoff_end = np.full(n, np.inf)  # ... and by when it must be confirmed
        self.join_pending = False  # the flock was enabled: drones join as their take-off is confirmed
        self._goto_s: float | None = None  # the go-to-start's duration, once it was given
        self.land_t = np.full(n, np.inf)  # mission time of the HL land command
        self.land_z = np.zeros(n)  # smoothed height when it was sent: is the drone coming down?
        self._plan_down = np.zeros(n)  # the descent its HL land plans, smoothed as the estimates are
        self.land_T = np.zeros(n)  # ... and its duration
        self.lost_t = np.full(n, np.inf)  # mission time the drone was declared lost
        self._handovers = np.zeros(n, dtype=np.int64)  # repeated HL handovers of a landing drone
        self.pkt_t = np.full(n, -np.inf)  # receive time of the last packet, accepted or not (the loop's clock)
        self.seen_flying = np.zeros(n, bool)  # a packet with the flying bit arrived during the flight
        # the drone's commander may be on streamed set-points: set by every streamed set-point, cleared only by a
        # confirmed handover (an HL land seen flown). Such a drone is never left without set-points while silent
        self.streaming = np.zeros(n, bool)
        self.lost_z = np.full(n, np.nan)  # last known height when it went silent
        self.lost_seen_t = np.full(n, np.nan)  # ... and the mission time of that estimate
        self.blind_t = np.full(n, np.inf)  # a lost streaming drone's blind handover (cfflock.flight.ending)
        self.fate: list[Fate | None] = [None] * n  # what is known of a drone its firmware or the operator stopped
        self.fate_why = [""] * n
        self.fate_zt: list[tuple[float, float] | None] = [None] * n  # ... and its height and mission time then

    def members(self) -> np.ndarray:
        key = tuple(self.state)  # states change a few times per flight; this is asked several times a tick
        if key != self._members_key:
            self._members_key, self._members = key, np.array([s == FLOCK for s in key], dtype=bool)
        return self._members.copy()

    # ------------------------------------------------------------------ estimates and the state machine
    def ingest(self, b: EstimateBatch) -> None:
        """Keep the newest estimate per drone; the safety layer accepts or rejects them all at once."""
        if not len(b):
            return
        in_time = b.t_recv >= self.est_t[b.drone]  # late packets of a drone are dropped
        d = b.drone
        if in_time.all() and (len(d) < 2 or (d[1:] > d[:-1]).all()):  # the usual batch: take it whole
            sel = slice(None)
        else:
            sel = np.flatnonzero(in_time)
            d = b.drone[sel]
            if len(d) > 1 and not (d[1:] > d[:-1]).all():  # a drone twice in one batch: its last packet wins
                _, last = np.unique(d[::-1], return_index=True)
                sel = np.sort(sel[len(d) - 1 - last])
                d = b.drone[sel]
        idx = d
        pos = b.pos[sel]
        t_recv = b.t_recv[sel]
        var = None if b.var is None else b.var[sel]
        ok = self.safety.on_estimates(idx, pos, t_recv, var, self.est[idx], self.est_t[idx])
        self.vbat[idx] = b.vbat[sel]
        self.sup[idx] = b.supervisor[sel]
        self.pkt_t[idx] = t_recv
        self.seen_flying[idx] |= (b.supervisor[sel] & SUP_FLYING) != 0
        good = idx[ok]
        self.est[good] = pos[ok]
        self.est_t[good] = t_recv[ok]
        dt = self.est_t[good] - self._speed_ref_t[good]
        due = good[dt >= SPEED_WINDOW_S]
        if len(due):
            span = self.est_t[due] - self._speed_ref_t[due]
            self.speed[due] = np.linalg.norm(self.est[due] - self._speed_ref_p[due], axis=1) / span
        fresh = good[~(dt < SPEED_WINDOW_S)]
        self._speed_ref_t[fresh] = self.est_t[fresh]
        self._speed_ref_p[fresh] = self.est[fresh]

    def update(self, t: float) -> None:
        """Smooth the estimates and move drones on what they report: airborne, on the ground, stopped."""
        # landing decisions use smoothed estimates: one noisy LPS sample must not open a column
        ok = np.isfinite(self.est).all(-1)
        a = min(1.0, 1.0 / (self.m.rate_hz * SMOOTH_TAU_S))
        if ok.all() and np.isfinite(self.est_smooth).all():  # the usual tick: every row known
            self.est_smooth += a * (self.est - self.est_smooth)
        else:
            fresh = ok & ~np.isfinite(self.est_smooth).all(-1)
            self.est_smooth[ok] += a * (self.est[ok] - self.est_smooth[ok])
            self.est_smooth[fresh] = self.est[fresh]
        st = self.state
        if LANDING in st:
            self._expect_descents(t, a)
        locked = (self.sup & SUP_LOCKED) != 0
        if TAKEOFF not in st and LANDING not in st and LOST not in st and not locked.any() and LANDED not in st:
            return  # nothing below can change (the usual flocking tick)
        mk = self._masks()
        # a `landed` drone seen in the air again (flying bit and high, or locked while high) is judged again
        again = (mk["landed"] & (((self.sup & SUP_FLYING) != 0) | locked) & (self.est_smooth[:, 2] > AIRBORNE_AGAIN_M)
                 & (self.est[:, 2] > AIRBORNE_AGAIN_M))
        # only these drones can change below (the others' branches are all false): in index order, as before
        for i in np.flatnonzero(mk["moving"] | (mk["airborne"] & locked) | again).tolist():
            s = st[i]
            sup = int(self.sup[i])
            heard = self.est_t[i] > self.t_start
            if s == LANDED:
                self._airborne_again(i, t, sup)
            elif s in AIRBORNE_STATES and sup & SUP_LOCKED and heard and (s != LOST or self._heard_since_lost(i)):
                self.stopped_by_firmware(i, s, sup)
            elif s == LANDING and heard:
                self._judge_landing(i, t, sup)
            elif s == TAKEOFF and t > 0:
                self._judge_takeoff(i, t, sup)

    def _heard_since_lost(self, i: int) -> bool:
        return bool(self.pkt_t[i] - self.t_start > self.lost_t[i])

    def _judge_takeoff(self, i: int, t: float, sup: int) -> None:
        """Confirm a take-off (near the commanded height, flying bit set), or give up on it after the take-off's
        duration and TAKEOFF_GRACE_S: a drone in the air is landed, one on the ground stays there."""
        h, z = float(self.takeoff_z[i]), float(self.est[i, 2])
        flying = bool(sup & SUP_FLYING)
        if takeoff_status(z, sup, h)[0] and self.est_t[i] > self.t_start:
            if self.join_pending:
                self.state[i] = FLOCK
                self.last_sent[i] = self.hover[i]
            else:
                self.state[i] = HOVER
                if self._goto_s is not None:  # the go-to-start came while it was still climbing
                    self.radio.go_to(i, self.hover[i], self._goto_s)
            return
        if t < self.takeoff_end[i]:
            return
        why = (f"take-off not confirmed: estimate z {z:.2f} m (commanded {h:.2f} m), supervisor "
               f"{'flying' if flying else 'not flying'} {t - self.takeoff_t[i]:.1f} s after the take-off")
        reply = self.radio.hl_reply(i) if isinstance(self.radio, HlReplies) else None
        if reply is not None and reply[0] == HL_CMD_TAKEOFF2 and reply[1] != HL_OK:  # the firmware said why
            why += "; " + takeoff_status(z, sup, h, reply[1])[1]
        if flying or z > NEAR_GROUND_M:
            self.land_drone(i, why, kind="takeoff")
        else:  # never left the ground: stop its take-off and leave it there
            self.radio.land(i, 0.0, self.m.spec.safety.land_duration_s)
            self.state[i] = GROUND
            self.journal.event("takeoff", "stay_on_ground", why, i)

    def snapshot(self, t: float) -> Snapshot:
        """What the safety layer judges; its link states are also what the tick records."""
        self.links = [self.radio.link(i).state for i in range(self.n)]
        return Snapshot(t=t, est=self.est, est_t=self.est_t, vbat=self.vbat, sup=self.sup, states=self.state,
                        links=self.links)

    # ------------------------------------------------------------------ the timeline's moves
    def take_off(self, height: float | None, duration: float) -> None:
        t = self.journal.t
        for i in range(self.n):
            if self.state[i] == GROUND and not self.flown[i]:
                h = height if height is not None else float(self.hover[i, 2])
                self.radio.takeoff(i, h, duration)
                self.state[i] = TAKEOFF
                self.flown[i] = True
                self.takeoff_z[i], self.takeoff_t[i] = h, t
                self.takeoff_end[i] = t + duration + TAKEOFF_GRACE_S

    def go_to_start(self, duration: float) -> None:
        """Confirmed drones fly to their start; one still climbing goes there once its take-off is confirmed."""
        self._goto_s = duration
        for i in range(self.n):
            if self.state[i] == HOVER:
                self.radio.go_to(i, self.hover[i], duration)

    def join_flock(self) -> None:
        """Confirmed drones join now; one still climbing joins once its take-off is confirmed."""
        self.controller_on = True
        self.join_pending = True
        for i in range(self.n):
            if self.state[i] == HOVER:
                self.state[i] = FLOCK
                self.last_sent[i] = self.hover[i]

    # ------------------------------------------------------------------ safety actions and landings
    def apply(self, actions: list[Action]) -> None:
        for act in actions:
            idx = range(self.n) if act.drone is None else [act.drone]
            if act.drone is None and act.kind == "land":  # one flock-wide event, so the verdict sees it
                self.journal.event(act.cause, "land_all", act.reason)
            for i in idx:
                if act.kind == "estop":
                    self.estop_drone(i, act.reason)
                elif act.kind == "lost":
                    self.lose(i, act.reason)
                elif act.drone is None:
                    self.queue_landing(act.reason, act.cause)
                    break
                else:
                    self.land_drone(i, act.reason, kind=act.cause)

    def all_down(self) -> bool:
        return all(s in FINAL_STATES or s == GROUND for s in self.state)

    def in_the_air(self) -> list[int]:
        """Drones the ground station still flies or waits for (lost ones excepted)."""
        return [i for i, s in enumerate(self.state) if s in AIRBORNE_STATES and s != LOST]

    def not_down(self) -> str:
        """The drones not (yet) safely on the ground, for a timed-out landing's reason."""
        return ", ".join(f"{self.ids[i]} {s}" for i, s in enumerate(self.state) if s not in FINAL_STATES)
