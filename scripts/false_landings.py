"""False safety landings from LPS noise: hover9 over many seeds, no fault injected.

    python scripts/false_landings.py            # seeds 0-49 (about 1 min)
    python scripts/false_landings.py --seeds 20

Every safety landing in a run without faults is a false one (the noise, not the drone). Prints each run
that had one, then the count, and the whole-flight truth of the worst run (closest airborne pair, deepest
fence excursion), so a fix that stops false landings by letting real excursions through would show.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cfflock.flight.session import RunOptions, run_mission  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--mission", default=str(Path(__file__).resolve().parents[1] / "missions" / "hover9.yaml"))
    a = ap.parse_args(argv)
    false, pair, fence = 0, 9.0, 0.0
    for seed in range(a.seeds):
        r = run_mission(load_mission(a.mission, seed=seed), RunOptions(log_dir=None))
        landed = [e for e in r.events if e["action"] in ("land", "land_all")]
        pair = min(pair, r.flight["flight_min_pair_m"])
        fence = max(fence, r.flight["flight_max_fence_excursion_m"])
        if landed or r.outcome != "completed":
            false += 1
            print(f"seed {seed}: {r.outcome} {r.reason}; " + "; ".join(f"{e['drone']} {e['kind']}: {e['reason']}"
                                                                      for e in landed), flush=True)
    print(f"{false} of {a.seeds} runs with a false safety landing (or not completed); closest airborne pair "
          f"{pair:.3f} m, deepest fence excursion {fence:.2f} m (ground truth, whole flights)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
