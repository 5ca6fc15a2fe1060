"""Before take-off: open every link, run the go/no-go table, and take each drone's starting estimate."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from cfflock.clock import Clock
from cfflock.flight.fleet_state import FleetState
from cfflock.flight.journal import Journal
from cfflock.mission import Mission
from cfflock.radio.base import LinkState, Radio
from cfflock.safety.layer import SafetyLayer

PREFLIGHT_LISTEN_S = 0.5


def run_preflight(mission: Mission, radio: Radio, clock: Clock, fleet: FleetState, safety: SafetyLayer,
                  journal: Journal, on_report: Callable[[Any], None] | None = None) -> tuple[str | None, Any]:
    """Returns (a no-go reason or None, the go/no-go report or None if the links did not come up)."""
    ids = fleet.ids
    deadline = mission.spec.radio.connect_timeout_s
    links = radio.open(deadline)
    bad = [info.detail if ids[i] in info.detail  # the radio already named the drone and its URI
           else f"{ids[i]} ({mission.drones[i].uri}): {info.state.value} {info.detail}".strip()
           for i, info in links.items() if info.state is not LinkState.UP]
    if bad:
        return "link not up: " + "; ".join(bad), None
    from cfflock.radio.preflight import preflight

    report = preflight(radio, mission, clock, mission.spec.radio.estimator_timeout_s + 2.0)
    journal.note(2 if report.go else 4, "preflight: " + (report.reason or "go"), t=0.0)
    if on_report is not None:
        on_report(report)
    if not report.go:
        return report.reason, report
    # Listen for PREFLIGHT_LISTEN_S and judge each drone on the median of what it sent, so one
    # positioning outlier does not ground the fleet.
    t0 = clock.now()
    t_end = t0 + min(deadline, 5.0)
    samples: list[list[np.ndarray]] = [[] for _ in range(fleet.n)]
    while clock.now() < t_end:
        for e in radio.poll():
            samples[e.drone].append(e.pos)
            fleet.vbat[e.drone], fleet.sup[e.drone] = e.vbat, e.supervisor
            fleet.est_t[e.drone] = e.t_recv
        if all(samples) and clock.now() - t0 >= PREFLIGHT_LISTEN_S:
            break
        clock.sleep_until(clock.now() + 0.01)
    missing = [ids[i] for i in range(fleet.n) if not samples[i]]
    if missing:
        return "no estimate from " + ", ".join(missing), report
    for i in range(fleet.n):
        fleet.est[i] = np.median(np.array(samples[i]), axis=0)
    return safety.preflight(fleet.est, fleet.vbat, fleet.sup, ids), report
