"""Hold a restructuring to bit-identical behaviour: run a fixed set of simulations and compare them.

    python scripts/behaviour_check.py --save scripts/behaviour_reference.json   # before a change
    python scripts/behaviour_check.py --check scripts/behaviour_reference.json  # after it: exit 1 on any diff

The set: `sim --json` of hover9 seeds 1-5, the three paper missions at 9 and 30 drones for both LLCs and
both controllers, one run per fault kind, the `replay --json` summary of one recorded run, and the rows of
`bench --quick`. Fields that measure the machine (wall time, CPU time, real-time factor, log paths and
dates) are dropped; everything else must match exactly. Each case runs the CLI in its own process, so the
check does not depend on any module layout.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
MACHINE_KEYS = {"wall_time_s", "cpu_time_s", "realtime_factor", "log", "path", "file", "start", "start_unix_ns",
                "end", "started", "created", "size_bytes", "lateness_p50", "lateness_p99", "late_ticks",
                "duration_ms", "date", "loop_timing", "timing", "wall_s", "start_time"}

FAULTS = [
    "link_drop@20:cf03:duration=2",
    "silent_link@20:cf03",
    "estimate_freeze@30:cf07",
    "estimate_outliers@20:cf02:rate=0.3,magnitude=1",
    "nonfinite_estimate@25:cf04:duration=1",
    "latency_spike@20:cf05:magnitude=0.3,duration=3",
    "packet_loss@20:rate=0.3,duration=5",
    "battery_sag@20:cf06:magnitude=0.6",
    "controller_exception@30:duration=0.5",
    "loop_stall@25:magnitude=0.6",
]


def cases() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for seed in range(1, 6):
        out[f"hover9 seed {seed}"] = ["sim", "missions/hover9.yaml", "--seed", str(seed)]
    for obs in (0, 3, 11):
        for n in (9, 30):
            for llc in ("A", "B"):
                for ctl in ("spc", "pfc"):
                    out[f"paper_obs{obs} n{n} {llc} {ctl}"] = [
                        "sim", f"missions/paper_obs{obs}.yaml", "--drones", str(n), "--llc", llc, "--controller", ctl]
    for f in FAULTS:
        out[f"fault {f}"] = ["sim", "missions/hover9.yaml", "--seed", "2", "--fault", f]
    return out


def _strip(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in MACHINE_KEYS and "wall" not in k}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "cfflock.cli", *args], cwd=cwd, capture_output=True, text=True,
                          env=env, timeout=900)


def run_sim(args: list[str]) -> dict[str, Any]:
    p = _cli([*args, "--json", "--no-log"], ROOT)
    try:
        out = json.loads(p.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return {"rc": p.returncode, "stderr": p.stderr.strip().splitlines()[-1:] if p.stderr else []}
    return {"rc": p.returncode, "result": _strip(out)}


def run_recorded(tmp: Path) -> dict[str, Any]:
    logs = tmp / "logs"
    p = _cli(["sim", "missions/hover9.yaml", "--seed", "3", "--json", "--log-dir", str(logs)], ROOT)
    files = sorted(logs.glob("*.mcap"))
    if not files:
        return {"rc": p.returncode, "error": "no log"}
    r = _cli(["replay", str(files[0]), "--json"], ROOT)
    try:
        summary = json.loads(r.stdout)
    except json.JSONDecodeError:
        return {"rc": r.returncode, "error": r.stderr[-500:]}
    return {"rc": p.returncode, "replay_rc": r.returncode, "replay": _strip(summary)}


def run_bench(tmp: Path) -> dict[str, Any]:
    out = tmp / "bench"
    p = _cli(["bench", "--quick", "--no-figure", "--jobs", "1", "--out", str(out)], ROOT)
    rows = []
    path = out / "runs.jsonl"
    if path.exists():
        rows = [_strip(json.loads(line)) for line in path.read_text().splitlines() if line.strip()]
    rows.sort(key=lambda r: json.dumps({k: r.get(k) for k in ("obstacles", "drones", "llc", "controller", "seed")},
                                       sort_keys=True))
    return {"rc": p.returncode, "rows": rows}


def collect(jobs: int) -> dict[str, Any]:
    todo = cases()
    with ThreadPoolExecutor(max_workers=jobs) as ex, tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        futs = {name: ex.submit(run_sim, args) for name, args in todo.items()}
        rec = ex.submit(run_recorded, tmp)
        bench = ex.submit(run_bench, tmp)
        results = {name: f.result() for name, f in futs.items()}
        results["recorded hover9 seed 3 (replay --json)"] = rec.result()
        results["bench --quick rows"] = bench.result()
    return results


def diff(a: Any, b: Any, path: str = "") -> list[str]:
    if type(a) is not type(b):
        return [f"{path}: {a!r} != {b!r}"]
    if isinstance(a, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'reference' if k in a else 'now'}")
            else:
                out += diff(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in diff(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", metavar="FILE")
    g.add_argument("--check", metavar="FILE")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    results = collect(a.jobs)
    if a.save:
        Path(a.save).write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
        print(f"saved {len(results)} cases to {a.save}")
        return 0
    ref = json.loads(Path(a.check).read_text())
    now = json.loads(json.dumps(results))  # the same float round trip as the saved file
    bad = 0
    for name in sorted(set(ref) | set(now)):
        d = diff(ref.get(name), now.get(name), name)
        if d:
            bad += 1
            print(f"DIFF {name}:")
            for line in d[:8]:
                print("   ", line)
    print(f"{len(ref)} cases, {bad} differ" + ("" if bad else ": bit-identical"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
