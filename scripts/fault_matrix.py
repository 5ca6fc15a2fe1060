"""Run every fault in every phase, and pairs of faults at once, over a few seeds and write the fault matrix
into docs/safety.md.

    python scripts/fault_matrix.py            # 3 seeds, 2 processes, rewrites the table in docs/safety.md
    python scripts/fault_matrix.py --seeds 0 1 --jobs 1 --out -   # print the table instead

The scenarios and what each run must show are in cfflock.lab.matrix (the same as tests/test_faults.py).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from cfflock.lab import matrix as M

START, END = "<!-- fault-matrix:start -->", "<!-- fault-matrix:end -->"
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(M.ROOT / "docs" / "safety.md"), help="file to update, or - for stdout")
    a = ap.parse_args(argv)
    cases = ([(k, p, s) for k in KINDS for p in M.PHASES for s in a.seeds]
             + [(k, p, s) for k in M.COMBOS for p in M.COMBO_PHASES for s in a.seeds])
    with ProcessPoolExecutor(a.jobs) as pool:
        results = list(pool.map(_one, cases))
    cmd = "python scripts/fault_matrix.py" + ("" if a.seeds == [0, 1, 2] else " --seeds " + " ".join(map(str, a.seeds)))
    text = table(results, cmd)
    if a.out == "-":
        print(text)
    else:
        path = Path(a.out)
        doc = path.read_text()
        head, rest = doc.split(START, 1)
        _, tail = rest.split(END, 1)
        path.write_text(f"{head}{START}\n{text}\n{END}{tail}")
    failed = sum(1 for r in results if r.problems)
    worst = min(r.min_pair for r in results)
    print(f"{len(results)} runs, {failed} with broken promises; closest airborne pair {worst:.3f} m, deepest fence "
          f"excursion {max(r.max_excursion for r in results):.2f} m", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
