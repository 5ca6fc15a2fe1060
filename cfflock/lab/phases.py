"""The flights a fault case flies: hover9 or paper_obs3 cut to the phase the fault hits (cfflock.lab.matrix).

A case needs its phase, not the mission's whole route: each timeline ends a few seconds after the fault, so a
case runs in about half a second and the whole matrix (scripts/fault_matrix.py) in minutes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
HOVER9 = ROOT / "missions" / "hover9.yaml"
OBS3 = ROOT / "missions" / "paper_obs3.yaml"


def hover9_timeline(land_at: float = 22.0, move_at: float | None = 12.0) -> list[dict[str, Any]]:
    """hover9 cut to one phase: take off, flock on (0, 0, 1.4), move to (0, 1, 1.4) at `move_at` (or never),
    land at `land_at`."""
    tl: list[dict[str, Any]] = [
        {"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 3.0},
        {"t": 4.0, "action": "enable_controller"},
        {"t": 4.0, "action": "set_target", "target": [0.0, 0.0, 1.4]},
        {"t": 6.0, "action": "metrics_start"},
    ]
    if move_at is not None:
        tl.append({"t": move_at, "action": "set_target", "target": [0.0, 1.0, 1.4]})
    return tl + [{"t": land_at, "action": "metrics_stop"}, {"t": land_at, "action": "land", "duration": 3.0}]


HOVER9_TIMELINE = hover9_timeline()
OBS3_TIMELINE = [
    {"t": 0.0, "action": "takeoff", "height": 2.0, "duration": 4.0},
    {"t": 5.0, "action": "goto_start", "duration": 2.5},
    {"t": 8.0, "action": "enable_controller"},
    {"t": 9.0, "action": "set_target", "target": [0.0, 5.0, 2.0]},
    {"t": 12.0, "action": "metrics_start"},
    {"t": 19.0, "action": "metrics_stop"},
    {"t": 19.0, "action": "land", "duration": 4.0},
]


@dataclass(frozen=True)
class Phase:
    name: str
    mission: Path
    t: float
    drone: str
    drones: int | None
    timeline: list[dict[str, Any]]
    second: str = "cf04"  # the second drone of a two-fault case (a neighbour of `drone`)
    events: bool = True  # the per-drone faults' own events are promised (not while the flock lands)
    controller: bool = True  # the controller runs at `t` (not during the take-off nor the landing)


#: Each phase: mission, the time the fault starts, the drone it hits, and a timeline cut to that phase. Every
#: fault ends within 3 s (the longest: a freeze, outliers, packet loss, the 3 s hang); each phase lands
#: 6 s after its fault starts (the landing phase: 1 s before), so its rule has fired and its drone is judged
PHASES = {
    # hover9: flocking on the start target (no target move)
    "hover": Phase("hover", HOVER9, 8.0, "cf05", None, hover9_timeline(14.0, None)),
    # hover9: 1 s into the move to (0, 1, 1.4)
    "transit": Phase("transit", HOVER9, 9.0, "cf02", None, hover9_timeline(15.0, 8.0), second="cf03"),
    # paper_obs3 with 4 drones heading for (0, 5, 2): the flock passes the obstacle at (0, 3) at 12-15 s
    "obstacles": Phase("obstacles", OBS3, 12.5, "cf01", 4, OBS3_TIMELINE, second="cf02"),
    # hover9, 1 s into the 3 s take-off (about 0.4 m up)
    "takeoff": Phase("takeoff", HOVER9, 1.0, "cf05", None, hover9_timeline(7.0, None), controller=False),
    # hover9, 1 s after the land event: the first wave descends, the others wait in the queue. A drone's
    # own event depends on where in the queue the fault finds it (queued: judged; descending on its HL land:
    # a landing drone's link is still watched, nothing else), so only the flock-wide events are promised
    "landing": Phase("landing", HOVER9, 11.0, "cf05", None, hover9_timeline(10.0, None), events=False,
                     controller=False),
}
