"""Ground-truth separation during the staggered landing, over seeds and flock sizes.

Run from the repository root: `python scripts/landing_check.py` (about 15 s). Prints, per run, the
smallest distance between two drones (at least one airborne, and any two) during the land phase.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from cfflock.loop import FlightLoop  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402
from cfflock.session import RunOptions, run_mission  # noqa: E402

CASES = ([("missions/hover9.yaml", None, s) for s in range(6)]
         + [("missions/paper_obs3.yaml", 30, s) for s in range(3)]
         + [("missions/paper_obs11.yaml", 15, s) for s in range(2)])


class LandingSpy(FlightLoop):
    found: dict[str, float] = {}

    def _update_states(self, t: float) -> None:
        super()._update_states(t)
        if self.phase != "land":
            return
        truth = self.radio.truth()
        d = np.linalg.norm(truth[:, None] - truth[None], axis=-1) + np.eye(len(truth)) * 9.0
        air = truth[:, 2] > 0.05
        f = LandingSpy.found
        if air.any():
            f["air"] = min(f.get("air", 9.0), float(d[air].min()))
        f["all"] = min(f.get("all", 9.0), float(d.min()))


def main() -> None:
    import cfflock.session as session

    session.FlightLoop = LandingSpy
    worst = 9.0
    for path, n, seed in CASES:
        LandingSpy.found = {}
        m = load_mission(path, drones=n, seed=seed) if n else load_mission(path, seed=seed)
        r = run_mission(m, RunOptions(log_dir=None))
        f = LandingSpy.found
        worst = min(worst, f["all"])
        print(f"{path} drones={n or m.n} seed={seed}: {r.outcome}, landing min pair {f['air']:.3f} m "
              f"(one airborne), {f['all']:.3f} m (any)", flush=True)
    print(f"worst {worst:.3f} m")


if __name__ == "__main__":
    main()
