"""Run every fault in every phase, and pairs of faults at once, over a few seeds and write the fault matrix
into docs/safety.md.

    python scripts/fault_matrix.py            # 3 seeds, 2 processes, rewrites the table in docs/safety.md
    python scripts/fault_matrix.py --seeds 0 1 --jobs 1 --out -   # print the table instead
    python scripts/fault_matrix.py --edges    # the take-off-window and pause matrix (316 runs, ~2.5 min)

The scenarios and what each run must show are in cfflock.lab.matrix (the same as tests/test_faults.py) and
cfflock.lab.edges (tests/test_edges.py flies its CI slice).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from cfflock.lab import edges as E
from cfflock.lab import matrix as M

START, END = "<!-- fault-matrix:start -->", "<!-- fault-matrix:end -->"
EDGES_START, EDGES_END = "<!-- edges:start -->", "<!-- edges:end -->"
KINDS = M.FAULT_KINDS + M.EXTRA_KINDS + ("none",)


def _one(args: tuple[str, str, int]) -> M.CaseResult:
    return M.run_case(*args)


def _fmt(x: float) -> str:
    return "—" if x == float("inf") else f"{x:.3f}"


def table(results: list[M.CaseResult], command: str) -> str:
    rows = [f"Regenerate: `{command}`", "",
            "| fault | phase | seeds | outcome | min pair in flight (m) | min pair < 0.3 m alt. (m) "
            "| max fence excursion (m) | final states (ground station / truth) | safety events | verdict |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[M.CaseResult]] = {}
    for r in results:
        groups.setdefault((r.kind, r.phase), []).append(r)
    for (kind, phase), rs in groups.items():
        outcomes = Counter(r.outcome for r in rs)
        states = Counter(s for r in rs for s in r.final_states)
        modes = Counter(s for r in rs for s in r.truth_modes)
        events = sorted({k for r in rs for k in r.event_kinds()})
        bad = [f"s{r.seed}: {r.problems[0]}" for r in rs if r.problems]
        rows.append(
            f"| {kind} | {phase} | {','.join(str(r.seed) for r in rs)} "
            f"| {', '.join(f'{k}×{v}' for k, v in sorted(outcomes.items()))} "
            f"| {_fmt(min(r.min_pair for r in rs))} | {_fmt(min(r.min_ground_pair for r in rs))} "
            f"| {max(r.max_excursion for r in rs):.2f} "
            f"| {' '.join(f'{k}:{v}' for k, v in sorted(states.items()))} / "
            f"{' '.join(f'{k}:{v}' for k, v in sorted(modes.items()))} "
            f"| {', '.join(events) or '—'} | {'ok' if not bad else 'FAIL ' + '; '.join(bad)} |")
    return "\n".join(rows)


def _edge(args: tuple) -> E.EdgeResult:
    return E.run(*args)


def edges_table(results: list[E.EdgeResult]) -> str:
    """One row per flight, fault kind and configuration: starts x durations, outcomes, truth."""
    rows = ["Regenerate: `python scripts/fault_matrix.py --edges`", "",
            "| flight | fault | config | starts (s) | durations (s) | runs | outcomes | falls in truth "
            "| closest true airborne pair (m) | final states (truth) | verdict |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str, str], list[E.EdgeResult]] = {}
    for r in results:
        groups.setdefault((r.flight, r.kind, r.config), []).append(r)
    for (flight, kind, config), rs in groups.items():
        outcomes = Counter(r.outcome for r in rs)
        modes = Counter(m for r in rs for m in r.truth_modes)
        bad = [f"{r.t}+{r.duration}: {r.problems[0]}" for r in rs if r.problems]
        rows.append(f"| {flight} | {kind} | {config} | {', '.join(f'{t:g}' for t in sorted({r.t for r in rs}))} "
                    f"| {', '.join(f'{d:g}' for d in sorted({r.duration for r in rs}))} | {len(rs)} "
                    f"| {', '.join(f'{k}×{v}' for k, v in sorted(outcomes.items()))} "
                    f"| {sum(len(r.fell()) for r in rs)} | {_fmt(min(r.min_pair for r in rs))} "
                    f"| {' '.join(f'{k}:{v}' for k, v in sorted(modes.items()))} "
                    f"| {'ok' if not bad else 'FAIL ' + '; '.join(bad[:3])} |")
    return "\n".join(rows)


def _write(path_s: str, start: str, end: str, text: str) -> None:
    if path_s == "-":
        print(text)
        return
    path = Path(path_s)
    head, rest = path.read_text().split(start, 1)
    _, tail = rest.split(end, 1)
    path.write_text(f"{head}{start}\n{text}\n{end}{tail}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(M.ROOT / "docs" / "safety.md"), help="file to update, or - for stdout")
    ap.add_argument("--edges", action="store_true", help="the take-off-window and pause matrix instead")
    a = ap.parse_args(argv)
    if a.edges:
        with ProcessPoolExecutor(a.jobs) as pool:
            er = list(pool.map(_edge, E.cases(full=True)))
        _write(a.out, EDGES_START, EDGES_END, edges_table(er))
        s = E.summary(er)
        print(f"{s['runs']} runs, {s['broken']} with broken promises; {s['lab_falls']} falls in the lab configuration "
              f"({s['streamed_falls']} streamed, reported); closest true airborne pair {s['min_pair_m']:.3f} m",
              file=sys.stderr)
        return 1 if s["broken"] else 0
    cases = ([(k, p, s) for k in KINDS for p in M.PHASES for s in a.seeds]
             + [(k, p, s) for k in M.COMBOS for p in M.COMBO_PHASES for s in a.seeds])
    with ProcessPoolExecutor(a.jobs) as pool:
        results = list(pool.map(_one, cases))
    cmd = "python scripts/fault_matrix.py" + ("" if a.seeds == [0, 1, 2] else " --seeds " + " ".join(map(str, a.seeds)))
    _write(a.out, START, END, table(results, cmd))
    failed = sum(1 for r in results if r.problems)
    worst = min(r.min_pair for r in results)
    print(f"{len(results)} runs, {failed} with broken promises; closest airborne pair {worst:.3f} m, deepest fence "
          f"excursion {max(r.max_excursion for r in results):.2f} m", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
