"""Tune a baseline controller once, on the paper's 0-obstacle scenario (docs/controllers.md "Tuning").

    python scripts/tune_baselines.py reynolds --grid w_coh=0.5,1,2 w_sep=0.1,0.3 --out docs/tuning/reynolds.jsonl
    python scripts/tune_baselines.py spc --grid                      # the reference numbers (no grid)

Every candidate (the Cartesian product of the --grid values on top of the controller's defaults, plus --set
fixed values) flies missions/paper_obs0.yaml for every flock size and LLC with the tuning seeds (100, 101:
never the bench's 0-4), in sim mode, ground truth. Per run it records the window's min dist_min, max
comp_max and the tracking error: the mean distance of the flock's centroid to its target over the metric
window (the paper's metrics reward a flock that never leaves the start, so tracking must be measured too).

The rule, fixed before looking at results: a candidate is admissible if every run keeps min dist_min >=
0.25 m (5 cm above dist_thr) and max comp_max <= 0.6 sqrt(N) m (spc-notes §5.3's size-aware diagnostic);
among the admissible candidates the one with the smallest mean tracking error wins. Output: one JSON line per
candidate (sorted by the rule) and the winner on stdout.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MISSION = ROOT / "missions" / "paper_obs0.yaml"
SEEDS = (100, 101)
SIZES = (4, 9, 15, 30)
LLCS = ("A", "B")
DIST_MIN_OK = 0.25


class Tracking:
    """Observer: mean |centroid of the members (truth) - target| over the metric window."""

    def __init__(self) -> None:
        self.sum, self.count = 0.0, 0

    def on_start(self, t_start: float) -> None:
        pass

    def on_tick(self, rec: Any) -> None:
        if rec.metrics.get("in_window") and rec.truth is not None and rec.target is not None:
            c = rec.truth[rec.members].mean(0)
            self.sum += float(np.linalg.norm(c - rec.target))
            self.count += 1


def run(job: tuple[str, dict[str, Any], int, str, int]) -> dict[str, Any]:
    from cfflock.flight.session import RunOptions, run_mission
    from cfflock.mission import load_mission

    controller, params, n, llc, seed = job
    ov = {f"controller.params.{k}": v for k, v in derived(controller, params).items()}
    m = load_mission(MISSION, drones=n, controller=controller, llc=llc, seed=seed, overrides=ov)
    tr = Tracking()
    res = run_mission(m, RunOptions(mode="sim", log_dir=None, observers=[tr])).to_json()
    return {"params": params, "drones": n, "llc": llc, "seed": seed, "outcome": res["outcome"],
            "min_dist_min": res["min_dist_min"], "max_comp_max": res["max_comp_max"],
            "track": tr.sum / max(tr.count, 1)}


def derived(controller: str, params: dict[str, Any]) -> dict[str, Any]:
    """Olfati-Saber: the gains the paper's rules fix (c2 = 2 sqrt(c1) for alpha and beta, c1_beta from the
    geometry, `olfati.with_paper_rules`) follow each candidate's c1_alpha and c1_gamma."""
    if controller != "olfati":
        return params
    import dataclasses

    from cfflock.controller.olfati import OlfatiParams, with_paper_rules

    p = with_paper_rules(dataclasses.replace(OlfatiParams(), **params))
    return {**params, "c2_alpha": p.c2_alpha, "c1_beta": p.c1_beta, "c2_beta": p.c2_beta}


def judge(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = all(r["outcome"] == "completed" and r["min_dist_min"] >= DIST_MIN_OK
             and r["max_comp_max"] <= 0.6 * math.sqrt(r["drones"]) for r in runs)
    return {"params": runs[0]["params"], "admissible": ok, "track_mean": float(np.mean([r["track"] for r in runs])),
            "dist_min_worst": min(r["min_dist_min"] for r in runs),
            "comp_excess_worst": max(r["max_comp_max"] - 0.6 * math.sqrt(r["drones"]) for r in runs),
            "runs": runs}


def _value(text: str) -> Any:
    v = json.loads(text) if text[:1] in "-0123456789tf[" else text
    return v


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("controller")
    ap.add_argument("--grid", nargs="*", default=[], metavar="KEY=V1,V2", help="values to try per parameter")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=V", help="fixed parameter values")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--llcs", default=",".join(LLCS))
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    fixed = {k: _value(v) for k, v in (s.split("=", 1) for s in a.set)}
    axes = [(k, [_value(x) for x in v.split(",")]) for k, v in (g.split("=", 1) for g in a.grid)]
    cands = [{**fixed, **dict(zip([k for k, _ in axes], combo, strict=True))}
             for combo in itertools.product(*[vals for _, vals in axes])] or [fixed]
    sizes = [int(x) for x in a.sizes.split(",")]
    llcs = a.llcs.split(",")
    seeds = [int(x) for x in a.seeds.split(",")]
    jobs = [(a.controller, c, n, llc, s) for c in cands for n in sizes for llc in llcs for s in seeds]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run, jobs))
    per = len(sizes) * len(llcs) * len(seeds)
    results = [judge(rows[i:i + per]) for i in range(0, len(rows), per)]
    results.sort(key=lambda r: (not r["admissible"], r["track_mean"]))
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in results))
    for r in results:
        print(f"{'OK ' if r['admissible'] else '-- '} track {r['track_mean']:.3f} m  dist_min worst "
              f"{r['dist_min_worst']:.3f}  comp excess worst {r['comp_excess_worst']:+.2f}  {r['params']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
