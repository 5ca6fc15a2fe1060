"""The radio seam's batched estimates: what the flight loop ingests every tick."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cfflock.clock import SimClock
from cfflock.flight.observers import Observer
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


class DoublingRadio:
    """A radio that delivers every packet twice, the second copy 1 mm away (wraps any radio)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.last: np.ndarray | None = None

    def __getattr__(self, name):  # every other call goes to the wrapped radio
        return getattr(self.inner, name)

    def poll_batch(self) -> EstimateBatch:
        b = self.inner.poll_batch()
        if not len(b):
            return b
        late = EstimateBatch(b.drone, b.t_recv, b.t_drone, b.pos + [0.001, 0.0, 0.0], b.vbat, b.supervisor)
        self.last = late.pos.copy()
        return EstimateBatch.concat([b, late])


class LastEstimates(Observer):
    est: np.ndarray | None = None

    def on_tick(self, rec) -> None:
        if len(rec.estimates):
            self.est = rec.est.copy()


def test_ingest_keeps_the_last_packet_of_a_drone_seen_twice():
    from cfflock.flight.session import RunOptions, run_mission

    m = load_mission(MISSIONS / "paper_obs0.yaml", drones=4)
    clock = SimClock()
    radio = DoublingRadio(MockRadio(m, clock))
    seen = LastEstimates()
    res = run_mission(m, RunOptions(log_dir=None, radio=radio, clock=clock, observers=[seen]))
    assert res.outcome == "completed"
    assert len(seen.est) == 4
    np.testing.assert_array_equal(seen.est, radio.last)  # the second copy of each drone's packet was kept
