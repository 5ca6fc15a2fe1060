"""Ground-truth separation during the staggered landing, over seeds and flock sizes.

Run from the repository root: `python scripts/landing_check.py` (about 15 s). Prints, per run, the
smallest distance between two drones (at least one airborne, and any two) during the land phase.
`--wide` (about 2.5 min): 66 landings of the dense 30-drone paper flocks (both LLCs, SPC and PFC), 15 drones
and hover9, and a summary line: the worst pair, how many runs came below dist_thr (0.20 m), how many took
longer than 150 s (drones left waiting) and how many did not complete.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from cfflock.flight.observers import Observer, TickRecord  # noqa: E402
from cfflock.flight.session import RunOptions, run_mission  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402

CASES = ([("missions/hover9.yaml", None, s) for s in range(6)]
         + [("missions/paper_obs3.yaml", 30, s) for s in range(3)]
         + [("missions/paper_obs11.yaml", 15, s) for s in range(2)])


# (mission, drones, seed, llc, controller); None keeps the mission's own value
WIDE = ([("missions/paper_obs3.yaml", 30, s, None, None) for s in range(20)]
        + [(f"missions/paper_obs{k}.yaml", 30, s, None, None) for k in (11, 0) for s in range(10)]
        + [("missions/paper_obs3.yaml", 30, s, "B", "spc") for s in range(5)]
        + [("missions/paper_obs11.yaml", 30, s, "B", "pfc") for s in range(5)]
        + [("missions/paper_obs3.yaml", 9, s, "B", "pfc") for s in range(5)]
        + [("missions/paper_obs11.yaml", 15, s, None, None) for s in range(5)]
        + [("missions/hover9.yaml", None, s, None, None) for s in range(6)])


class LandingSpy(Observer):
    """The closest pair in ground truth during the land phase: with one drone airborne, and any two. The
    phase counts from the tick after the land event (that tick still shows the flock in formation)."""

    def __init__(self) -> None:
        self.found: dict[str, float] = {}
        self._landing = False

    def on_tick(self, rec: TickRecord) -> None:
        landing, self._landing = self._landing, rec.phase == "land"
        if not landing or rec.truth is None:
            return
        truth = rec.truth
        d = np.linalg.norm(truth[:, None] - truth[None], axis=-1) + np.eye(len(truth)) * 9.0
        air = truth[:, 2] > 0.05
        f = self.found
        if air.any():
            f["air"] = min(f.get("air", 9.0), float(d[air].min()))
        f["all"] = min(f.get("all", 9.0), float(d.min()))


def main() -> None:
    wide = "--wide" in sys.argv[1:]
    cases = WIDE if wide else [(p, n, s, None, None) for p, n, s in CASES]
    worst, below, slow, failed = 9.0, 0, 0, 0
    for path, n, seed, llc, ctl in cases:
        m = load_mission(path, drones=n, seed=seed, llc=llc, controller=ctl)
        spy = LandingSpy()
        r = run_mission(m, RunOptions(log_dir=None, observers=[spy]))
        f = spy.found
        worst = min(worst, f["all"])
        below += f["all"] < m.thresholds.dist_thr
        slow += r.mission_time > 150.0
        failed += r.outcome != "completed"
        extra = "".join(f" {k}={v}" for k, v in (("llc", llc), ("controller", ctl)) if v)
        print(f"{path} drones={n or m.n} seed={seed}{extra}: {r.outcome}, landing min pair {f['air']:.3f} m "
              f"(one airborne), {f['all']:.3f} m (any), mission {r.mission_time:.0f} s", flush=True)
    print(f"worst {worst:.3f} m; {below} of {len(cases)} runs below dist_thr; {slow} longer than 150 s; "
          f"{failed} not completed")


if __name__ == "__main__":
    main()
