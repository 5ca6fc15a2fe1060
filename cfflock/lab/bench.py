"""`cfflock bench`: the paper's grid (spc-notes §6) for any set of controllers, as runs an executor can take.

Why this shape: every run is a pure function of its `RunSpec` (grid key + overrides), executed by a
top-level function, so any `concurrent.futures` executor (a local process pool or a Dask cluster's
`Client.get_executor()`) gives the same rows; rows are sorted by grid key before anything is written.
The tables and claims are `cfflock.lab.bench_report`; the command is `cfflock.lab.bench_cli`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from cfflock.sim.llc import LLC_MODELS
from cfflock.vocab import METRIC_RULES

MISSION_DIR = Path(__file__).resolve().parents[2] / "missions"
OBSTACLES = (0, 3, 11)
DRONES = (4, 9, 15, 30)
LLCS = ("A", "B")
CONTROLLERS = ("spc", "pfc")  # the default: the paper's comparison
#: the four built-ins (`--controllers all`); any registered name or module:Name may be benched
ALL_CONTROLLERS = ("spc", "pfc", "reynolds", "olfati")
#: the window's worst value of each metric, as `sim --json` and the rows name it (min_dist_min, ...)
METRICS = tuple(r.summary_key for r in METRIC_RULES)
#: fields that measure the machine, not the flock: excluded when comparing executors
TIMING_FIELDS = ("wall_time_s", "realtime_factor", "cpu_time_s")

#: A 20 s timeline (same phases as the paper's, compressed) for CI and the tests.
SHORT_TIMELINE: list[dict[str, Any]] = [
    {"t": 0.0, "action": "takeoff", "height": 2.0, "duration": 3.0},
    {"t": 3.0, "action": "goto_start", "duration": 1.5},
    {"t": 5.0, "action": "enable_controller"},
    {"t": 5.5, "action": "set_target", "target": [0.0, 0.0, 2.0]},
    {"t": 8.0, "action": "metrics_start"},
    {"t": 9.0, "action": "set_target", "target": [0.0, 4.0, 2.0]},  # beyond obstacle 2 of paper_obs3, not on it
    {"t": 16.0, "action": "metrics_stop"},
    {"t": 16.5, "action": "land", "duration": 3.0},
]

#: Sweep presets: name -> ordered [(variant label, overrides)]. Rate sweeps set the estimate (log) rate
#: with the control rate, as a ground station would configure both.
SWEEPS: dict[str, list[tuple[str, dict[str, Any]]]] = {
    "rate": [(f"rate={r}Hz", {"controller.rate_hz": r, "radio.log_rate_hz": r}) for r in (10, 20, 50, 100)],
    "noise": [("noise=paper", {"sim.noise.mode": "paper"}), ("noise=lps", {"sim.noise.mode": "lps"})],
    "variant": [
        ("default", {}),
        ("paper-literal", {"controller.params.include_current": False, "controller.params.deadband": False,
                           "controller.params.dyn_n_from": "own"}),
    ],
}



@dataclass(frozen=True)
class RunSpec:
    """One run: its grid key and the overrides applied on top of the paper mission."""

    obstacles: int
    drones: int
    llc: str
    controller: str
    seed: int
    variant: str = "default"
    overrides: tuple[tuple[str, str], ...] = ()  # (dotted key, JSON value), hashable and picklable
    mission_dir: str = str(MISSION_DIR)
    llc_model: tuple[tuple[str, float], ...] = ()  # diagnostic: replace fields of the mock LLC model

    def key(self) -> dict[str, Any]:
        return {"variant": self.variant, "obstacles": self.obstacles, "drones": self.drones, "llc": self.llc,
                "controller": self.controller, "seed": self.seed}

    def override_dict(self) -> dict[str, Any]:
        return {k: json.loads(v) for k, v in self.overrides}

    def mission_path(self) -> Path:
        return Path(self.mission_dir) / f"paper_obs{self.obstacles}.yaml"

    def load(self):
        from cfflock.mission import load_mission

        return load_mission(self.mission_path(), drones=self.drones, controller=self.controller, llc=self.llc,
                            seed=self.seed, overrides=self.override_dict())


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Run one grid point in sim mode without a log and return its flat result row (never raises)."""
    row: dict[str, Any] = {**spec.key(), "overrides": spec.override_dict()}
    if spec.llc_model:
        row["llc_model"] = dict(spec.llc_model)
    try:
        from cfflock.flight.session import RunOptions, run_mission

        m = spec.load()
        cpu0 = time.process_time()
        llc_model = replace(LLC_MODELS[m.spec.sim.llc], **dict(spec.llc_model)) if spec.llc_model else None
        res = run_mission(m, RunOptions(mode="sim", log_dir=None, llc_model=llc_model)).to_json()
        cpu = time.process_time() - cpu0
    except Exception as exc:  # noqa: BLE001 - a crashed run is a result row, not a crashed bench
        row.update({"outcome": "error", "reason": f"{type(exc).__name__}: {exc}"})
        row.update({k: None for k in METRICS})
        return row
    thr = m.thresholds
    row.update({
        "outcome": res["outcome"], "reason": res["reason"],
        **{r.summary_key: res[r.summary_key] for r in METRIC_RULES},
        **{f"viol_{r.threshold}": int(res["violations"][r.threshold]) for r in METRIC_RULES},
        **{r.threshold: getattr(thr, r.threshold) for r in METRIC_RULES},
        "window": res["window"], "ticks": res["ticks"], "mission_time_s": res["mission_time_s"],
        "wall_time_s": res["wall_time_s"], "realtime_factor": res["realtime_factor"], "cpu_time_s": round(cpu, 3),
    })
    return row


# ----------------------------------------------------------------------------------------------- planning


@dataclass
class Plan:
    obstacles: list[int]
    drones: list[int]
    llcs: list[str]
    controllers: list[str]
    seeds: list[int]
    variants: list[tuple[str, dict[str, Any]]] = field(default_factory=lambda: [("default", {})])
    overrides: dict[str, Any] = field(default_factory=dict)  # user --set, applied before the variant's
    mission_dir: str = str(MISSION_DIR)
    llc_model: dict[str, float] = field(default_factory=dict)

    def specs(self) -> list[RunSpec]:
        """Every run, in canonical key order (variant, obstacles, drones, llc, controller, seed)."""
        out = []
        for label, var in self.variants:
            ov = {**self.overrides, **var}
            items = tuple((k, json.dumps(v, sort_keys=True)) for k, v in sorted(ov.items()))
            for o in self.obstacles:
                for n in self.drones:
                    for llc in self.llcs:
                        for c in self.controllers:
                            for s in self.seeds:
                                out.append(RunSpec(o, n, llc, c, s, label, items, self.mission_dir,
                                                   tuple(sorted(self.llc_model.items()))))
        return out

    def sort_key(self) -> Callable[[dict[str, Any]], tuple]:
        """Row order = plan order, whatever order the executor finished the runs in."""
        idx = {name: i for i, (name, _) in enumerate(self.variants)}
        ctl = {name: i for i, name in enumerate(self.controllers)}
        return lambda r: (idx.get(r["variant"], len(idx)), r["obstacles"], r["drones"], r["llc"],
                          ctl.get(r["controller"], len(ctl)), r["controller"], r["seed"])


def validate(plan: Plan) -> None:
    """Load every distinct cell's mission in this process so a bad --set fails fast, as one line."""
    seen: set[tuple] = set()
    for spec in plan.specs():
        k = (spec.variant, spec.obstacles, spec.drones, spec.llc, spec.controller)
        if k not in seen:
            seen.add(k)
            spec.load()


def run_plan(specs: Sequence[RunSpec], executor: Executor,
             on_done: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Submit every spec to `executor`; rows come back in completion order (sort them afterwards)."""
    futures = [executor.submit(run_one, s) for s in specs]
    rows = []
    for fut in as_completed(futures):
        row = fut.result()
        rows.append(row)
        if on_done is not None:
            on_done(row)
    return rows


def comparable(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without the machine-dependent timing fields (for comparing executors)."""
    return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rows]


