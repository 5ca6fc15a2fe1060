"""The mock radio's batched heap entries (cfflock/sim/batches.py) give the flights one entry per command and
per packet gave: a reference radio that puts every item into an entry of its own flies the same runs bit for
bit, with jitter, loss, latency and faults."""

from __future__ import annotations

import heapq
from pathlib import Path

import numpy as np
import pytest

from cfflock.clock import SimClock
from cfflock.flight.session import RunOptions, run_mission
from cfflock.mission import load_mission
from cfflock.radio.base import EstimateBatch
from cfflock.sim.batches import POSITION, Commands, Packets
from cfflock.sim.faults import parse_fault_option
from cfflock.sim.radio import MockRadio

ROOT = Path(__file__).resolve().parents[1]
_SCHEDULE = MockRadio._schedule


class OneByOne(MockRadio):
    """Every command and every packet in a heap entry of its own: the mock before the batches."""

    def _entry(self, now: float, t_min: float) -> Commands:
        b = Commands(t_min)
        heapq.heappush(self._events, (t_min, self._seq, b))
        self._open = None
        return b

    def _schedule(self, i, fn, lossy=False, kind=2, xyz=None):  # type: ignore[no-untyped-def]
        self._open = None
        _SCHEDULE(self, i, fn, lossy, kind, xyz)
        self._open = None

    def _send_drawn(self, idx: np.ndarray, xyz: np.ndarray | None, kind: int = POSITION) -> None:
        for k, i in enumerate(idx):
            if kind == POSITION:
                self.send_position(int(i), xyz[k], 0.0)
            else:
                self.keepalive(int(i))

    def go_tos(self, idx: np.ndarray, xyz: np.ndarray, duration_s: float) -> None:
        for k, i in enumerate(np.asarray(idx).tolist()):
            self.go_to(i, xyz[k], duration_s)

    def _push_packets(self, b: EstimateBatch, seq: np.ndarray) -> None:
        for k in range(len(b)):
            one = EstimateBatch(b.drone[k:k + 1], b.t_recv[k:k + 1], b.t_drone[k:k + 1], b.pos[k:k + 1],
                                b.vbat[k:k + 1], b.supervisor[k:k + 1])
            p = Packets(one, seq[k:k + 1])
            heapq.heappush(self._inbox, (*p.key(), p))


def _fly(m, one_by_one, faults, monkeypatch):
    with monkeypatch.context() as mp:
        if one_by_one:
            for name in ("_entry", "_schedule", "_send_drawn", "go_tos", "_push_packets"):
                mp.setattr(MockRadio, name, getattr(OneByOne, name))
        r = run_mission(m, RunOptions(log_dir=None, faults=[parse_fault_option(f) for f in faults or []],
                                      observers=[last := _LastTruth()]))
    out = r.to_json()
    for k in ("wall_time_s", "realtime_factor", "log"):
        out.pop(k, None)
    return out, last.truth


class _LastTruth:
    truth = None

    def on_start(self, t_start: float) -> None:
        pass

    def on_tick(self, rec) -> None:  # type: ignore[no-untyped-def]
        self.truth = rec.truth.copy()


@pytest.mark.parametrize("name, drones, overrides, faults", [
    ("swarm.yaml", 30, {}, None),  # jitter 10 ms, no loss
    ("swarm.yaml", 30, {"sim.loss": 0.05, "sim.latency.jitter_s": 0.03}, None),
    ("hover9.yaml", None, {}, ["link_drop@20:cf03:duration=0.5", "latency_spike@30:cf05"]),
    ("hover9.yaml", None, {"sim.loss": 0.05}, None),  # the flock's go_to moves, batched and planned together
    ("paper_obs3.yaml", 9, {"sim.latency.jitter_s": 0.004, "sim.latency.setpoint_s": 0.0}, None),
])
def test_batched_entries_fly_the_one_by_one_flights(name, drones, overrides, faults, monkeypatch):
    m = load_mission(ROOT / "missions" / name, drones=drones, overrides=overrides or None)
    # a short route: take-off, flock, a target move (hover9: the faults at 20 s and 30 s), land
    cut = 32.0 if name == "hover9.yaml" else 25.0
    tl = [e.model_dump() for e in m.spec.timeline]
    m = load_mission(ROOT / "missions" / name, drones=drones,
                     overrides={**overrides, "timeline": [e for e in tl if e["t"] <= cut] +
                                [{"t": cut + 1.0, "action": "metrics_stop"},
                                 {"t": cut + 1.0, "action": "land", "duration": 4.0}]})
    got, got_pos = _fly(m, False, faults, monkeypatch)
    want, want_pos = _fly(m, True, faults, monkeypatch)
    assert got == want
    np.testing.assert_array_equal(got_pos, want_pos)
    assert got["outcome"] in ("completed", "aborted")


def test_the_drawn_ahead_link_stream_is_the_call_by_call_stream():
    m = load_mission(ROOT / "missions" / "hover9.yaml")
    radio = MockRadio(m, SimClock())
    seq = np.random.SeedSequence(m.seed).spawn(2)[1]
    ref = np.random.default_rng(seq)
    for k in (1, 3, 1, 5000, 2, 4096, 1):
        got = [radio._double()] if k == 1 else radio._doubles(k).tolist()
        want = [ref.random()] if k == 1 else ref.random(k).tolist()
        assert got == want
    assert 0.0 + 0.01 * radio._double() == ref.uniform(0.0, 0.01)
