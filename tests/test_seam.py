"""The radio seam's batched estimates: what the flight loop ingests every tick."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cfflock.clock import SimClock
from cfflock.mission import load_mission
from cfflock.radio.base import Estimate, EstimateBatch
from cfflock.sim.radio import MockRadio

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _est(i, t, x, var=None):
    return Estimate(i, t, t - 0.01, np.array([x, 0.0, 1.0]), 0.0, 3.9 - i * 0.1, 8 + i, var)


def test_batch_round_trips_estimates_in_arrival_order():
    ests = [_est(2, 0.1, 1.0), _est(0, 0.1, 2.0, np.array([1e-3, 2e-3, 3e-3])), _est(2, 0.12, 3.0)]
    b = EstimateBatch.of(ests)
    assert len(b) == 3 and b.drone.tolist() == [2, 0, 2]
    assert b.pos[:, 0].tolist() == [1.0, 2.0, 3.0] and b.supervisor.tolist() == [10, 8, 10]
    assert np.isnan(b.var[0]).all() and b.var[1].tolist() == [1e-3, 2e-3, 3e-3]
    back = b.estimates()
    assert [e.drone for e in back] == [2, 0, 2] and back[0].var is None and back[1].var[2] == 3e-3
    assert [e.t_recv for e in back] == [0.1, 0.1, 0.12] and back[2].vbat == ests[2].vbat
    c = EstimateBatch.concat([b, EstimateBatch.of([_est(1, 0.2, 4.0)])])
    assert c.drone.tolist() == [2, 0, 2, 1] and np.isnan(c.var[3]).all()
    assert len(EstimateBatch.concat([])) == 0


def test_mock_batch_equals_its_per_packet_poll():
    m = load_mission(MISSIONS / "paper_obs3.yaml", drones=4)
    got = []
    for use_batch in (True, False):
        clock = SimClock()
        radio = MockRadio(m, clock, seed=3)
        radio.open(1.0)
        rows = []
        for k in range(1, 30):
            clock.sleep_until(0.02 * k)
            b = radio.poll_batch() if use_batch else EstimateBatch.of(radio.poll())
            rows.append((b.drone.tolist(), b.t_recv.tolist(), b.pos.tolist(), b.vbat.tolist(), b.supervisor.tolist()))
        got.append(rows)
    assert got[0] == got[1]
    assert sum(len(r[0]) for r in got[0]) >= 4 * 28  # one packet per drone and log period arrived


def test_ingest_keeps_the_last_packet_of_a_drone_seen_twice(monkeypatch):
    from cfflock.flight.session import RunOptions, run_mission

    m = load_mission(MISSIONS / "paper_obs0.yaml", drones=4)
    seen = {}
    real = MockRadio.poll_batch

    def doubled(self):  # every packet arrives twice: the second copy, 1 mm away, must be the one kept
        b = real(self)
        if not len(b):
            return b
        late = EstimateBatch(b.drone, b.t_recv, b.t_drone, b.pos + [0.001, 0.0, 0.0], b.vbat, b.supervisor)
        seen["last"] = late.pos.copy()
        return EstimateBatch.concat([b, late])

    monkeypatch.setattr(MockRadio, "poll_batch", doubled)
    from cfflock.flight import loop as loop_mod

    grabbed = {}
    orig = loop_mod.FlightLoop._ingest

    def spy(self, b):
        orig(self, b)
        if len(b):
            grabbed["est"] = self.est.copy()

    monkeypatch.setattr(loop_mod.FlightLoop, "_ingest", spy)
    res = run_mission(m, RunOptions(log_dir=None))
    assert res.outcome == "completed"
    np.testing.assert_array_equal(grabbed["est"], seen["last"])
