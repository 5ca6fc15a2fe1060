"""Issue 22, item 2: preflight refuses a drone whose converged estimate is not where the mission put it — a
swapped address or placement, or a wrong anchor position — which every other check lets through (a TDoA3
estimate that converged only says that packets arrive). Judged on the mock's estimates of its true drones."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cfflock.clock import SimClock
from cfflock.lab.phases import hover9_timeline
from cfflock.mission import load_mission
from cfflock.radio.preflight import preflight
from cfflock.sim.radio import MockRadio

HOVER9 = Path(__file__).resolve().parents[1] / "missions" / "hover9.yaml"


class Rewired:
    """The mock radio, but link i talks to the drone the mission calls `wire[i]`: two swapped addresses, as a
    lab meets them (or the drones put down in each other's places); `shift` moves every estimate (an anchor
    surveyed wrong)."""

    def __init__(self, inner: MockRadio, wire: dict[int, int], shift=(0.0, 0.0, 0.0)) -> None:
        self.inner, self.wire, self.shift = inner, wire, np.asarray(shift, float)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def poll(self):
        out = self.inner.poll()
        back = {v: k for k, v in self.wire.items()}
        for e in out:
            e.drone = back.get(e.drone, e.drone)
            e.pos = e.pos + self.shift
        return out


def _report(mission, **kw):
    clock = SimClock()
    radio = MockRadio(mission, clock)
    radio.open(1.0)
    return preflight(Rewired(radio, **kw), mission, clock, 4.0)


def test_a_fleet_where_the_mission_put_it_is_go_and_shows_how_far_off_each_is():
    m = load_mission(HOVER9)
    rep = _report(m, wire={})
    assert rep.go, rep.reason
    offs = [float(d.checks["placement"].value.split()[0]) for d in rep.drones]
    assert max(offs) < 0.2  # LPS noise (σ 0.1 m, AR(1) over 0.3 s, a bias) on the median of the newest estimates


def test_two_swapped_drones_are_named_together_and_nobody_takes_off():
    m = load_mission(HOVER9)
    rep = _report(m, wire={2: 3, 3: 2})  # cf03's link reaches the drone at cf04's place and back
    assert not rep.go
    bad = [d.id for d in rep.drones if not d.go]
    assert bad == ["cf03", "cf04"]
    assert "cf03 and cf04 look swapped: cf03 is estimated at cf04's initial position" in rep.reason
    assert rep.reason.count("look swapped") == 1


def test_a_wrong_anchor_grounds_every_drone_and_says_how_far_off():
    m = load_mission(HOVER9, overrides={"timeline": hover9_timeline(8.0, None)})
    rep = _report(m, wire={}, shift=(0.5, 0.0, 0.0))
    assert not rep.go and all(not d.go for d in rep.drones)
    assert "0.50 m from its initial position" in rep.drones[0].checks["placement"].reason
    # and a lab that knows its placement is loose can widen the bound, or switch the check off
    wide = load_mission(HOVER9, overrides={"safety.placement_m": 0.8})
    assert _report(wide, wire={}, shift=(0.5, 0.0, 0.0)).go
    off = load_mission(HOVER9, overrides={"safety.placement_m": None})
    rep = _report(off, wire={2: 3, 3: 2})
    assert rep.go and rep.drones[2].checks["placement"].ok is None
