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

from cfflock.flight.fleet_state import FleetState
from cfflock.flight.journal import Journal
from cfflock.mission import Mission
from cfflock.vocab import AIRBORNE_STATES, ESTOP, GROUND, LANDED, LOST, Phase

LOST_GRACE_S = 2.5  # a lost drone is waited for this long: heard again, it is landed; else it is down


def over(fleet: FleetState, journal: Journal, t: float) -> bool:
    """No drone left to fly or wait for, and the flight has begun (a take-off, a landing or an abort)."""
    if fleet.in_the_air():
        return False
    if not (fleet.flown.any() or fleet.landing_all or journal.phase == Phase.ABORTED):
        return False  # before the take-off every drone is on the ground too
    return all(t - fleet.lost_t[i] >= LOST_GRACE_S for i, s in enumerate(fleet.state) if s == LOST)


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
