"""What the test suite costs on this machine: wall and CPU seconds of the README's test command on a fresh clone
(cold numba cache included), optionally beside busy processes and repeated (issue 21).

    python scripts/suite_cost.py                  # one run on a fresh clone of HEAD
    python scripts/suite_cost.py --busy 2 --runs 3  # beside 2 `yes > /dev/null`, three times
    python scripts/suite_cost.py --top 20         # and the 20 tests that cost the most CPU

Each run clones HEAD into a temporary directory (so the numba cache is cold, as on CI) and runs
`python -m pytest -q` there with that clone first on the path; the figures are the run's own (this process's
waited-for children: pytest, its workers and their subprocesses). The limits: 180 s wall, 300 s CPU.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WALL_LIMIT_S, CPU_LIMIT_S = 180.0, 300.0


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def one_run(warm: bool, top: int) -> tuple[float, float, int, str]:
    """(wall s, CPU s, exit code, pytest's last line) of the README's test command on a fresh clone."""
    with tempfile.TemporaryDirectory(prefix="cfflock-suite-") as tmp:
        clone = Path(tmp) / "cfflock"
        subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(ROOT), str(clone)], check=True)
        env = {**os.environ, "PYTHONPATH": str(clone)}
        env.pop("CFFLOCK_FULL_GRIDS", None)
        if warm:  # the cache a second run on the same checkout finds
            subprocess.run([sys.executable, "-c", "from cfflock import kernel_cache; kernel_cache.warm_up()"],
                           cwd=clone, env=env, check=True)
        if top:
            (cpu_dir := Path(tmp) / "cpu").mkdir()
            env["CFFLOCK_TEST_CPU"] = str(cpu_dir)
        c0, t0 = children_cpu(), time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"], cwd=clone, env=env,
                              capture_output=True, text=True)
        wall, cpu = time.monotonic() - t0, children_cpu() - c0
        lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
        last = lines[-1] if lines else (proc.stderr.strip().splitlines() or [""])[-1]
        if proc.returncode:
            print("\n".join(ln for ln in lines if ln.startswith(("FAILED", "ERROR"))), file=sys.stderr)
        if top:
            rows = []
            for f in cpu_dir.glob("*.tsv"):
                for ln in f.read_text().splitlines():
                    c, w, node = ln.split("\t")
                    rows.append((float(c), float(w), node))
            rows.sort(reverse=True)
            print(f"{'CPU s':>7} {'wall s':>7}  test ({len(rows)} tests, {sum(r[0] for r in rows):.0f} s CPU in tests)")
            for c, w, node in rows[:top]:
                print(f"{c:7.2f} {w:7.2f}  {node}")
        return wall, cpu, proc.returncode, str(last)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--busy", type=int, default=0, help="busy processes (`yes > /dev/null`) beside each run")
    ap.add_argument("--warm", action="store_true", help="compile the numba cache before timing (a second run)")
    ap.add_argument("--top", type=int, default=0, help="list the N tests that cost the most CPU")
    a = ap.parse_args()
    print(f"{os.cpu_count()} cores; {'warm' if a.warm else 'cold'} numba cache; {a.busy} busy processes")
    failed = over = 0
    for k in range(a.runs):
        busy = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(a.busy)]
        try:
            wall, cpu, rc, last = one_run(a.warm, a.top)
        finally:
            for p in busy:
                p.kill()
                p.wait()
        failed += rc != 0
        over += wall > WALL_LIMIT_S or cpu > CPU_LIMIT_S
        print(f"run {k + 1}: {wall:.0f} s wall, {cpu:.0f} s CPU, exit {rc}: {last}", flush=True)
    print(f"{a.runs - failed}/{a.runs} passed; limits {WALL_LIMIT_S:.0f} s wall, {CPU_LIMIT_S:.0f} s CPU "
          f"(on a quiet machine){'' if a.busy else f': {a.runs - over}/{a.runs} within'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
