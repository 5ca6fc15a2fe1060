"""The `cfflock bench` command: arguments to a Plan, an executor, progress, and the files it writes."""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

from cfflock.errors import UsageError
from cfflock.lab.bench import (
    ALL_CONTROLLERS,
    CONTROLLERS,
    DRONES,
    LLCS,
    OBSTACLES,
    SHORT_TIMELINE,
    SWEEPS,
    Plan,
    run_plan,
    validate,
)
from cfflock.lab.bench_report import aggregate, claims_markdown, compare_markdown, markdown_table, rich_table, write_csv
from cfflock.mission.overrides import parse_overrides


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


def _controller_list(s: str) -> list[str]:
    """`--controllers spc,pfc,reynolds,my.module:Name` (or `all` for the four built-ins): registry names."""
    from cfflock import controllers_registry

    items = list(ALL_CONTROLLERS) if s.strip() == "all" else [x.strip() for x in s.split(",") if x.strip()]
    items = [x.lower() if x.lower() in ALL_CONTROLLERS else x for x in items]  # SPC,PFC as before
    if not items:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of controllers, got {s!r}")
    for x in items:
        try:
            controllers_registry.lookup(x)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    if len(set(items)) != len(items):
        raise argparse.ArgumentTypeError(f"a controller is listed twice in {s!r}")
    return items


def register(sub: Any) -> None:
    """Add the `bench` subcommand to the `cfflock` argparse subparsers."""
    b = sub.add_parser("bench", help="run the paper's grid (Brandstaetter et al. 2022, Sec. IV-A; docs/results.md) "
                       "for SPC, PFC or any controllers: table, figure, JSON lines")
    b.add_argument("--obstacles", type=_int_list, help="obstacle scenarios, subset of 0,3,11 (default: all)")
    b.add_argument("--drones", type=_int_list, help="flock sizes, subset of 4,9,15,30 (default: all)")
    b.add_argument("--llc", type=_choice_list(LLCS, True), help="A,B (default: both)")
    b.add_argument("--controllers", "--controller", dest="controller", type=_controller_list, metavar="LIST",
                   help="controllers to compare, e.g. spc,pfc,reynolds,olfati or all (any registered name or "
                        "package.module:Name; default: spc,pfc)")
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
    overrides = parse_overrides(args.set)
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

    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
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
    (out / "controllers.md").write_text(f"<!-- {meta['command']} -->\n\n" + compare_markdown(aggs))
    (out / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    if figure:
        from cfflock.lab.bench_plot import plot_metrics

        plot_metrics(aggs, out / "metrics.png", title=meta["command"])
    return aggs


def cmd_bench(args: argparse.Namespace) -> int:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from cfflock.terminal import console

    con = console(stderr=True)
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
    wide = console()
    when = f" in {wall:.1f} s" if wall is not None else ""
    wide.print(rich_table(aggs, f"cfflock bench: {len(rows)} runs{when} ({where})"))
    wide.print(claims_markdown(aggs))
    if len({a["controller"] for a in aggs}) > 2 or any(a["controller"] not in CONTROLLERS for a in aggs):
        wide.print(compare_markdown(aggs))
    con.print(f"wrote {out}/runs.jsonl, aggregate.csv, aggregate.md, claims.md, controllers.md"
              + ("" if args.no_figure else ", metrics.png"))
    errors = [r for r in rows if r["outcome"] == "error"]
    if errors:
        con.print(f"[red]{len(errors)} runs raised; first: {errors[0]['reason']}[/red]")
        return 1
    return 0


def load_rows(path: Path) -> tuple[list[dict[str, Any]], Plan]:
    """Rows of an earlier runs.jsonl and a Plan whose variant order is the file's (for --from)."""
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
    named = list(dict.fromkeys(r["controller"] for r in rows))
    ctls = [c for c in ALL_CONTROLLERS if c in named] + [c for c in named if c not in ALL_CONTROLLERS]
    plan = Plan(obstacles=uniq({r["obstacles"] for r in rows}), drones=uniq({r["drones"] for r in rows}),
                llcs=uniq({r["llc"] for r in rows}), controllers=ctls, seeds=uniq({r["seed"] for r in rows}),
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
