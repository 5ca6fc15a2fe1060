"""Where a simulation tick's time goes: wall time per tick spent in each part of the loop.

Run: python benchmarks/tick_split.py [DRONES]     (paper_obs3, seed 0, no recorder; ~5 s)

Each listed function is wrapped in a perf_counter timer (the wrappers add ≈ 1 µs per call, so parts are
±20 %); nested parts are included in their callers (controller_batch inside loop._control, on_estimates
inside loop._ingest). Parts missing from an older tree are skipped, so the script also runs on earlier
commits for before/after figures.
"""

from __future__ import annotations

import collections
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cfflock.flight.loop as L  # noqa: E402
import cfflock.safety.layer as S  # noqa: E402
import cfflock.sim.radio as R  # noqa: E402
from cfflock.flight.session import RunOptions, run_mission  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402

PARTS = [
    (R.MockRadio, ("poll", "poll_batch", "send_positions", "truth", "keepalive"), "radio."),
    (L.FlightLoop, ("_ingest", "_update_states", "_control", "_release_landings", "_stream_holds"), "loop."),
    (S.SafetyLayer, ("check", "filter", "on_estimates"), "safety."),
    (L, ("controller_batch",), ""),
    (L.flock_metrics, ("dist_min", "comp_max", "clear_obj"), "metrics."),
]


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 9
    acc: collections.Counter[str] = collections.Counter()

    def wrap(obj, name: str, label: str) -> None:
        f = getattr(obj, name)

        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                acc[label] += time.perf_counter() - t

        setattr(obj, name, timed)

    for obj, names, prefix in PARTS:
        for name in names:
            if hasattr(obj, name):
                wrap(obj, name, prefix + name.lstrip("_"))
    m = load_mission(ROOT / "missions/paper_obs3.yaml", drones=n)
    run_mission(m, RunOptions(log_dir=None))  # warm-up (imports, caches)
    acc.clear()
    t0 = time.perf_counter()
    r = run_mission(m, RunOptions(log_dir=None))
    total = time.perf_counter() - t0
    print(f"paper_obs3, {n} drones: {r.ticks} ticks, {total / r.ticks * 1e6:.0f} µs per tick (wrapped), "
          f"RTF {r.mission_time / total:.1f}")
    for label, s in acc.most_common():
        print(f"  {label:24s} {s / r.ticks * 1e6:7.1f} µs/tick")


if __name__ == "__main__":
    main()
