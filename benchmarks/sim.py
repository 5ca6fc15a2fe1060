"""Simulation speed: real-time factor at 9 to 1000 drones, where a 1000-drone tick goes, and loop lateness.

Run: python benchmarks/sim.py            (about 20 min: RTF at 9, 30, 100, 300 and 1000 drones with and without
                                          the recorder (10 of those minutes), the 1000-drone split, a 20 s lateness run)
     python benchmarks/sim.py --quick    (1 repetition, no Python-controller baseline, no recorded 1000-drone run)
     python benchmarks/sim.py --sizes 9,30,100   (only these sizes; --no-split, --no-lateness)
     python benchmarks/sim.py --lateness-full   (the issue's 2-minute wall-clock lateness run, ~2.2 min extra)

Real-time factor (RTF) = simulated mission time / wall time of `run_mission` (best of --reps), with
log_dir=None (no recorder), and once with the MCAP recorder writing into a temporary directory ("RTF rec").
9 and 30 drones fly missions/paper_obs3.yaml (the paper's arena holds ~260 drones), 100, 300 and 1000 fly
missions/swarm.yaml (best of 1 at 300 and 1000). Goals (issue 15): 100 drones >= 20x and 1000 drones >= 1x
with the recorder on; 9 drones >= 100x and 30 drones >= 20x without it (issue 7).

Baselines, measured in the same run:
* the same paper mission with the run's controller the plain per-drone Python translation of SPC from
  benchmarks/controller.py (`baseline_views_tick`: loops over observers, neighbours and candidates, `math`
  only, on the same (n,n,3) per-observer views). It flies the same scenario (set-points agree with
  `spc_batch` to ~1e-12; the trajectory is chaotic, so the run is not bit-identical). The ratio "RTF cpu" /
  baseline CPU-time RTF is the end-to-end gain of the vectorised controller (9 and 30 drones only: at 1000
  drones the Python controller alone takes ~0.25 s a tick).
* for the 1000-drone split: each part that replaced an all-pairs computation, timed on inputs captured from
  the same 1000-drone flight against its all-pairs reference (the references the tests hold the fast
  versions to, bit for bit: tests/test_metrics.py, tests/landing_reference.py, tests/test_landing.py,
  tests/test_mock_batches.py).
The fixed reference points are 1x (real time) and Crazyswarm2's simulation figure of 0.15x real time.

Lateness: missions/hover9.yaml through the wall-clock loop (RunOptions(mode="mock")) at 50 Hz control and
50 Hz log rate; p50/p99/max lateness of the tick start after its schedule, and missed ticks.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from cfflock.flight.control import mission_controller  # noqa: E402
from cfflock.flight.observers import Observer, TickRecord  # noqa: E402
from cfflock.flight.session import RunOptions, run_mission  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402

GOALS = {9: 100.0, 30: 20.0, 100: 20.0, 1000: 1.0}  # 9, 30: recorder off; 100, 1000: recorder on
GOAL_REC = {100, 1000}
SIZES = (9, 30, 100, 300, 1000)
CRAZYSWARM2_RTF = 0.15


def rtf(mission, reps: int, log_dir: str | None = None) -> tuple[float, float, object]:
    """(wall-clock RTF, CPU-time RTF, last result), best of reps. CPU time (process_time) is much less
    disturbed by other jobs on a shared machine; without the recorder the sim is single-threaded."""
    best = best_cpu = math.inf
    res = None
    for _ in range(reps):
        c0 = time.process_time()
        res = run_mission(mission, RunOptions(log_dir=log_dir))
        best_cpu = min(best_cpu, time.process_time() - c0)
        best = min(best, res.wall_time)
    return res.mission_time / best, res.mission_time / best_cpu, res


def with_python_controller(mission) -> float:
    """RTF of one run with the plain-Python per-drone SPC as the run's controller (RunOptions.controller)."""
    from controller import baseline_tick, baseline_views_tick

    params = mission.params
    native = mission_controller(mission)

    def python_controller(t, idx, views, target, obstacles):
        if mission.controller != "spc":
            return native(t, idx, views, target, obstacles)
        obs = [] if obstacles is None else [tuple(map(float, o)) for o in np.asarray(obstacles).reshape(-1, 3)]
        tgt = tuple(map(float, target))
        v = np.asarray(views, float)
        if v.ndim == 3:
            out = baseline_views_tick(v.tolist(), tgt, obs, params)
        else:
            out = baseline_tick([tuple(r) for r in v.tolist()], tgt, obs, params)
        return np.array(out, float).reshape(-1, 3)

    c0 = time.process_time()
    res = run_mission(mission, RunOptions(log_dir=None, controller=python_controller))
    cpu = time.process_time() - c0
    return res.mission_time / cpu  # CPU-time RTF: compared with "RTF cpu"


class MaxLateness(Observer):
    """RunResult has p50 and p99 lateness; the maximum comes from the ticks themselves."""

    max = 0.0

    def on_tick(self, rec: TickRecord) -> None:
        self.max = max(self.max, rec.lag)


def lateness_run(full: bool) -> dict[str, float]:
    """hover9 through the wall-clock loop at 50 Hz; quick: a 20 s timeline, full: a 2-minute one."""
    if full:  # ~2 minutes airborne: the hover9 target pattern repeated
        tl = [{"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 3.0},
              {"t": 4.0, "action": "enable_controller"},
              {"t": 4.0, "action": "set_target", "target": [0.0, 0.0, 1.4]},
              {"t": 10.0, "action": "metrics_start"}]
        pattern = ([0.0, 1.0, 1.4], [1.0, 0.0, 1.4], [0.0, 0.0, 1.4])
        for k, t in enumerate(range(20, 115, 15)):
            tl.append({"t": float(t), "action": "set_target", "target": pattern[k % 3]})
        tl += [{"t": 117.0, "action": "metrics_stop"}, {"t": 117.0, "action": "land", "duration": 3.0}]
    else:
        tl = [{"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 3.0},
              {"t": 4.0, "action": "enable_controller"},
              {"t": 4.0, "action": "set_target", "target": [0.0, 0.0, 1.4]},
              {"t": 6.0, "action": "metrics_start"},
              {"t": 10.0, "action": "set_target", "target": [0.0, 1.0, 1.4]},
              {"t": 16.0, "action": "metrics_stop"},
              {"t": 16.0, "action": "land", "duration": 3.0}]
    m = load_mission(ROOT / "missions/hover9.yaml",
                     overrides={"controller.rate_hz": 50, "radio.log_rate_hz": 50, "timeline": tl})
    worst = MaxLateness()
    r = run_mission(m, RunOptions(mode="mock", log_dir=None, observers=[worst]))
    return {"outcome": r.outcome, "mission_s": r.mission_time, "ticks": r.ticks, "missed": r.missed_ticks,
            "late": r.late_ticks, "p50": r.lateness_p50, "p99": r.lateness_p99, "max": worst.max}


def mission_for(n: int):
    """paper_obs3 for the paper's sizes, missions/swarm.yaml (an arena for 1000 drones) for the large ones."""
    name = "paper_obs3" if n <= 30 else "swarm"
    return name, load_mission(ROOT / f"missions/{name}.yaml", drones=n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 repetition, no baseline run, no recorded 1000-drone run")
    ap.add_argument("--reps", type=int, default=3, help="repetitions per RTF figure up to 100 drones (best of)")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated flock sizes")
    ap.add_argument("--lateness-full", action="store_true", help="2-minute wall-clock lateness run")
    ap.add_argument("--no-lateness", action="store_true")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--no-split", action="store_true", help="skip the 1000-drone split")
    args = ap.parse_args()
    reps = 1 if args.quick else args.reps
    sizes = [int(x) for x in args.sizes.split(",") if x]
    t0 = time.perf_counter()
    rows = []
    for n in sizes:
        name, m = mission_for(n)
        f, f_cpu, res = rtf(m, reps if n <= 100 else 1)
        f_rec = math.nan
        if not (args.quick and n >= 1000):
            with tempfile.TemporaryDirectory() as tmp:
                f_rec, _, _ = rtf(m, reps if n <= 100 else 1, log_dir=tmp)  # the goal's column: best of reps too
        f_base = math.nan if (args.quick or args.no_baseline or n > 30) else with_python_controller(m)
        rows.append((n, name, f, f_cpu, f_rec, f_base, res))
        print(f"  ({n} drones done, {time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"\n`cfflock sim`, seed 0, best of {reps} (1 at 300 and 1000 drones), wall clock; goal on the RTF rec "
          "column at 100 and 1000 drones, on RTF at 9 and 30")
    print(f"{'drones':>6} {'mission':>10} {'ticks':>5} {'ms/tick':>7} {'RTF':>7} {'RTF cpu':>8} {'RTF rec':>8} "
          f"{'goal':>5} {'met':>4} {'RTF py-ctl':>10} {'x py-ctl':>8} {'x CS2 0.15':>10}")
    for n, name, f, f_cpu, f_rec, f_base, res in rows:
        goal = GOALS.get(n)
        shown = f_rec if n in GOAL_REC else f
        met = "" if goal is None else ("yes" if shown >= goal else "no")
        ms = res.wall_time / res.ticks * 1e3 if res.ticks else math.nan
        print(f"{n:>6} {name:>10} {res.ticks:>5} {ms:>7.2f} {f:>7.1f} {f_cpu:>8.1f} {f_rec:>8.1f} "
              f"{'' if goal is None else f'{goal:.0f}':>5} {met:>4} {f_base:>10.1f} {f_cpu / f_base:>8.1f} "
              f"{f / CRAZYSWARM2_RTF:>10.0f}")
        fl = res.flight
        landed = sum(s == "landed" for s in res.final_states)
        print(f"{'':>6} outcome {res.outcome}, {res.mission_time:.1f} s simulated, landed {landed}/{n}, "
              f"closest airborne pair (truth, whole flight) {fl['flight_min_pair_m']} m at "
              f"t = {fl['flight_min_pair_t']} s, min dist_min {res.worst['dist_min']:.4f}")
    if not args.no_split and 1000 in sizes:
        from tick_split import split_report

        split_report(1000)
    if not args.no_lateness:
        lr = lateness_run(args.lateness_full)
        print(f"\nhover9, wall-clock loop (mode=mock), 50 Hz control + 50 Hz logs, {lr['mission_s']:.0f} s: "
              f"{lr['outcome']}, {lr['ticks']} ticks")
        print(f"lateness p50 {lr['p50'] * 1e3:.2f} ms, p99 {lr['p99'] * 1e3:.2f} ms, max {lr['max'] * 1e3:.2f} ms; "
              f"missed ticks {lr['missed']}, late ticks (> 20 % of the period) {lr['late']}")
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
