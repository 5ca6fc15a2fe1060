"""The real path under load (issue 20, item 9): fly hover9-vcf through real cflib beside busy processes, with
the ground station paused at take-off, while flocking and while landing, and judge each run on the virtual
fleet's truth (its own process: modes, crashes, the true closest airborne pair).

    python scripts/real_load.py                 # 10 runs beside 2 busy processes (about 6 minutes)
    python scripts/real_load.py --runs 1 --short   # what CI runs (tests/test_real_load.py)

A run passes when every drone landed in truth (LANDED, no fall: no FALLING transition, no crash), the true
closest airborne pair stayed at or above 0.14 m, and the verdict agrees (a run whose truth shows a fall is
never `completed`). Busy processes are `python -c "while True: pass"`, like `yes > /dev/null`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "hover9-vcf.yaml"
TIMELINE = [{"t": 0.0, "action": "takeoff", "height": 1.2, "duration": 2.0},
            {"t": 2.5, "action": "enable_controller"},
            {"t": 2.5, "action": "set_target", "target": [0.0, 0.0, 1.4]},
            {"t": 5.0, "action": "set_target", "target": [0.0, 0.5, 1.4]},
            {"t": 8.0, "action": "land", "duration": 2.0}]
#: ground-station pauses (s) injected as loop_stall faults: in the take-off and the flocking under the loop-overrun
#: limit (0.3 s: the flight goes on, and no drone may be taken for lost), and a longer one while landing
PAUSES = [(0.4, 0.25), (4.0, 0.25), (8.5, 0.6)]
SHORT_PAUSES = [(0.4, 0.25), (4.0, 0.25)]


def _mission(tmp: Path, base: int) -> Path:
    """hover9-vcf with its URIs moved to `base`, so a run never meets another's drones."""
    text = re.sub(r"udp://127\.0\.0\.1:(\d+)", lambda m: f"udp://127.0.0.1:{int(m.group(1)) - 19850 + base}",
                  MISSION.read_text())
    out = tmp / "hover9-vcf.yaml"
    out.write_text(text)
    return out


def one_run(k: int, pauses: list[tuple[float, float]], tmp: Path) -> dict:
    from cfflock.sim.vcf.client import control, free_base_port, query_truth, spawn_fleet, stop_fleet

    base = free_base_port(9)
    mission = _mission(tmp, base)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", ""))
                                                       if p)}
    proc, _ = spawn_fleet(9, base, ["--mission", str(mission)], env=env)
    logs = tmp / f"logs{k}"
    try:
        control(base, {"op": "closest", "reset": True})
        args = [sys.executable, "-m", "cfflock.cli", "fly", str(mission), "--no-dashboard", "--log-dir", str(logs),
                "--set", "timeline=" + json.dumps(TIMELINE), "--set", f"radio.cache_dir={tmp / 'toc'}"]
        for t, m in pauses:
            args += ["--fault", f"loop_stall@{t}:magnitude={m}"]
        t0 = time.monotonic()
        res = subprocess.run(args, capture_output=True, text=True, timeout=180, cwd=ROOT, env=env)
        wall = time.monotonic() - t0
        time.sleep(1.0)  # falls end, truth settles
        tr = query_truth(base)
        closest = control(base, {"op": "closest"})
        events = control(base, {"op": "events"})["events"]
    finally:
        stop_fleet(proc)
    from cfflock.log.reader import summarize

    logs_found = list(logs.glob("*.mcap"))
    summ = summarize(logs_found[0]) if logs_found else {}
    crashed = {n for n, c in zip(tr["names"], tr["crashes"], strict=True) if c}
    fell = sorted({e.split()[1] for e in events if "-> FALLING" in e} | crashed)
    modes = list(zip(tr["names"], tr["mode"], strict=True))
    landed = [n for n, m in modes if m == "LANDED"]
    problems = []
    if fell:
        problems.append(f"fell in truth: {', '.join(fell)}")
    if len(landed) != 9:
        problems.append(f"not LANDED in truth: {[(n, m) for n, m in modes if m != 'LANDED']}")
    if closest.get("min_dist", 9.0) < 0.14:
        problems.append(f"true airborne pair {closest['min_dist']:.3f} m")
    outcome = summ.get("outcome", "no log")
    if fell and outcome in ("completed", "aborted"):
        problems.append(f"the verdict says {outcome} though {', '.join(fell)} fell")
    return {"run": k, "rc": res.returncode, "outcome": outcome, "reason": summ.get("reason", res.stderr[-300:]),
            "landed": len(landed), "fell": fell, "min_pair_m": closest.get("min_dist"), "wall_s": round(wall, 1),
            "missed_ticks": (summ.get("timing") or {}).get("missed_ticks"), "problems": problems}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--busy", type=int, default=2, help="busy processes beside the ground station")
    ap.add_argument("--short", action="store_true", help="two pauses instead of three (CI)")
    a = ap.parse_args(argv)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(a.busy)]
    rows = []
    try:
        with tempfile.TemporaryDirectory() as d:
            for k in range(a.runs):
                r = one_run(k, SHORT_PAUSES if a.short else PAUSES, Path(d))
                rows.append(r)
                print(json.dumps(r), flush=True)
    finally:
        for p in busy:
            p.kill()
    good = sum(not r["problems"] for r in rows)
    print(f"{good} of {len(rows)} runs with every drone landed and none fallen (truth), beside {a.busy} busy "
          f"processes; closest true airborne pair {min((r['min_pair_m'] or 9.0) for r in rows):.3f} m",
          file=sys.stderr)
    return 0 if good == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
