"""Where a simulation tick's time goes: wall time per tick in each named step of the loop, and at 1000 drones
each rewritten all-pairs part against its all-pairs reference on inputs from the same flight.

Run: python benchmarks/tick_split.py [DRONES] [--refs]   (paper_obs3 up to 30 drones, missions/swarm.yaml
                                                         above; no recorder; ~5 s at 9 drones, ~3 min at 1000)

The steps are the loop's own (`FlightLoop.steps`, timed by `RunOptions(time_steps=True)`), in tick order
and exclusive: together they are the tick. "observers" is the rest of the tick's wall time: the metrics
window and the whole-flight truth (`FlightTruth`, the closest airborne pair every tick). Below them, parts
measured inside a step through the run's public seams: the controller (a timing wrapper around the
mission's controller, inside `control`) and the mock radio's calls (a timing proxy; `truth` is inside
`measure`, the rest is spread over the steps). Each wrapper adds ≈ 0.3 µs per call.

`--refs` (and `benchmarks/sim.py`, at 1000 drones) also times, on a flocking tick's ground truth and a
landing tick's queue captured from the same flight, each part that replaced an all-pairs computation against
the all-pairs reference the tests hold it to (bit for bit): the closest airborne pair, the landing column
test, keep-apart, the landing-spot search; and the batched mock radio against one heap entry per command and
packet over the flight's first 12 s.
"""

from __future__ import annotations

import collections
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from cfflock.clock import SimClock  # noqa: E402
from cfflock.flight.control import mission_controller  # noqa: E402
from cfflock.flight.observers import Observer, TickRecord  # noqa: E402
from cfflock.flight.session import RunOptions, wire  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402
from cfflock.sim.radio import MockRadio  # noqa: E402

RADIO_CALLS = ("poll_batch", "send_positions", "send_position", "truth", "keepalive", "keepalives", "link")


class StepTimes(Observer):
    def __init__(self, acc: collections.Counter[str]) -> None:
        self.acc = acc

    def on_tick(self, rec: TickRecord) -> None:
        for name, s in (rec.step_s or {}).items():
            self.acc[name] += s
        self.acc["(tick)"] += rec.duration


class TimedRadio:
    """Delegates to a radio, timing the calls the loop makes every tick."""

    def __init__(self, inner: Any, acc: collections.Counter[str]) -> None:
        self._inner = inner
        for name in RADIO_CALLS:
            setattr(self, name, _timed(getattr(inner, name), acc, "radio." + name))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def _timed(f: Any, acc: collections.Counter[str], label: str) -> Any:
    def timed(*a: Any, **k: Any) -> Any:
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.perf_counter() - t

    return timed


class Capture(Observer):
    """Inputs of the all-pairs parts at one flocking tick and one landing tick (see the module docstring)."""

    def __init__(self, fleet: Any, t_flock: float) -> None:
        self.fleet, self.t_flock = fleet, t_flock
        self.flock: np.ndarray | None = None
        self.queue: dict[str, Any] | None = None

    def on_tick(self, rec: TickRecord) -> None:
        if self.flock is None and rec.t >= self.t_flock and rec.truth is not None:
            self.flock = rec.truth.copy()
        states = rec.states
        if self.queue is None and sum(s == "queued" for s in states) > len(states) // 2 and "landing" in states:
            f = self.fleet
            m = f._masks()
            pos = f.est_smooth.copy()
            landing = m["landing"].copy()
            near = landing & (pos[:, 2] < 0.35)
            self.queue = dict(pos=pos, waiting=m["queued"].copy(), landing=landing, lost=m["lost"].copy(),
                              airborne=m["airborne"] & ~near & ~m["lost"],
                              grounded=pos[m["final"] | landing | m["lost"], :2], prefer=f._spot.copy(),
                              est=f.est.copy(), hold=f.last_sent.copy(), bounds=(
                                  f.m.fence_min[:2] + f.m.spec.geofence.margin,
                                  f.m.fence_max[:2] - f.m.spec.geofence.margin))


def mission_for(n: int) -> Any:
    name = "paper_obs3" if n <= 30 else "swarm"
    return load_mission(ROOT / f"missions/{name}.yaml", drones=n)


def fly(m: Any, steps: collections.Counter[str], parts: collections.Counter[str],
        capture_at: float | None = None) -> tuple[Any, float, Capture | None]:
    clock = SimClock()
    opts = RunOptions(log_dir=None, time_steps=True, observers=[StepTimes(steps)], clock=clock,
                      radio=TimedRadio(MockRadio(m, clock), parts),
                      controller=_timed(mission_controller(m), parts, "controller"))
    run = wire(m, opts)
    cap = None
    if capture_at is not None:
        cap = Capture(run.loop.fleet, capture_at)
        run.loop.observers.append(cap)
    t0 = time.perf_counter()
    r = run.loop.run()
    return r, time.perf_counter() - t0, cap


def _best(f: Any, reps: int) -> tuple[float, Any]:
    best, out = math.inf, None
    for _ in range(reps):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def references(cap: Capture, m: Any) -> list[tuple[str, float, float, bool]]:
    """(part, fast s, all-pairs s, same answer) on the captured inputs."""
    from landing_reference import landing_spots_all_pairs
    from test_landing import _ref_may_descend
    from test_metrics import _closest_pair_reference

    import cfflock.landing as landing
    from cfflock.metrics import closest_pair

    out = []
    p = cap.flock
    assert p is not None and cap.queue is not None
    air = p[:, 2] > 0.3
    ref_t, ref = _best(lambda: _closest_pair_reference(p, air), 3)
    fast_t, fast = _best(lambda: closest_pair(p, air), 20)
    out.append(("closest airborne pair (truth)", fast_t, ref_t, fast == ref))
    q = cap.queue
    w, a = q["waiting"], q["airborne"]
    ref_t, ref = _best(lambda: _ref_may_descend(q["pos"], w, a), 3)
    fast_t, fast = _best(lambda: landing.may_descend(q["pos"], w, a), 20)
    out.append(("landing column test (may_descend)", fast_t, ref_t, bool((fast == ref).all())))
    fast_t, fast = _best(lambda: landing.keep_apart(q["est"], q["hold"], w, a), 20)
    dense = landing.DENSE_MAX
    landing.DENSE_MAX = 10**9
    try:
        ref_t, ref = _best(lambda: landing.keep_apart(q["est"], q["hold"], w, a), 3)
    finally:
        landing.DENSE_MAX = dense
    out.append(("keep-apart of queued drones", fast_t, ref_t, bool(np.array_equal(fast, ref))))
    kw = dict(descending=q["landing"], bounds=q["bounds"], prefer=np.where(w[:, None], q["prefer"], np.nan),
              everywhere=q["lost"])
    landing_spots_all_pairs(q["pos"], w, q["grounded"], a, **kw)  # compile the reference first
    ref_t, ref = _best(lambda: landing_spots_all_pairs(q["pos"], w, q["grounded"], a, **kw), 2)
    fast_t, fast = _best(lambda: landing.landing_spots(q["pos"], w, q["grounded"], a, **kw), 10)
    out.append(("landing-spot search", fast_t, ref_t, bool(np.array_equal(fast, ref, equal_nan=True))))
    out.append(radio_reference(m))
    return out


def radio_reference(m: Any) -> tuple[str, float, float, bool]:
    """The first 12 s of the flight with the batched mock and with one heap entry per item."""
    from test_mock_batches import OneByOne

    tl = [e.model_dump() for e in m.spec.timeline if e.t <= 10.0] + [{"t": 12.0, "action": "land", "duration": 4.0}]
    short = load_mission(m.path, drones=m.n, overrides={"timeline": tl})

    def flight(one_by_one: bool) -> tuple[float, Any]:
        saved = {k: getattr(MockRadio, k) for k in ("_entry", "_schedule", "_send_drawn", "_push_packets")}
        if one_by_one:
            for k in saved:
                setattr(MockRadio, k, getattr(OneByOne, k))
        try:
            clock = SimClock()
            run = wire(short, RunOptions(log_dir=None, clock=clock, radio=MockRadio(short, clock)))
            t = time.perf_counter()
            run.loop.run()
            return time.perf_counter() - t, run.radio.fleet.pos.copy()
        finally:
            for k, v in saved.items():
                setattr(MockRadio, k, v)

    fast_t, fast = flight(False)
    ref_t, ref = flight(True)
    return ("mock radio, take-off to flock (whole loop, 12 s)", fast_t, ref_t, bool(np.array_equal(fast, ref)))


def split_report(n: int, refs: bool = True) -> None:
    m = mission_for(n)
    steps: collections.Counter[str] = collections.Counter()
    parts: collections.Counter[str] = collections.Counter()
    r, total, cap = fly(m, steps, parts, capture_at=50.0 if refs else None)
    ticks = r.ticks
    print(f"\n{m.name}, {n} drones: {ticks} ticks, {total / ticks * 1e3:.2f} ms per tick (timed), "
          f"RTF {r.mission_time / total:.2f}, closest airborne pair {r.flight['flight_min_pair_m']} m")
    tick = steps.pop("(tick)")
    print(f"  {'step (exclusive, tick order)':34s} {'µs/tick':>9} {'share':>6}")
    for label, s in steps.items():
        print(f"  {label:34s} {s / ticks * 1e6:9.1f} {s / total:6.1%}")
    print(f"  {'observers (metrics, truth)':34s} {(total - tick) / ticks * 1e6:9.1f} {(total - tick) / total:6.1%}")
    print(f"  {'(whole tick)':34s} {total / ticks * 1e6:9.1f}")
    print("  inside the steps")
    for label, s in parts.most_common():
        print(f"    {label:32s} {s / ticks * 1e6:9.1f}")
    if refs and cap is not None and cap.queue is not None:
        print(f"  all-pairs references on this flight's inputs (flocking tick t = 50 s; landing tick: "
              f"{int(cap.queue['waiting'].sum())} queued)")
        print(f"    {'part':48s} {'fast ms':>9} {'all-pairs ms':>12} {'x faster':>8} {'same':>5}")
        for label, fast_t, ref_t, same in references(cap, m):
            print(f"    {label:48s} {fast_t * 1e3:9.3f} {ref_t * 1e3:12.3f} {ref_t / fast_t:8.1f} "
                  f"{'yes' if same else 'NO':>5}")


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 9
    m = mission_for(n)
    if n <= 30:
        fly(m, collections.Counter(), collections.Counter())  # warm-up (imports, caches)
    split_report(n, refs="--refs" in sys.argv)


if __name__ == "__main__":
    main()
