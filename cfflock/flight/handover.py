"""Who commands each drone, how it is handed over, and what its firmware says of how it came down.

A mixin of `FleetState` (its own room: the handover between streamed set-points and the high-level commander
is where drones are dropped). A drone on streamed set-points (`streaming`) holds the commander's streaming
priority until a notify-setpoint-stop; its HL land is only flown after that, and a set-point streamed to a
drone flying an HL plan (take-off, land) pre-empts it. So:

* a land goes as notify-setpoint-stop then land for a streaming drone, the land alone for one on HL
  (`land_drone`), LAND_COPIES times; a handover is confirmed only by a drone seen descending on HL;
* a landing drone is on the ground only on evidence: low, and the flying bit clear or the HL land finished
  (supervisor.info bit 9 set, bit 8 clear): the firmware keeps the flying bit 2 s after touchdown (thrust
  hysteresis), so that bit alone would have a land re-sent to a drone on the floor (`_judge_landing`);
* a drone that goes silent (`lose`) keeps its hold and keep-alives if it may be streaming (a blind handover
  whose notify arrives without its land drops it), or is told to land if it is on HL; once every other drone
  is down a still-silent streaming drone gets one blind handover (`hand_over_lost`);
* a locked supervisor is a drone its firmware stopped: it fell if its estimate was still in the air
  (`stopped_by_firmware`); the fate is kept for the verdict (cfflock.vocab.Fate).
"""

from __future__ import annotations

import numpy as np

from cfflock.flight.landing_queue import NEAR_GROUND_M
from cfflock.radio.base import SUP_CRASHED, SUP_FLYING, SUP_HL_ACTIVE, SUP_HL_TRAJ_FINISHED, SUP_LOCKED, LinkState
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
    Fate,
)

DOWN_Z_M = 0.15  # an estimate this low with the supervisor's flying bit clear: on the ground
HANDOVER_S, HANDOVER_TRIES = 0.3, 3  # a land the supervisor does not show as HL is sent again after this
LAND_COPIES = 3
DESCENT_CHECK_M = 0.15  # expected descent before a landing drone that is not coming down is handed over again
DESCENT_SHARE = 0.3  # of the expected descent, seen in the smoothed estimate (LPS noise ~0.1 m)
LLC_LAG_S = 0.3  # a drone trails its HL plan by about this much (the LLC's response)
AIRBORNE_AGAIN_M = 0.5  # a `landed` drone whose estimate is this high with the flying bit set is not landed


class Handover:
    """`FleetState`'s commanders and handovers (see the module docstring); it uses the fleet's attributes."""

    def _judge_landing(self, i: int, t: float, sup: int) -> None:
        """On the ground only on evidence, as the firmware shows it: a packet received after the land, low, and
        either the flying bit clear or the HL land finished (bit 9 set, bit 8 clear, its duration passed: the
        flying bit stays set 2 s after touchdown, supervisor.c's thrust hysteresis). A land is never sent
        again to a drone that is down; a handover is confirmed once the drone is seen descending on HL."""
        if not self.pkt_t[i] - self.t_start > self.land_t[i]:
            return  # nothing heard since the land was sent
        z = float(self.est[i, 2])
        low = z < DOWN_Z_M
        near = min(z, float(self.est_smooth[i, 2])) < NEAR_GROUND_M  # robust to one LPS sample either way
        flying = bool(sup & SUP_FLYING)
        plan_over = t >= self.land_t[i] + self.land_T[i]
        hl_done = bool(sup & SUP_HL_TRAJ_FINISHED) and not sup & SUP_HL_ACTIVE and plan_over
        if (near and hl_done) or (not flying and (low or plan_over)):
            self.state[i] = LANDED
            self.streaming[i] = False
            frozen = self.safety.estimate_frozen(i)
            # the supervisor and the HL land's duration say down, the estimate does not: said when the
            # estimate is frozen or clearly in the air, not for LPS noise at touchdown
            if not near and (frozen or z > NEAR_GROUND_M):
                frozen = "estimate frozen" if frozen else "estimate off"
                self.journal.event("estimate", "landed", f"landed ({frozen}): supervisor not flying "
                                   f"{t - self.land_t[i]:.1f} s after the HL land, estimate still at z {z:.2f} m", i)
            return
        descent = self._descent(i, t)
        if self.streaming[i] and (descent or near) and sup & SUP_HL_ACTIVE:
            self.streaming[i] = False  # the HL land flies it: a silence from now on leaves it landing on board
        if flying and not near and (not sup & SUP_HL_ACTIVE or descent is False):
            self._retry_handover(i, t, "not on its HL commander" if not sup & SUP_HL_ACTIVE else
                                 f"not descending as its land plans (smoothed z {self.est_smooth[i, 2]:.2f} m, "
                                 f"{self.land_z[i] - self._plan_down[i]:.2f} m expected)")

    def _expect_descents(self, t: float, a: float) -> None:
        """What a flown land would show in the smoothed estimate, smoothed with its factor `a` (`_descent`)."""
        lan = self._masks()["landing"]
        x = np.clip((t - self.land_t[lan] - LLC_LAG_S) / np.maximum(self.land_T[lan], 1e-6), 0.0, 1.0)
        self._plan_down[lan] += a * (self.land_z[lan] * x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
                                     - self._plan_down[lan])

    def _descent(self, i: int, t: float) -> bool | None:
        """Whether a landing drone comes down as its HL land plans; None while too early, or too low, to tell
        from LPS noise. Supervisor bit 8 cannot tell: the firmware sets it from the planner's state
        (supervisor.c), so a land planned while a lost notify-setpoint-stop left the streaming priority in
        place shows "HL active" while nothing flies it."""
        # the planner's land starts slowly (a smooth polynomial: the mock's quintic, the firmware's 7th order is
        # slower still), the drone trails its plan and the smoothed estimate trails the drone: the expected descent
        # is that profile, delayed by the LLC's lag and smoothed like the estimates (a linear, unsmoothed profile
        # had most landings of a hover9 flight handed over two to four times)
        expected = self._plan_down[i]
        if not expected > DESCENT_CHECK_M:
            return None
        return bool(self.land_z[i] - self.est_smooth[i, 2] > DESCENT_SHARE * expected)

    def _retry_handover(self, i: int, t: float, why: str) -> None:
        """A landing drone still flying, in the air, but not on its HL commander HANDOVER_S after the land, or not
        coming down: the notify or the land was lost on the radio. Hand over again (a streaming drone levels out
        0.5 s after its last set-point and drops at 2 s), at most HANDOVER_TRIES times. A needless one is
        harmless: the planner refuses a land while it lands, a notify leaves an HL drone as it is."""
        heard = self.est_t[i] - self.t_start
        if heard < self.land_t[i] + HANDOVER_S or self._handovers[i] >= HANDOVER_TRIES:
            return
        if self.radio.link(i).state is not LinkState.UP:
            return
        self._send_land(i, float(self.land_T[i]), notify=bool(self.streaming[i]))
        self.journal.note(3, f"{self.ids[i]}: {why} {t - self.land_t[i]:.1f} s after the land; handing over again "
                             f"({self._handovers[i] + 1} of {HANDOVER_TRIES})")
        self._handovers[i] += 1
        self.land_t[i], self.land_z[i], self._plan_down[i] = t, self.est_smooth[i, 2], 0.0

    def _airborne_again(self, i: int, t: float, sup: int) -> None:
        """A drone judged landed whose packets show it in the air: locked there (it fell), or flying (a late
        command lifted it, or the landing was misjudged): it is landed again through its HL commander."""
        z = float(self.est_smooth[i, 2])
        if sup & SUP_LOCKED:
            self.stopped_by_firmware(i, LANDED, sup)
            return
        self.state[i] = HOVER  # airborne; `land_drone` hands it over (notify first if it was streamed)
        self.land_drone(i, f"judged landed, but flying at z {z:.2f} m: landing it again", kind="landed_airborne")

    def stopped_by_firmware(self, i: int, was: DroneState, sup: int) -> None:
        """A locked supervisor: the firmware cut the motors (emergency-stop or commander watchdog, e-stop). It
        fell if its estimate was still in the air (the lock shows one supervisor tick after the cut, while it
        falls); a drone out of contact that is heard again locked on the ground may have landed first."""
        self.state[i] = ESTOP
        self.streaming[i] = False
        z = float(self.est[i, 2])
        why = ("its link was lost, so the keep-alives stopped (emergency-stop watchdog, 1 s)" if was == LOST
               else "set-points or keep-alives stopped reaching it (firmware watchdog)")
        crashed = bool(sup & SUP_CRASHED)
        t = self.journal.t
        zt = (z, t)  # what is known of it: where it was when it was stopped
        if was == LOST and self.lost_z[i] == self.lost_z[i]:  # stopped while out of contact: where last seen
            zt = (float(self.lost_z[i]), float(self.lost_seen_t[i]))
            seen = (f"last known at z {zt[0]:.2f} m at {zt[1]:.1f} s, heard again at {t:.1f} s locked on the "
                    f"ground (z {z:.2f} m)")
            fate, fell = ((Fate.FELL, f"it fell and crashed while out of contact: {seen}") if crashed else
                          (Fate.UNKNOWN, f"{seen}: it landed or fell meanwhile"))
        elif z >= DOWN_Z_M or crashed:
            fate, fell = Fate.FELL, f"it fell{' and crashed' if crashed else ''} from z {z:.2f} m at {t:.1f} s"
        else:
            fate, fell = Fate.STOPPED, f"on the ground (z {z:.2f} m) at {t:.1f} s"
        self.fate_zt[i] = zt
        self.fate[i], self.fate_why[i] = fate, fell
        self.journal.event("watchdog", "stopped", f"motors stopped by its firmware while {was}, {fell} "
                           f"(supervisor locked): {why}", i)

    def lose(self, i: int, reason: str) -> None:
        """No word from drone i: it leaves the flock and the landing queue (a cylinder for the others). A drone on
        streamed set-points keeps its hold and its keep-alives until it is heard again (no blind handover: a
        notify that arrives without its land drops it); one on its HL commander (taking off, hovering) is told
        to land, which pre-empts nothing; one landing on HL lands on board."""
        s = self.state[i]
        if s not in (FLOCK, HOVER, TAKEOFF, QUEUED, LANDING):
            return
        z = float(self.est[i, 2])
        seen = float(self.est_t[i] - self.t_start) if self.est_t[i] > self.t_start else 0.0
        where = f"; last known at z {z:.2f} m at {seen:.2f} s"
        if self.streaming[i]:
            if s == LANDING or not np.isfinite(self.last_sent[i]).all():  # its handover is not confirmed yet
                self.last_sent[i] = self.est[i]
            self.journal.event("link", "hold", f"{reason} while {s}{where}: holding its set-point", i)
        elif s == LANDING:  # its HL land goes on on board; nobody waits for it
            self.journal.event("link", "lost", f"{reason} while landing{where}", i)
        else:
            self._send_land(i, self.m.spec.safety.land_duration_s, notify=False)
            self.land_t[i], self.land_T[i] = self.journal.t, self.m.spec.safety.land_duration_s
            self.journal.event("link", "land", f"{reason} while {s}{where}: told to land", i)
        self.state[i] = LOST
        self.lost_t[i] = self.journal.t
        self.lost_z[i], self.lost_seen_t[i] = z, seen

    def land_drone(self, i: int, reason: str, kind: str = "land") -> None:
        """Hand over to the high-level commander: notify-setpoint-stop immediately followed by land, for a drone
        that may be on streamed set-points; the land alone for one on its HL commander."""
        if self.state[i] not in AIRBORNE_STATES or self.state[i] == LANDING:
            return
        duration = self.m.spec.safety.land_duration_s if kind != "timeline" else self.land_duration
        self._send_land(i, duration, notify=bool(self.streaming[i]))
        self.state[i] = LANDING
        self._handovers[i] = 0
        self.land_t[i], self.land_T[i] = self.journal.t, duration
        z = self.est_smooth[i, 2] if np.isfinite(self.est_smooth[i, 2]) else self.est[i, 2]
        self.land_z[i] = z if np.isfinite(z) else 0.0
        self._plan_down[i] = 0.0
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
        z, t = float(self.est[i, 2]), self.journal.t
        self.fate_zt[i] = (z, t)
        if self.state[i] == LOST:
            self.fate[i], self.fate_why[i] = Fate.UNKNOWN, f"emergency-stopped at {t:.1f} s while out of contact " \
                                                           f"(last known z {z:.2f} m)"
        elif z >= DOWN_Z_M:
            self.fate[i], self.fate_why[i] = Fate.FELL, f"emergency-stopped at z {z:.2f} m at {t:.1f} s"
        else:
            self.fate[i], self.fate_why[i] = Fate.STOPPED, f"emergency-stopped on the ground (z {z:.2f} m) at {t:.1f} s"
        self.state[i] = ESTOP
        self.streaming[i] = False
        self.journal.event("estop", "emergency_stop", reason, i)

    def estop_airborne(self, reason: str) -> None:
        for i in range(self.n):
            if self.state[i] in AIRBORNE_STATES:
                self.estop_drone(i, reason)

    # ------------------------------------------------------------------ the end
    def stream(self, idx: np.ndarray, xyz: np.ndarray) -> None:
        """Every set-point of the flock and of held drones goes out here: streamed (a drone sent one holds the
        streaming priority from now on), or as a high-level go_to (`radio.setpoints: go_to`), which leaves every
        drone on its HL commander: nothing to hand over, and a silent drone holds where its last move ends."""
        cfg = self.m.spec.radio
        if cfg.setpoints == "go_to":
            go_tos = getattr(self.radio, "go_tos", None)  # the mock takes a tick's moves in one call
            if go_tos is not None:
                go_tos(idx, xyz, cfg.go_to_s)
                return
            for k, i in enumerate(np.asarray(idx).tolist()):
                self.radio.go_to(i, xyz[k], cfg.go_to_s)
            return
        self.radio.send_positions(idx, xyz)
        self.streaming[idx] = True

    def landings(self, t: float) -> None:
        """The tick's landing step: the queue goes down column by column, then lost drones are seen to."""
        self.release_landings()
        self.hand_over_lost(t)

    def hand_over_lost(self, t: float) -> None:
        """Once no other drone is left in the air, a lost drone still on streamed set-points gets one blind
        handover (notify-setpoint-stop and land, LAND_COPIES times): if its uplink works it lands on board; the
        flight waits a land's duration for word of it (`cfflock.flight.ending`), sending keep-alives."""
        if LOST not in self.state or any(s in AIRBORNE_STATES and s != LOST for s in self.state):
            return
        for i in np.flatnonzero(self._masks()["lost"] & self.streaming & ~np.isfinite(self.blind_t)).tolist():
            self._send_land(i, self.m.spec.safety.land_duration_s, notify=True)
            self.blind_t[i] = t
            self.land_t[i], self.land_T[i] = t, self.m.spec.safety.land_duration_s
            self.journal.note(3, f"{self.ids[i]}: still lost when every other drone is down; blind handover "
                                 f"(notify-setpoint-stop and land)")
