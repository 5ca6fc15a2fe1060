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

from cfflock.flight.journal import Journal
from cfflock.flight.landing_queue import NEAR_GROUND_M, LandingQueue
from cfflock.mission import Mission
from cfflock.radio.base import (
    HL_CMD_TAKEOFF2,
    HL_OK,
    SUP_CRASHED,
    SUP_FLYING,
    SUP_HL_ACTIVE,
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
    ESTOP,
    FINAL_STATES,
    FLOCK,
    GROUND,
    HOVER,
    LANDED,
    LANDING,
    LOST,
    QUEUED,
    TAKEOFF,
    DroneState,
)

SPEED_WINDOW_S = 0.5  # the displayed speed is the displacement over at least this long: robust to LPS noise
SMOOTH_TAU_S = 0.5  # time constant of the smoothed estimates used for landing decisions
DOWN_Z_M = 0.15  # an estimate this low with the supervisor's flying bit clear: on the ground
# a take-off is confirmed by radio.base.takeoff_status; one not confirmed TAKEOFF_GRACE_S after the take-off's
# duration is given up
TAKEOFF_GRACE_S = 2.0
HANDOVER_S, HANDOVER_TRIES = 0.3, 3  # a land the supervisor does not show as HL is sent again after this
LAND_COPIES = 3
DESCENT_CHECK_M = 0.25  # planned descent before a landing drone that is not coming down is handed over again
DESCENT_SHARE = 0.3  # of the planned descent, seen in the smoothed estimate (LPS noise ~0.1 m)


class FleetState(LandingQueue):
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
        self.land_T = np.zeros(n)  # ... and its duration
        self.lost_t = np.full(n, np.inf)  # mission time the drone was declared lost
        self._handovers = np.zeros(n, dtype=np.int64)  # repeated HL handovers of a landing drone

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
        locked = (self.sup & SUP_LOCKED) != 0
        if TAKEOFF not in st and LANDING not in st and LOST not in st and not locked.any():
            return  # nothing below can change (the usual flocking tick)
        mk = self._masks()
        # only these drones can change below (the others' branches are all false): in index order, as before
        for i in np.flatnonzero(mk["moving"] | (mk["airborne"] & locked)).tolist():
            s = st[i]
            sup = int(self.sup[i])
            heard = self.est_t[i] > self.t_start
            if s in AIRBORNE_STATES and sup & SUP_LOCKED and heard:
                self._stopped_by_firmware(i, s, sup)
            elif (s == LANDING or s == LOST) and heard and not sup & SUP_FLYING:
                low = self.est[i, 2] < DOWN_Z_M
                if low or (s == LANDING and t >= self.land_t[i] + self.land_T[i]):
                    st[i] = LANDED
                    frozen = self.safety.estimate_frozen(i)
                    # the supervisor and the HL land's duration say down, the estimate does not: said when the
                    # estimate is frozen or clearly in the air, not for LPS noise at touchdown
                    if not low and (frozen or self.est[i, 2] > NEAR_GROUND_M):
                        frozen = "estimate frozen" if frozen else "estimate off"
                        self.journal.event("estimate", "landed", f"landed ({frozen}): supervisor not flying "
                                           f"{t - self.land_t[i]:.1f} s after the HL land, estimate still at "
                                           f"z {self.est[i, 2]:.2f} m", i)
            elif s == TAKEOFF and t > 0:
                self._judge_takeoff(i, t, sup)
            if s == LANDING and sup & SUP_FLYING and (not sup & SUP_HL_ACTIVE or not self._descending(i, t)):
                self._retry_handover(i, t)

    def _descending(self, i: int, t: float) -> bool:
        """Whether a landing drone comes down as its HL land plans. Supervisor bit 8 cannot tell: the firmware
        sets it from the planner's state (supervisor.c), so a land planned while a lost notify-setpoint-stop
        left the streaming priority in place shows "HL active" while nothing flies it."""
        planned = self.land_z[i] * min(1.0, (t - self.land_t[i]) / max(self.land_T[i], 1e-6))
        if not planned > DESCENT_CHECK_M:
            return True  # too early, or too low to tell from LPS noise
        return self.land_z[i] - self.est_smooth[i, 2] > DESCENT_SHARE * planned

    def _retry_handover(self, i: int, t: float) -> None:
        """A landing drone still flying but not on its HL commander HANDOVER_S after the land: the notify or
        the land was lost on the radio. Hand over again (a streaming drone levels out 0.5 s after its last
        set-point and drops at 2 s), at most HANDOVER_TRIES times."""
        heard = self.est_t[i] - self.t_start
        if heard < self.land_t[i] + HANDOVER_S or self._handovers[i] >= HANDOVER_TRIES:
            return
        if self.radio.link(i).state is not LinkState.UP:
            return
        self._handovers[i] += 1
        self._send_land(i, float(self.land_T[i]), notify=True)
        self.land_t[i], self.land_z[i] = t, self.est_smooth[i, 2]
        self.journal.note(3, f"{self.ids[i]}: not on its HL commander {HANDOVER_S} s after the land; handing over "
                             f"again ({self._handovers[i]} of {HANDOVER_TRIES})")

    def _stopped_by_firmware(self, i: int, was: DroneState, sup: int) -> None:
        """A locked supervisor: the firmware cut the motors (emergency-stop or commander watchdog, e-stop)."""
        self.state[i] = ESTOP
        why = ("its link was lost, so the keep-alives stopped (emergency-stop watchdog, 1 s)" if was == LOST
               else "set-points or keep-alives stopped reaching it (firmware watchdog)")
        fell = "it fell and crashed" if sup & SUP_CRASHED else "it fell"
        self.journal.event("watchdog", "stopped", f"motors stopped by its firmware while {was}, {fell} "
                           f"(supervisor locked): {why}", i)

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
                    self._lose(i, act.reason)
                elif act.drone is None:
                    self.queue_landing(act.reason, act.cause)
                    break
                else:
                    self.land_drone(i, act.reason, kind=act.cause)

    def _lose(self, i: int, reason: str) -> None:
        """No word from drone i: it leaves the flock and the landing queue (a cylinder for the others)."""
        s = self.state[i]
        if s in (FLOCK, HOVER, TAKEOFF, QUEUED):
            # still try the HL handover: if packets get through, the drone lands itself
            self.land_drone(i, reason, kind="link")
        elif s == LANDING:  # its HL land goes on on board; nobody waits for it
            self.journal.event("link", "lost", reason + " while landing", i)
        else:
            return
        self.state[i] = LOST
        self.lost_t[i] = self.journal.t

    def land_drone(self, i: int, reason: str, kind: str = "land") -> None:
        """Hand over to the high-level commander: notify-setpoint-stop immediately followed by land."""
        if self.state[i] not in AIRBORNE_STATES or self.state[i] == LANDING:
            return
        streaming = self.state[i] in (FLOCK, LOST, QUEUED)
        duration = self.m.spec.safety.land_duration_s if kind != "timeline" else self.land_duration
        self._send_land(i, duration, notify=streaming)
        self.state[i] = LANDING
        self._handovers[i] = 0
        self.land_t[i], self.land_T[i] = self.journal.t, duration
        z = self.est_smooth[i, 2] if np.isfinite(self.est_smooth[i, 2]) else self.est[i, 2]
        self.land_z[i] = z if np.isfinite(z) else 0.0
        if kind != "timeline":
            self.journal.event(kind, "land", reason, i)

    def _send_land(self, i: int, duration: float, notify: bool) -> None:
        """The handover LAND_COPIES times: a notify-setpoint-stop (for a streaming drone) then the HL land.
        A land lost after a delivered notify drops the drone within one firmware tick; a notify lost before a
        delivered land leaves the streaming priority in place, so the land is planned but never flown and the
        drone drops 2 s after its last set-point (commander.c). Both are idempotent: a repeated notify only
        relaxes a relaxed priority, a repeated land restarts the same descent (at 30 % packet loss one copy
        failed a handover in 40 landings of the fault matrix)."""
        for _ in range(LAND_COPIES):
            if notify:
                self.radio.notify_setpoint_stop(i)
            self.radio.land(i, 0.0, duration)

    def land_all_now(self, reason: str, kind: str) -> None:
        """Every airborne drone straight to its commander, no queue (the loop itself failed)."""
        for i in range(self.n):
            self.land_drone(i, reason, kind=kind)

    def estop_drone(self, i: int, reason: str) -> None:
        if self.state[i] in FINAL_STATES or self.state[i] == GROUND:
            return
        self.radio.emergency_stop(i)
        self.state[i] = ESTOP
        self.journal.event("estop", "emergency_stop", reason, i)

    def estop_airborne(self, reason: str) -> None:
        for i in range(self.n):
            if self.state[i] in AIRBORNE_STATES:
                self.estop_drone(i, reason)

    # ------------------------------------------------------------------ the end
    def all_down(self) -> bool:
        return all(s in FINAL_STATES or s == GROUND for s in self.state)

    def in_the_air(self) -> list[int]:
        """Drones the ground station still flies or waits for (lost ones excepted)."""
        return [i for i, s in enumerate(self.state) if s in AIRBORNE_STATES and s != LOST]

    def not_down(self) -> str:
        """The drones not (yet) safely on the ground, for a timed-out landing's reason."""
        return ", ".join(f"{self.ids[i]} {s}" for i, s in enumerate(self.state) if s not in FINAL_STATES)
