"""Where a simulation tick's time goes: wall time per tick in each named step of the loop.

Run: python benchmarks/tick_split.py [DRONES]     (paper_obs3, seed 0, no recorder; ~5 s)

The steps are the loop's own (`FlightLoop.steps`, timed by `RunOptions(time_steps=True)`), in tick order
and exclusive: together they are the tick. Below them, parts measured inside a step through the run's
public seams: the controller (a timing wrapper around the mission's controller, inside `control`) and the
mock radio's calls (a timing proxy passed as `RunOptions.radio`; `truth` is inside `measure`, the rest is
spread over the steps). Each wrapper adds ≈ 0.3 µs per call.
"""

from __future__ import annotations

import collections
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cfflock.clock import SimClock  # noqa: E402
from cfflock.flight.control import mission_controller  # noqa: E402
from cfflock.flight.observers import Observer, TickRecord  # noqa: E402
from cfflock.flight.session import RunOptions, run_mission  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402
from cfflock.sim.radio import MockRadio  # noqa: E402

RADIO_CALLS = ("poll_batch", "send_positions", "send_position", "truth", "keepalive", "link")


class StepTimes(Observer):
    def __init__(self, acc: collections.Counter[str]) -> None:
        self.acc = acc

    def on_tick(self, rec: TickRecord) -> None:
        for name, s in (rec.step_s or {}).items():
            self.acc[name] += s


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


def fly(m: Any, steps: collections.Counter[str], parts: collections.Counter[str]) -> tuple[Any, float]:
    clock = SimClock()
    opts = RunOptions(log_dir=None, time_steps=True, observers=[StepTimes(steps)], clock=clock,
                      radio=TimedRadio(MockRadio(m, clock), parts),
                      controller=_timed(mission_controller(m), parts, "controller"))
    t0 = time.perf_counter()
    r = run_mission(m, opts)
    return r, time.perf_counter() - t0


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 9
    m = load_mission(ROOT / "missions/paper_obs3.yaml", drones=n)
    fly(m, collections.Counter(), collections.Counter())  # warm-up (imports, caches)
    steps: collections.Counter[str] = collections.Counter()
    parts: collections.Counter[str] = collections.Counter()
    r, total = fly(m, steps, parts)
    print(f"paper_obs3, {n} drones: {r.ticks} ticks, {total / r.ticks * 1e6:.0f} µs per tick (timed), "
          f"RTF {r.mission_time / total:.1f}")
    print("  steps (exclusive, tick order)")
    for label, s in steps.items():
        print(f"    {label:22s} {s / r.ticks * 1e6:7.1f} µs/tick")
    print(f"    {'(sum)':22s} {sum(steps.values()) / r.ticks * 1e6:7.1f} µs/tick")
    print("  inside the steps")
    for label, s in parts.most_common():
        print(f"    {label:22s} {s / r.ticks * 1e6:7.1f} µs/tick")


if __name__ == "__main__":
    main()
