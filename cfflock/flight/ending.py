"""When a flight is over, and what its end says about every drone.

A flight is over when no drone is left in the air that the ground station flies or waits for: every drone
is on the ground (landed, stopped by its firmware, never took off) or lost for longer than
`LOST_GRACE_S` (by then its firmware has stopped it: the commander watchdog cuts the motors 2 s after the
last set-point, the emergency-stop watchdog 1 s after the last keep-alive). It is not the timeline's land
event that ends a flight: after a flock-wide safety landing, or single landings that took every drone
down, idling on to that event only floods the log. A flight that cannot land everyone ends at `deadline`.

Every drone that does not end `landed` leaves a journal event naming it with its reason (`account`): most
come from where the ground station learnt it (lost, stopped by its firmware, take-off not confirmed); what
is left (a drone still in the air at the deadline, one that never took off) is named here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from cfflock.flight.fleet_state import FleetState
from cfflock.flight.journal import Journal
from cfflock.flight.result import judge
from cfflock.mission import Mission
from cfflock.vocab import AIRBORNE_STATES, ESTOP, GROUND, LANDED, LOST, Fate, Phase

LOST_GRACE_S = 2.5  # a lost drone is waited for this long: heard again, it is landed; else it is down


def over(fleet: FleetState, journal: Journal, t: float) -> bool:
    """No drone left to fly or wait for, and the flight has begun (a take-off, a landing or an abort)."""
    if fleet.in_the_air():
        return False
    if not (fleet.flown.any() or fleet.landing_all or journal.phase == Phase.ABORTED):
        return False  # before the take-off every drone is on the ground too
    # a lost drone is waited for: LOST_GRACE_S, and a land's duration after the last land it was sent (told to
    # land when it went silent, or its blind handover once everyone else is down: `hand_over_lost`)
    for i, s in enumerate(fleet.state):
        if s != LOST:
            continue
        if fleet.streaming[i] and not fleet.blind_t[i] < float("inf"):
            return False  # still held on streamed set-points; the blind handover comes first
        since = max(fleet.lost_t[i], fleet.land_t[i] + fleet.land_T[i] if fleet.land_t[i] < float("inf") else 0.0)
        if t - since < LOST_GRACE_S:
            return False
    return True


def check(mission: Mission, fleet: FleetState, journal: Journal, t: float) -> tuple[bool, bool]:
    """(over, timed out) at mission time `t`."""
    if over(fleet, journal, t):
        return True, False
    late = t > deadline(mission, fleet)
    return late, late


def land_event(mission: Mission) -> str:
    """The timeline's land event, as the verdict of a flight that ended before it names it."""
    lands = [ev.t for ev in mission.timeline if ev.action == "land"]
    return f"the land event at {lands[0]:g} s" if lands else "a land event (the timeline has none)"


def deadline(mission: Mission, fleet: FleetState) -> float:
    """Mission time after which a landing that has not brought everyone down is given up."""
    waves = max(4.0, float(mission.n))  # room for staggered landing waves: a column may hold many drones
    return mission.end_time + 15.0 + waves * max(mission.spec.safety.land_duration_s, fleet.land_duration)


def account(fleet: FleetState, journal: Journal, timed_out: bool, no_go: str | None = None) -> None:
    """An event for every drone that does not end `landed` and has none yet (see the module docstring)."""
    named = {e["drone"] for e in journal.events}
    for i, s in enumerate(fleet.state):
        name = fleet.ids[i]
        if s == LANDED:
            continue
        if timed_out and s in AIRBORNE_STATES and s != LOST:
            journal.event("timeout", "none", f"still {s} when the landing timed out", i)
        elif name in named:
            continue
        elif s == GROUND:
            why = f"preflight no-go: {no_go}" if no_go else "the flight ended before its take-off"
            journal.event("takeoff", "stay_on_ground", f"never took off: {why}", i)
        elif s == LOST:
            journal.event("link", "lost", "lost when the flight ended (no packet since)", i)
        elif s == ESTOP:
            journal.event("watchdog", "stopped", "stopped by its firmware (supervisor locked)", i)


def verdict(mission: Mission, fleet: FleetState, journal: Journal, timed_out: bool, ended: str | None,
            abort: str | None, land_event_run: bool) -> tuple[str, str, list[dict[str, Any]]]:
    """(outcome, reason, fates) of a flight whose loop has stopped, and its last `/phase`: drones still in the
    air are stopped on purpose first (`stop_airborne`), every drone not landed gets its event (`account`)."""
    stop_airborne(fleet)
    account(fleet, journal, timed_out)
    early = None if land_event_run or fleet.landing_all else land_event(mission)
    fs = fates(fleet)
    outcome, why = judge(journal.events, fs, abort, early, ended)
    end_phase(fleet, journal, timed_out)
    return outcome, why, fs


def end_phase(fleet: FleetState, journal: Journal, timed_out: bool) -> None:
    """The last `/phase`: landed (with who is lost or stopped) or, when the landing timed out, aborted."""
    if timed_out:
        journal.set_phase(Phase.ABORTED, "landing timed out: " + fleet.not_down())
        return
    count: dict[str, int] = {}
    for s in fleet.state:
        count[str(s)] = count.get(str(s), 0) + 1
    journal.set_phase(Phase.LANDED, "every drone on the ground or lost: "
                      + ", ".join(f"{k} {v}" for k, v in sorted(count.items())))


def fates(fleet: FleetState) -> list[dict[str, Any]]:
    """What is known of every drone at the end, on evidence (cfflock.vocab.Fate), with its last known height
    and the mission time of that estimate: the verdict's input and the summary's per-drone record."""
    out = []
    for i, s in enumerate(fleet.state):
        seen = float(fleet.est_t[i] - fleet.t_start) if fleet.est_t[i] > fleet.t_start else None
        z = float(fleet.est[i, 2]) if seen is not None else None
        why = ""
        if s == LANDED:
            fate = Fate.LANDED if fleet.seen_flying[i] else Fate.GROUND
            why = "" if fleet.seen_flying[i] else "on the ground all along (never seen flying)"
        elif s == GROUND:
            fate = Fate.GROUND
        elif s == ESTOP:
            fate, why = fleet.fate[i] or Fate.UNKNOWN, fleet.fate_why[i]
            if fleet.fate_zt[i] is not None:
                z, seen = fleet.fate_zt[i]
        elif s == LOST:
            fate = Fate.UNKNOWN
            seen = None if fleet.lost_seen_t[i] != fleet.lost_seen_t[i] else float(fleet.lost_seen_t[i])
            z = None if fleet.lost_z[i] != fleet.lost_z[i] else float(fleet.lost_z[i])
            why = f"lost at {fleet.lost_t[i]:.1f} s" + ("" if z is None or seen is None else
                                                        f", last known z {z:.2f} m at {seen:.1f} s") + ", no word since"
        else:  # still in the air: the landing timed out (the loop emergency-stops such drones before it closes)
            fate, why = Fate.UNKNOWN, f"still {s} at the end"
        out.append({"drone": fleet.ids[i], "state": str(s), "fate": str(fate),
                    "z": None if z is None else round(z, 3), "t": None if seen is None else round(seen, 3),
                    "why": why})
    return out


#: after the loop itself failed, the drones it told to land are watched for this long past a land's duration
LAND_OUT_S = 10.0


def land_out(steps: Sequence[tuple[str, Callable[[float], None]]], clock: Any, period: float, fleet: FleetState,
             journal: Journal, t_start: float) -> None:
    """The loop failed and every airborne drone was told to land: keep hearing them, keep the landing queue,
    the holds and the keep-alives going until they are down (or lost), as a plain schedule of `steps` each
    guarded on its own, so one broken part never stops the keep-alives. Closing the links now would cut the
    motors of drones still in the air; stopping the keep-alives would let the dead-man switch drop them."""
    t_end = journal.t + fleet.land_duration + LAND_OUT_S
    k = 0
    while journal.t < t_end and fleet.in_the_air():
        clock.sleep_until(t_start + (int((journal.t + 1e-9) / period) + 1) * period)
        t = journal.t = clock.now() - t_start
        for _, step in steps:
            try:
                step(t)
            except Exception as exc:  # noqa: BLE001 - see the docstring
                k += 1
                if k <= 3:
                    journal.note(4, f"while landing after the loop failed: {type(exc).__name__}: {exc}")


def stop_airborne(fleet: FleetState) -> None:
    """Drones still in the air when the ground station stops (a landing that timed out, a failed landing) are
    emergency-stopped on purpose, and the event says so: their links are about to be closed, which cuts the
    motors anyway (cflib's close_link), and a drone left flying unwatched is worse."""
    for i in fleet.in_the_air():
        fleet.estop_drone(i, "still in the air when the ground station stops: emergency stop before its link is "
                             "closed")
