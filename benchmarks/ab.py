"""The same simulation by two commits, alternating in the same minutes: speed as a ratio on a VM whose speed drifts.

Run: python benchmarks/ab.py 77b43d0                     (that commit against the working tree, swarm 100 drones)
     python benchmarks/ab.py HEAD~3 --mission missions/paper_obs3.yaml --drones 9 --rounds 6

Each round runs `cfflock sim MISSION --drones N --json`, recorded and with --no-log, first from a checkout of REV
(`git worktree add` in a temporary directory, removed afterwards), then from this tree. Figures are the loop's
wall time (`wall_time_s` of the JSON) and the whole command's (start-up and closing the log included); the
ratios are of the medians. Why: on the shared 2-core VM the same run
took 4.0 s and 6.4 s an hour apart, so only a comparison made side by side, minute by minute, says what a change
did. The outcome and the closest true pair are printed too: a speed-up that changes the flight is not one.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sim(tree: Path, mission: str, drones: int | None, log_dir: str | None) -> dict:
    args = [sys.executable, "-m", "cfflock.cli", "sim", mission, "--json"]
    args += ["--drones", str(drones)] if drones else []
    args += ["--log-dir", log_dir] if log_dir else ["--no-log"]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    p = subprocess.run(args, capture_output=True, text=True, cwd=tree, env=env)
    command_s = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise SystemExit(f"{tree}: cfflock sim failed ({p.returncode}): {p.stderr[-400:]}")
    return {**json.loads(p.stdout), "command_s": command_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rev", help="the baseline commit")
    ap.add_argument("--mission", default="missions/swarm.yaml")
    ap.add_argument("--drones", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=4)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "-q", "--detach", str(base), a.rev], cwd=ROOT, check=True)
        try:
            walls: dict[tuple[str, str], list[float]] = {}
            commands: dict[tuple[str, str], list[float]] = {}
            sim_s = 0.0
            for r in range(a.rounds):
                for name, tree in (("base", base), ("head", ROOT)):
                    for mode, log_dir in (("rec", str(Path(tmp) / "logs")), ("nolog", None)):
                        out = _sim(tree, a.mission, a.drones, log_dir)
                        walls.setdefault((name, mode), []).append(out["wall_time_s"])
                        commands.setdefault((name, mode), []).append(out["command_s"])
                        sim_s = out["wall_time_s"] * out["realtime_factor"]
                        print(f"round {r + 1} {name} {mode:5s} loop {out['wall_time_s']:7.3f} s  command "
                              f"{out['command_s']:7.3f} s  RTF "
                              f"{out['realtime_factor']:6.2f}  {out['outcome']}  pair {out.get('flight_min_pair_m')}",
                              flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT, check=False)
    where = f"{a.mission} --drones {a.drones}, {a.rounds} rounds, {sim_s:.1f} s simulated"
    _report(f"\n{where}, medians of the loop's wall time:", walls, sim_s)
    _report("medians of the whole command (start-up and closing the log included):", commands, sim_s)


def _report(title: str, runs: dict[tuple[str, str], list[float]], sim_s: float) -> None:
    med = {k: statistics.median(v) for k, v in runs.items()}
    print(title)
    for name in ("base", "head"):
        rec, nolog = med[name, "rec"], med[name, "nolog"]
        print(f"  {name}: recorded {rec:.3f} s ({sim_s / rec:.1f}x real time), --no-log {nolog:.3f} s "
              f"({sim_s / nolog:.1f}x), recorded / --no-log {rec / nolog:.2f}x")
    print(f"  head / base: recorded {med['head', 'rec'] / med['base', 'rec']:.2f}x, "
          f"--no-log {med['head', 'nolog'] / med['base', 'nolog']:.2f}x (below 1: the head is faster)")

if __name__ == "__main__":
    main()
