"""What a drone does when its link stays down past the keep-alive (issue 20, item 10), measured on truth.

    python scripts/link_loss.py            # 3 alternatives x 16 cases x 2 seeds, about 1 minute on 2 cores

The alternatives: A streamed set-points with the firmware's 1 s emergency-stop watchdog (the dead-man switch
cfflock flew with), B streamed set-points without it (the commander watchdog drops a drone 2 s after its last
set-point), C the flock flown with high-level go_to moves and no dead-man (a silent drone finishes its last
move and holds). The cases: a silent link of 1, 2, 3 and 5 s on one drone 1 s into the take-off, while
hovering (8 s) and in transit (13 s), and a stalled ground station of 1 and 3 s (hover9, short timeline).
Each run is judged on the mock's truth: falls (a descent over 2.5 m/s or a hard ground contact), the closest
true airborne pair, the fence, drones still in the air at the end.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

ALTERNATIVES = {
    "A: stream + 1 s dead-man": {"safety.watchdog": True, "radio.setpoints": "stream"},
    "B: stream, no dead-man": {"safety.watchdog": False, "radio.setpoints": "stream"},
    "C: go_to, no dead-man": {"safety.watchdog": False, "radio.setpoints": "go_to"},
}
CASES = ([("silent_link", t, d) for t in (1.0, 8.0, 13.0) for d in (1.0, 2.0, 3.0, 5.0)]
         + [("loop_stall", 8.0, d) for d in (1.0, 3.0)])


def one(args: tuple[str, str, float, float, int]) -> tuple[str, str, float, float, int, dict]:
    from cfflock.flight.session import RunOptions, wire
    from cfflock.lab.matrix import FALL_SPEED, HOVER9, HOVER9_TIMELINE, TruthSpy, settle
    from cfflock.mission import FaultSpec, load_mission
    from cfflock.sim.fleet import DroneMode

    alt, kind, t0, dur, seed = args
    m = load_mission(HOVER9, seed=seed, overrides={"timeline": HOVER9_TIMELINE, **ALTERNATIVES[alt]})
    spec = (FaultSpec(kind=kind, t=t0, magnitude=dur) if kind == "loop_stall"
            else FaultSpec(kind=kind, t=t0, drone="cf05", duration=dur))
    spy = TruthSpy(m.fence_min, m.fence_max)
    run = wire(m, RunOptions(mode="sim", log_dir=None, faults=[spec], observers=[spy]))
    res = run.loop.run()
    settle(run, spy)
    modes = [DroneMode(int(x)).name for x in run.radio.fleet.mode]
    falls = int(((spy.fall_speed > FALL_SPEED) | (run.radio.fleet.crashes > 0)).sum())
    return alt, kind, t0, dur, seed, {"outcome": res.outcome, "falls": falls, "pair": spy.min_pair,
                                      "fence": spy.max_excursion, "air": sum(x not in ("LANDED", "LOCKED")
                                                                             for x in modes)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    jobs = [(alt, k, t, d, s) for alt in ALTERNATIVES for k, t, d in CASES for s in a.seeds]
    with ProcessPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(one, jobs))
    print("| alternative | link lost 1 s | 2 s | 3 s | 5 s | ground station stalled 1 s | 3 s | closest true pair |"
          " fence | in the air at the end |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for alt in ALTERNATIVES:
        mine = [r for r in rows if r[0] == alt]

        def falls(kind: str, d: float, mine: list = mine) -> str:
            rs = [r[5] for r in mine if r[1] == kind and r[3] == d]
            return f"{sum(r['falls'] for r in rs)} falls / {len(rs)} runs"

        res = [r[5] for r in mine]
        print(f"| {alt} | " + " | ".join(falls("silent_link", d) for d in (1.0, 2.0, 3.0, 5.0)) + " | "
              + " | ".join(falls("loop_stall", d) for d in (1.0, 3.0))
              + f" | {min(r['pair'] for r in res):.3f} m | {max(r['fence'] for r in res):.2f} m "
              f"| {sum(r['air'] for r in res)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
