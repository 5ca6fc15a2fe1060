"""`cfflock bench`: the paper's SPC-vs-PFC grid (spc-notes §6), run in parallel, aggregated and plotted.

Why this shape: every run is a pure function of its `RunSpec` (grid key + overrides), executed by a
top-level function, so any `concurrent.futures` executor (a local process pool or a Dask cluster's
`Client.get_executor()`) gives the same rows; rows are sorted by grid key before anything is written.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MISSION_DIR = Path(__file__).resolve().parents[2] / "missions"
OBSTACLES = (0, 3, 11)
DRONES = (4, 9, 15, 30)
LLCS = ("A", "B")
CONTROLLERS = ("spc", "pfc")
METRICS = ("min_dist_min", "max_comp_max", "min_clear_obj")
#: metric -> (threshold name, True if a value *below* the threshold violates it)
THRESHOLD_OF = {"min_dist_min": ("dist_thr", True), "max_comp_max": ("comp_thr", False),
                "min_clear_obj": ("clear_thr", True)}
#: fields that measure the machine, not the flock: excluded when comparing executors
TIMING_FIELDS = ("wall_time_s", "realtime_factor", "cpu_time_s")

#: A 20 s timeline (same phases as the paper's, compressed) for CI and the tests.
SHORT_TIMELINE: list[dict[str, Any]] = [
    {"t": 0.0, "action": "takeoff", "height": 2.0, "duration": 3.0},
    {"t": 3.0, "action": "goto_start", "duration": 1.5},
    {"t": 5.0, "action": "enable_controller"},
    {"t": 5.5, "action": "set_target", "target": [0.0, 0.0, 2.0]},
    {"t": 8.0, "action": "metrics_start"},
    {"t": 9.0, "action": "set_target", "target": [0.0, 3.0, 2.0]},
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
        with _patched_llc(spec.llc, dict(spec.llc_model)):
            res = run_mission(m, RunOptions(mode="sim", log_dir=None)).to_json()
        cpu = time.process_time() - cpu0
    except Exception as exc:  # noqa: BLE001 - a crashed run is a result row, not a crashed bench
        row.update({"outcome": "error", "reason": f"{type(exc).__name__}: {exc}"})
        row.update({k: None for k in METRICS})
        return row
    thr = m.thresholds
    row.update({
        "outcome": res["outcome"], "reason": res["reason"],
        "min_dist_min": res["min_dist_min"], "max_comp_max": res["max_comp_max"],
        "min_clear_obj": res["min_clear_obj"],
        "viol_dist_thr": int(res["violations"]["dist_thr"]), "viol_comp_thr": int(res["violations"]["comp_thr"]),
        "viol_clear_thr": int(res["violations"]["clear_thr"]),
        "dist_thr": thr.dist_thr, "comp_thr": thr.comp_thr, "clear_thr": thr.clear_thr,
        "window": res["window"], "ticks": res["ticks"], "mission_time_s": res["mission_time_s"],
        "wall_time_s": res["wall_time_s"], "realtime_factor": res["realtime_factor"], "cpu_time_s": round(cpu, 3),
    })
    return row


@contextlib.contextmanager
def _patched_llc(name: str, fields: dict[str, float]) -> Iterator[None]:
    """Swap the mock's LLC model for one run (diagnostics such as "what if LLC A overshot more").

    The mock has no mission key for its LLC dynamics, so this replaces the module-level table entry and puts
    it back afterwards; it is per process, so use it with process workers, not shared threads.
    """
    if not fields:
        yield
        return
    from dataclasses import replace

    from cfflock.sim import llc

    old = llc.LLC_MODELS[name]
    llc.LLC_MODELS[name] = replace(old, **fields)
    try:
        yield
    finally:
        llc.LLC_MODELS[name] = old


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
        return lambda r: (idx.get(r["variant"], len(idx)), r["obstacles"], r["drones"], r["llc"],
                          CONTROLLERS.index(r["controller"]) if r["controller"] in CONTROLLERS else 9, r["seed"])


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


# ----------------------------------------------------------------------------------------------- aggregation

CELL_KEYS = ("variant", "obstacles", "drones", "llc", "controller")


def _viol(metric: str, value: float | None, thr: float) -> bool:
    if value is None:
        return False
    below = THRESHOLD_OF[metric][1]
    return value < thr if below else value > thr


def aggregate(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per cell: median and worst over seeds of each metric, plus how many runs violated each threshold.

    A metric is None in a run where it is undefined (clear_obj without obstacles); such runs are left out of
    that metric's median/worst. `viol_runs_*` counts runs with at least one violating tick in the window.
    """
    cells: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault(tuple(r[k] for k in CELL_KEYS), []).append(r)
    out = []
    for key, rs in cells.items():
        agg: dict[str, Any] = dict(zip(CELL_KEYS, key, strict=True))
        agg["runs"] = len(rs)
        agg["seeds"] = sorted(r["seed"] for r in rs)
        agg["errors"] = sum(r["outcome"] == "error" for r in rs)
        agg["aborted"] = sum(r["outcome"] == "aborted" for r in rs)
        for metric, (thr_name, below) in THRESHOLD_OF.items():
            vals = [r[metric] for r in rs if r.get(metric) is not None]
            thr = next((r[thr_name] for r in rs if r.get(thr_name) is not None), None)
            agg[thr_name] = thr
            agg[f"{metric}_median"] = statistics.median(vals) if vals else None
            agg[f"{metric}_worst"] = (min(vals) if below else max(vals)) if vals else None
            agg[f"{metric}_best"] = (max(vals) if below else min(vals)) if vals else None
            agg[f"viol_runs_{thr_name}"] = sum(int(r.get(f"viol_{thr_name}") or 0) > 0 for r in rs)
        out.append(agg)
    return out


def _fmt(metric: str, value: float | None, thr: float | None, mark: str = " ✗") -> str:
    if value is None:
        return "—"
    s = f"{value:.3f}"
    return s + mark if thr is not None and _viol(metric, value, thr) else s


AGG_COLUMNS = [
    ("variant", "variant"), ("obstacles", "obst"), ("drones", "N"), ("llc", "LLC"), ("controller", "ctrl"),
    ("runs", "runs"),
    ("min_dist_min_median", "dist_min med"), ("min_dist_min_worst", "dist_min worst"),
    ("max_comp_max_median", "comp_max med"), ("max_comp_max_worst", "comp_max worst"),
    ("min_clear_obj_median", "clear_obj med"), ("min_clear_obj_worst", "clear_obj worst"),
    ("viol_runs_dist_thr", "runs<dist_thr"), ("viol_runs_comp_thr", "runs>comp_thr"),
    ("viol_runs_clear_thr", "runs<clear_thr"), ("aborted", "aborted"), ("errors", "errors"),
]


def _cell_text(agg: dict[str, Any], col: str, mark: str = " ✗") -> str:
    for metric, (thr_name, _) in THRESHOLD_OF.items():
        if col.startswith(metric + "_"):
            return _fmt(metric, agg[col], agg[thr_name], mark)
    return str(agg[col])


def write_csv(path: Path, aggs: list[dict[str, Any]]) -> None:
    cols = [c for c, _ in AGG_COLUMNS] + ["dist_thr", "comp_thr", "clear_thr", "seeds"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for a in aggs:
            w.writerow(["" if a[c] is None else (" ".join(map(str, a[c])) if c == "seeds" else a[c]) for c in cols])


def markdown_table(aggs: list[dict[str, Any]]) -> str:
    """Aggregate table as GitHub markdown; violating values are bold and marked ✗."""
    cols = [(c, h) for c, h in AGG_COLUMNS if not (c == "variant" and len({a["variant"] for a in aggs}) <= 1)]
    lines = ["| " + " | ".join(h for _, h in cols) + " |",
             "|" + "|".join("---" if c in CELL_KEYS else "---:" for c, _ in cols) + "|"]
    for a in aggs:
        cells = []
        for c, _ in cols:
            t = _cell_text(a, c)
            cells.append(f"**{t}**" if t.endswith("✗") else t)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def rich_table(aggs: list[dict[str, Any]], title: str):
    from rich.table import Table

    cols = [(c, h) for c, h in AGG_COLUMNS if not (c == "variant" and len({a["variant"] for a in aggs}) <= 1)]
    t = Table(title=title, box=None, header_style="bold")
    for c, h in cols:
        t.add_column(h, justify="left" if c in CELL_KEYS else "right")
    for a in aggs:
        cells = []
        for c, _ in cols:
            s = _cell_text(a, c)
            if s.endswith("✗"):
                s = f"[red]{s}[/red]"
            elif c.startswith("viol_runs_") and a[c]:
                s = f"[yellow]{s}[/yellow]"
            cells.append(s)
        t.add_row(*cells)
    return t


def _scen(a: dict[str, Any]) -> str:
    return f"{a['obstacles']} obs/{a['drones']} dr/LLC {a['llc']}"


def check_claims(aggs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The qualitative claims of spc-notes §6.2 (pass criteria: 1, 3, 4 on the median; 2 as an ordering).

    Evaluated per variant on whatever cells the bench ran, so a reduced sweep grid is judged on its own cells.
    Returns one dict per (variant, claim): holds (True/False/None = not evaluable), summary, evidence.
    """
    out: list[dict[str, Any]] = []
    variants = list(dict.fromkeys(a["variant"] for a in aggs))
    for v in variants:
        cells = [a for a in aggs if a["variant"] == v]
        spc = [a for a in cells if a["controller"] == "spc"]
        pfc = [a for a in cells if a["controller"] == "pfc"]

        def add(n: int, holds: bool | None, summary: str, evidence: str, v: str = v) -> None:
            out.append({"variant": v, "claim": n, "holds": holds, "summary": summary, "evidence": evidence})

        bad = [a for a in spc if _viol("min_dist_min", a["min_dist_min_median"], a["dist_thr"])]
        worst = [a for a in spc if a["viol_runs_dist_thr"]]
        add(1, (len(bad) <= 1) if spc else None, "SPC meets dist_thr in every scenario but at most one (median)",
            f"{len(bad)}/{len(spc)} SPC cells with median min dist_min < dist_thr"
            + (f" ({', '.join(_scen(a) for a in bad)})" if bad else "")
            + f"; {sum(a['viol_runs_dist_thr'] for a in spc)}/{sum(a['runs'] for a in spc)} SPC runs violate it"
            + (f" (in {', '.join(_scen(a) for a in worst)})" if worst else ""))

        parts, ok2 = [], bool(spc and pfc)
        obst = sorted({a["obstacles"] for a in cells if a["obstacles"] > 0})
        pfc_by_llc: dict[str, int] = {}
        for llc in sorted({a["llc"] for a in cells}):
            counts = {}
            for ctrl in CONTROLLERS:
                cs = [a for a in cells if a["llc"] == llc and a["controller"] == ctrl and a["obstacles"] > 0]
                counts[ctrl] = (sum(a["viol_runs_dist_thr"] for a in cs), sum(a["viol_runs_clear_thr"] for a in cs),
                                sum(a["runs"] for a in cs))
            (sd, sc, sn), (pd, pc, pn) = counts["spc"], counts["pfc"]
            pfc_by_llc[llc] = pd + pc
            ok2 = ok2 and sn > 0 and pn > 0 and pd + pc > sd + sc
            parts.append(f"LLC {llc}: runs violating dist_thr / clear_thr — SPC {sd}/{sn}, {sc}/{sn}; "
                         f"PFC {pd}/{pn}, {pc}/{pn}")
        b_worse = pfc_by_llc.get("B", 0) > pfc_by_llc.get("A", 0) if {"A", "B"} <= set(pfc_by_llc) else None
        if b_worse is not None:
            parts.append(f"PFC with LLC B {'worse' if b_worse else 'NOT worse'} than with LLC A "
                         f"({pfc_by_llc['B']} vs {pfc_by_llc['A']} violations)")
        add(2, (ok2 and b_worse is not False) if obst and spc and pfc else None,
            "in obstacle scenarios PFC violates dist_thr/clear_thr more often than SPC, for both LLCs, worse with B",
            "; ".join(parts) if obst else "no obstacle scenarios in this bench")

        s3 = [a for a in spc if a["obstacles"] == 3]
        bad3 = [a for a in s3 if _viol("min_clear_obj", a["min_clear_obj_median"], a["clear_thr"])]
        s11 = [a for a in spc if a["obstacles"] == 11]
        bad11 = [a for a in s11 if _viol("min_clear_obj", a["min_clear_obj_median"], a["clear_thr"])]
        ev = (f"3 obstacles: {len(bad3)}/{len(s3)} SPC cells with median min clear_obj < clear_thr"
              + (f" ({', '.join(_scen(a) for a in bad3)})" if bad3 else "")
              + f", {sum(a['viol_runs_clear_thr'] for a in s3)}/{sum(a['runs'] for a in s3)} runs violate it")
        if s11:
            ev += (f"; 11 obstacles (violation allowed with LLC A): {len(bad11)}/{len(s11)} cells on the median"
                   + (f" ({', '.join(_scen(a) for a in bad11)})" if bad11 else "")
                   + f", {sum(a['viol_runs_clear_thr'] for a in s11)}/{sum(a['runs'] for a in s11)} runs")
        b11 = [a for a in bad11 if a["llc"] == "B"]
        add(3, (not bad3 and not b11) if s3 or s11 else None,
            "SPC keeps clear_thr with 3 obstacles (median); with 11 only LLC A may violate it", ev)

        bad4 = [a for a in spc if _viol("max_comp_max", a["max_comp_max_median"], a["comp_thr"])]
        wmax = max((a["max_comp_max_worst"] for a in spc if a["max_comp_max_worst"] is not None), default=None)
        pmax = max((a["max_comp_max_worst"] for a in pfc if a["max_comp_max_worst"] is not None), default=None)
        add(4, (not bad4) if spc else None, "SPC keeps comp_max below comp_thr everywhere (median)",
            f"{len(bad4)}/{len(spc)} SPC cells with median max comp_max > comp_thr; worst SPC run "
            + ("—" if wmax is None else f"{wmax:.2f} m") + ", worst PFC run " + ("—" if pmax is None else
                                                                                  f"{pmax:.2f} m")
            + f"; {sum(a['viol_runs_comp_thr'] for a in spc)} SPC / {sum(a['viol_runs_comp_thr'] for a in pfc)} "
              "PFC runs exceed it")
    return out


def claims_markdown(aggs: list[dict[str, Any]]) -> str:
    lines = ["| variant | claim | holds | evidence |", "|---|---|---|---|"]
    for c in check_claims(aggs):
        holds = {True: "yes", False: "**no**", None: "n/a"}[c["holds"]]
        lines.append(f"| {c['variant']} | ({c['claim']}) {c['summary']} | {holds} | {c['evidence']} |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------- CLI


def _int_list(s: str) -> list[int]:
    try:
        return [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None


def _choice_list(choices: Sequence[str], upper: bool) -> Callable[[str], list[str]]:
    def parse(s: str) -> list[str]:
        items = [x.strip().upper() if upper else x.strip().lower() for x in s.split(",") if x.strip()]
        bad = [x for x in items if x not in choices]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"expected a comma-separated subset of {','.join(choices)}, got {s!r}")
        return items
    return parse


def register(sub: Any) -> None:
    """Add the `bench` subcommand to the `cfflock` argparse subparsers."""
    b = sub.add_parser("bench", help="run the paper's SPC-vs-PFC grid (spc-notes §6): table, figure, JSON lines")
    b.add_argument("--obstacles", type=_int_list, help="obstacle scenarios, subset of 0,3,11 (default: all)")
    b.add_argument("--drones", type=_int_list, help="flock sizes, subset of 4,9,15,30 (default: all)")
    b.add_argument("--llc", type=_choice_list(LLCS, True), help="A,B (default: both)")
    b.add_argument("--controller", type=_choice_list(CONTROLLERS, False), help="spc,pfc (default: both)")
    b.add_argument("--seeds", type=int, default=None, help="seeds 0..K-1 per cell (default 5)")
    b.add_argument("--seed-list", type=_int_list, help="explicit seeds, e.g. 3,7,11")
    b.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="mission override for every run, e.g. controller.params.eps=0.05 or sim.noise.mode=lps")
    b.add_argument("--sweep", choices=sorted(SWEEPS), help="robustness sweep: rate (10/20/50/100 Hz), "
                   "noise (paper vs lps), variant (default vs paper-literal SPC)")
    b.add_argument("--short", action="store_true", help="use a 20 s timeline instead of the paper's 93 s")
    b.add_argument("--quick", action="store_true",
                   help="CI subset: obstacles 0,3 x 4 drones x LLC A x spc,pfc x 1 seed (about 10 s)")
    b.add_argument("--out", help="output directory (default bench-out/<timestamp>)")
    b.add_argument("--jobs", type=int, default=None, help="local worker processes (default: all cores)")
    b.add_argument("--dask", metavar="ADDRESS", help="run on an existing Dask scheduler, e.g. tcp://host:8786")
    b.add_argument("--llc-model", action="append", metavar="FIELD=VALUE",
                   help="diagnostic: change the mock LLC model of the selected LLC(s), e.g. zeta_xy=0.35 "
                        "(fields of cfflock.sim.llc.LLCModel)")
    b.add_argument("--no-figure", action="store_true", help="skip the PNG figure")
    b.add_argument("--from", dest="from_runs", metavar="RUNS.jsonl",
                   help="do not run: re-aggregate the rows of an earlier bench (table, claims, figure)")
    b.set_defaults(func=cmd_bench)


def plan_from_args(args: argparse.Namespace) -> Plan:
    from cfflock.cli import UsageError, _parse_set

    overrides = _parse_set(args.set)
    if args.seeds is not None and args.seed_list:
        raise UsageError("give --seeds or --seed-list, not both")
    if args.seeds is not None and args.seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {args.seeds}")
    quick = args.quick
    seeds = args.seed_list or list(range(args.seeds if args.seeds is not None else (1 if quick else 5)))
    for name, given, allowed in (("--obstacles", args.obstacles, OBSTACLES), ("--drones", args.drones, DRONES)):
        bad = [x for x in given or [] if x not in allowed]
        if bad:
            raise UsageError(f"{name} {','.join(map(str, bad))}: expected a subset of "
                             f"{','.join(map(str, allowed))}")
    llc_model: dict[str, float] = {}
    from dataclasses import fields as dc_fields

    from cfflock.sim.llc import LLCModel

    known = {f.name for f in dc_fields(LLCModel)}
    for item in args.llc_model or []:
        key, _, value = item.partition("=")
        try:
            llc_model[key.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--llc-model {item!r}: expected FIELD=NUMBER, e.g. zeta_xy=0.35") from None
        if key.strip() not in known:
            raise UsageError(f"--llc-model {item!r}: unknown field; known: {', '.join(sorted(known))}")
    if args.short:
        overrides = {"timeline": SHORT_TIMELINE, **overrides}
    return Plan(
        obstacles=args.obstacles or ([0, 3] if quick else list(OBSTACLES)),
        drones=args.drones or ([4] if quick else list(DRONES)),
        llcs=args.llc or (["A"] if quick else list(LLCS)),
        controllers=args.controller or list(CONTROLLERS),
        seeds=seeds,
        variants=SWEEPS[args.sweep] if args.sweep else [("default", {})],
        overrides=overrides,
        llc_model=llc_model,
    )


def make_executor(args: argparse.Namespace) -> tuple[Executor, Callable[[], None], str]:
    """A process pool (default) or a Dask cluster's executor; returns (executor, close, description)."""
    if args.dask:
        from cfflock.cli import UsageError

        try:
            from dask.distributed import Client
        except ImportError:
            raise UsageError("--dask needs dask[distributed]: pip install 'dask[distributed]'") from None
        try:
            client = Client(args.dask, timeout=10)
        except (OSError, TimeoutError) as exc:
            raise UsageError(f"--dask {args.dask}: cannot connect ({exc})") from None
        ex = client.get_executor()

        def close() -> None:
            ex.shutdown(wait=True)
            client.close()

        return ex, close, f"dask {args.dask}"
    from concurrent.futures import ProcessPoolExecutor

    jobs = args.jobs or os.cpu_count() or 1
    if jobs < 1:
        from cfflock.cli import UsageError

        raise UsageError(f"--jobs must be at least 1, got {jobs}")
    pool = ProcessPoolExecutor(max_workers=jobs)
    return pool, lambda: pool.shutdown(wait=True), f"process pool, {jobs} workers"


def write_outputs(out: Path, plan: Plan, rows: list[dict[str, Any]], meta: dict[str, Any],
                  figure: bool = True) -> list[dict[str, Any]]:
    """runs.jsonl (sorted by key), aggregate.csv/.md, meta.json and metrics.png; returns the aggregates."""
    out.mkdir(parents=True, exist_ok=True)
    rows = sorted(rows, key=plan.sort_key())
    with (out / "runs.jsonl").open("w") as fh:
        for r in rows:
            fh.write(json.dumps(r, sort_keys=True) + "\n")
    aggs = aggregate(rows)
    write_csv(out / "aggregate.csv", aggs)
    (out / "aggregate.md").write_text(f"<!-- {meta['command']} -->\n\n" + markdown_table(aggs))
    (out / "claims.md").write_text(f"<!-- {meta['command']} -->\n\n" + claims_markdown(aggs))
    (out / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    if figure:
        from cfflock.lab.bench_plot import plot_metrics

        plot_metrics(aggs, out / "metrics.png", title=meta["command"])
    return aggs


def cmd_bench(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    con = Console(stderr=True)
    out = Path(args.out or Path("bench-out") / time.strftime("%Y%m%d-%H%M%S"))
    command = "cfflock bench " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["bench"] else "cfflock bench"
    if args.from_runs:
        rows, plan = load_rows(Path(args.from_runs))
        meta = {"command": command, "from": str(args.from_runs), "runs": len(rows)}
        wall, where = None, f"rows of {args.from_runs}"
    else:
        plan = plan_from_args(args)
        validate(plan)  # MissionError / UsageError -> one line, exit 2 (cli.main)
        specs = plan.specs()
        import cfflock.flight.session  # noqa: F401 - forked workers then share the parent's code, not a later edit

        executor, close, where = make_executor(args)
        con.print(f"bench: {len(specs)} runs ({len(specs) // len(plan.seeds)} cells × {len(plan.seeds)} seeds) "
                  f"on {where} → {out}")
        out.mkdir(parents=True, exist_ok=True)
        partial = out / "runs.partial.jsonl"  # completion order; lets a long grid be watched or salvaged
        started = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime())
        code = _git_state()  # before the runs: workers import the code as it is now
        t0 = time.perf_counter()
        try:
            with Progress(TextColumn("[bold]bench"), BarColumn(), MofNCompleteColumn(), TextColumn("elapsed"),
                          TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                          TextColumn("{task.description}"), console=con, transient=False) as prog, \
                    partial.open("w") as fh:
                task = prog.add_task("", total=len(specs))

                def on_done(row: dict[str, Any]) -> None:
                    fh.write(json.dumps(row, sort_keys=True) + "\n")
                    fh.flush()
                    prog.update(task, advance=1, description=f"last: {row['variant']} obs{row['obstacles']} "
                                f"N{row['drones']} {row['llc']} {row['controller']} s{row['seed']} {row['outcome']}")

                rows = run_plan(specs, executor, on_done)
        finally:
            close()
        wall = time.perf_counter() - t0
        partial.unlink(missing_ok=True)
        meta = {"command": command, "executor": where, "runs": len(specs), "wall_time_s": round(wall, 2),
                "cpu_count": os.cpu_count(), "started": started, "run_wall_s_by_drones": _cost_by_size(rows),
                **code}
    aggs = write_outputs(out, plan, rows, meta, figure=not args.no_figure)
    wide = Console() if sys.stdout.isatty() else Console(width=200)
    when = f" in {wall:.1f} s" if wall is not None else ""
    wide.print(rich_table(aggs, f"cfflock bench: {len(rows)} runs{when} ({where})"))
    wide.print(claims_markdown(aggs))
    con.print(f"wrote {out}/runs.jsonl, aggregate.csv, aggregate.md, claims.md"
              + ("" if args.no_figure else ", metrics.png"))
    errors = [r for r in rows if r["outcome"] == "error"]
    if errors:
        con.print(f"[red]{len(errors)} runs raised; first: {errors[0]['reason']}[/red]")
        return 1
    return 0


def load_rows(path: Path) -> tuple[list[dict[str, Any]], Plan]:
    """Rows of an earlier runs.jsonl and a Plan whose variant order is the file's (for --from)."""
    from cfflock.cli import UsageError

    try:
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError) as exc:
        raise UsageError(f"--from {path}: cannot read bench rows ({exc})") from None
    if not rows:
        raise UsageError(f"--from {path}: no rows")
    variants: dict[str, None] = {}
    for r in rows:
        variants.setdefault(r["variant"], None)
    uniq = sorted
    plan = Plan(obstacles=uniq({r["obstacles"] for r in rows}), drones=uniq({r["drones"] for r in rows}),
                llcs=uniq({r["llc"] for r in rows}), controllers=[c for c in CONTROLLERS if any(
                    r["controller"] == c for r in rows)], seeds=uniq({r["seed"] for r in rows}),
                variants=[(v, {}) for v in variants])
    return rows, plan


def _git_state() -> dict[str, Any]:
    """The code version that produced the numbers (a run is only reproducible against it)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "cfflock", "missions"],
                               cwd=root, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"git_head": head.stdout.strip(), "git_dirty": [ln[3:] for ln in dirty.stdout.splitlines()]}


def _cost_by_size(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean and max wall time per run, by flock size (the per-run cost figure in docs/performance.md)."""
    out: dict[str, dict[str, float]] = {}
    for n in sorted({r["drones"] for r in rows}):
        w = [r["wall_time_s"] for r in rows if r["drones"] == n and r.get("wall_time_s") is not None]
        rt = [r["realtime_factor"] for r in rows if r["drones"] == n and r.get("realtime_factor") is not None]
        cpu = [r["cpu_time_s"] for r in rows if r["drones"] == n and r.get("cpu_time_s") is not None]
        if w:
            out[str(n)] = {"runs": len(w), "mean_s": round(statistics.fmean(w), 3), "max_s": round(max(w), 3),
                           "median_realtime_factor": round(statistics.median(rt), 2) if rt else math.nan,
                           "mean_cpu_s": round(statistics.fmean(cpu), 3) if cpu else math.nan}
    return out


def comparable(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without the machine-dependent timing fields (for comparing executors)."""
    return [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in rows]


__all__ = ["RunSpec", "Plan", "run_one", "run_plan", "aggregate", "markdown_table", "write_outputs", "register",
           "SWEEPS", "SHORT_TIMELINE", "comparable"]
