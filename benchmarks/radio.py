"""Radio benchmark: 9 virtual Crazyflies (subprocess) through real cflib and `CflibRadio`.

UDP (default): 50 Hz log blocks + 30 Hz position set-points + 4 Hz keep-alives per drone for ~20 s. Reports
the delivered log rate per drone against the nominal rate, the set-point rate that left the sender threads,
the ground station's CPU (process_time of this process / wall; cflib's threads live here, the fleet does
not), and the latency from an estimate's arrival (cflib callback) to the set-point it triggered leaving
cflib's `send_position_setpoint` (p50/p99), measured in a small loop that answers as soon as poll() returns.

`--dongles`: the same drones behind virtual Crazyradios (`cfflock.sim.vcf.dongle`), addressed as in
missions/hover9.yaml (3 dongles, 3 drones each, one channel per dongle): cflib's real radio driver polls
them, and the figures are the dongle transactions it spends (per dongle and per link, the share that
carried data each way), at the mission's rates unless `--log-hz/--sp-hz/--ka-hz` say otherwise.

    python benchmarks/radio.py [--seconds 20] [--drones 9] [--write]
    python benchmarks/radio.py --dongles [--transaction-ms 2.0] [--log-hz 20 --sp-hz 20 --ka-hz 10]

`--write` appends the UDP figures and the command to docs/performance.md under `## Radio`.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cfflock.clock import WallClock  # noqa: E402
from cfflock.mission import load_mission  # noqa: E402
from cfflock.radio.base import LinkState  # noqa: E402
from cfflock.radio.cflib_link import period_ms  # noqa: E402
from cfflock.radio.cflibradio import CflibRadio  # noqa: E402
from cfflock.sim.vcf.client import free_base_port, spawn_fleet  # noqa: E402

LOG_HZ, SP_HZ, KA_HZ = 50.0, 30.0, 4.0
WARMUP_S = 2.0


def _proc_cpu_s(pid: int) -> float | None:
    """utime + stime of another process (Linux), to show what the virtual fleet costs."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def run(seconds: float, drones: int, base_port: int, dongles: bool = False, transaction_ms: float = 2.0,
        rates: tuple[float, float, float] = (LOG_HZ, SP_HZ, KA_HZ)) -> dict:
    log_hz, sp_hz, ka_hz = rates
    cache = tempfile.mkdtemp(prefix="cfflock-bench-toc-")
    base_port = base_port or free_base_port(drones)
    text = re.sub(r"udp://127\.0\.0\.1:(\d+)", lambda m: f"udp://127.0.0.1:{int(m.group(1)) - 19850 + base_port}",
                  (ROOT / "missions" / "hover9-vcf.yaml").read_text())
    vd = None
    if dongles:  # hover9's radio:// URIs, each routed to its virtual drone's UDP port
        from cfflock.mission.schema import RADIO_URI
        from cfflock.sim.vcf.dongle import VirtualDongles

        text = (ROOT / "missions" / "hover9.yaml").read_text()
        routes = {}
        for k, m in enumerate(re.finditer(r"radio://\S+?(?=[,}\s])", text)):
            u = RADIO_URI.match(m.group(0))
            routes[(int(u["dongle"]), int(u["channel"]), bytes.fromhex(u["address"].rjust(10, "0")))] = base_port + k
        vd = VirtualDongles(routes, transaction_s=transaction_ms / 1000.0)
        vd.install()
    mpath = Path(cache) / "bench-mission.yaml"
    mpath.write_text(text)
    # the fleet runs this checkout's cfflock, as this script does (not whatever is pip-installed)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    proc, uris = spawn_fleet(drones, base_port, ["--mission", str(mpath)], env=env)
    try:
        mission = load_mission(mpath, overrides={
            "radio.log_rate_hz": log_hz, "controller.rate_hz": sp_hz, "radio.cache_dir": cache})
        if mission.n != drones:
            raise SystemExit(f"missions/hover9-vcf.yaml has {mission.n} drones; run with --drones {mission.n}")
        clock = WallClock()
        radio = CflibRadio(mission, clock, trace=True)
        t0 = time.perf_counter()
        links = radio.open(10.0)
        t_open = time.perf_counter() - t0
        bad = [info.detail for info in links.values() if info.state is not LinkState.UP]
        if bad:
            raise SystemExit("links not up: " + "; ".join(bad))
        hover = np.array([d.spawn for d in mission.drones])
        credit = np.zeros(drones)
        calls: list[dict[int, float]] = [dict() for _ in range(drones)]  # seq -> t_recv of the trigger
        seq = np.zeros(drones, dtype=int)
        n_est = np.zeros(drones, dtype=int)
        next_ka = clock.now()
        t_start = clock.now()
        t_meas0 = t_start + WARMUP_S
        t_end = t_meas0 + seconds
        cpu0 = wall0 = None
        fleet_cpu0 = None
        while True:
            now = clock.now()
            if cpu0 is None and now >= t_meas0:
                cpu0, wall0, fleet_cpu0 = time.process_time(), time.perf_counter(), _proc_cpu_s(proc.pid)
                n_est[:] = 0
                if vd is not None:
                    vd.reset_counts()
            if now >= t_end:
                break
            for e in radio.poll():
                i = e.drone
                if cpu0 is not None:
                    n_est[i] += 1
                credit[i] += sp_hz / log_hz
                if credit[i] >= 1.0:
                    credit[i] -= 1.0
                    calls[i][int(seq[i])] = e.t_recv if cpu0 is not None else np.nan
                    seq[i] += 1
                    radio.send_position(i, hover[i], 0.0)
            if now >= next_ka:
                next_ka += 1.0 / ka_hz
                for i in range(drones):
                    radio.keepalive(i)
            time.sleep(0.001)
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        counts = None if vd is None else {d: c for d, c in vd.counts.items()}
        fleet_cpu1 = _proc_cpu_s(proc.pid)
        lat, sent_in_window, coalesced = [], defaultdict(int), 0
        for name, s, _t_enq, t_sent in list(radio.trace):
            i = next(k for k, d in enumerate(mission.drones) if d.id == name)
            t_trig = calls[i].get(s, np.nan)
            if t_sent is None:
                coalesced += 1
                continue
            if np.isfinite(t_trig):
                lat.append(t_sent - t_trig)
                sent_in_window[i] += 1
        stats = radio.stats()
        radio.close()
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except Exception:  # noqa: BLE001
            proc.kill()
    nominal = 1000.0 / period_ms(log_hz)
    rates = n_est / wall
    lat_ms = np.array(lat) * 1e3
    return {
        "drones": drones, "seconds": round(wall, 1), "open_s": t_open,
        "log_nominal_hz": nominal, "log_rates_hz": rates.tolist(),
        "log_pct_min": 100 * rates.min() / nominal, "log_pct_mean": 100 * rates.mean() / nominal,
        "sp_rate_hz": [sent_in_window[i] / wall for i in range(drones)],
        "sp_coalesced": coalesced,
        "cpu_core": cpu / wall,
        "fleet_cpu_core": None if fleet_cpu0 is None or fleet_cpu1 is None else (fleet_cpu1 - fleet_cpu0) / wall,
        "lat_p50_ms": float(np.percentile(lat_ms, 50)), "lat_p99_ms": float(np.percentile(lat_ms, 99)),
        "lat_max_ms": float(lat_ms.max()),
        "errors": sum(len(s.get("errors", [])) for s in stats.values()),
        "rates": (log_hz, sp_hz, ka_hz), "transaction_ms": transaction_ms if dongles else None,
        "dongles": None if counts is None else {
            d: {"transactions_hz": c.transactions / wall, "busy": c.busy_s / wall,
                "links": [{"transactions_hz": lc.transactions / wall, "up_data_hz": lc.up_data / wall,
                           "down_data_hz": lc.down_data / wall} for lc in c.links.values()]}
            for d, c in sorted(counts.items())},
    }


def report(r: dict) -> str:
    sp = np.array(r["sp_rate_hz"])
    fleet = "n/a" if r["fleet_cpu_core"] is None else f"{r['fleet_cpu_core']:.2f} core"
    log_hz, sp_hz, ka_hz = r["rates"]
    dongle_rows = []
    for d, c in (r["dongles"] or {}).items():
        links = c["links"]
        tr = [lk["transactions_hz"] for lk in links]
        up = [lk["up_data_hz"] for lk in links]
        down = [lk["down_data_hz"] for lk in links]
        dongle_rows.append(
            f"| dongle {d} ({len(links)} links) | {c['transactions_hz']:.0f} transactions/s ({100 * c['busy']:.0f} % "
            f"busy); per link {min(tr):.0f}–{max(tr):.0f}/s, carrying data up {min(up):.0f}–{max(up):.0f}/s and "
            f"down {min(down):.0f}–{max(down):.0f}/s; the rest are null polls |")
    link = ("udp://127.0.0.1" if r["transaction_ms"] is None else
            f"virtual Crazyradios, {r['transaction_ms']:g} ms per transaction, hover9's radio:// addresses")
    return "\n".join([
        f"| drones | {r['drones']} (subprocess `cfflock vcf`, {link}) |",
        "|---|---|",
        f"| rates per drone | {log_hz:g} Hz log, {sp_hz:g} Hz set-points, {ka_hz:g} Hz keep-alives, "
        "cflib's 10 Hz ping |",
        *dongle_rows,
        f"| measured | {r['seconds']} s after {WARMUP_S:g} s warm-up; links up in {r['open_s']:.2f} s (9 in parallel, "
        "fresh TOC cache) |",
        f"| log rate per drone | {min(r['log_rates_hz']):.1f}–{max(r['log_rates_hz']):.1f} Hz of "
        f"{r['log_nominal_hz']:g} Hz nominal: min {r['log_pct_min']:.1f} %, mean {r['log_pct_mean']:.1f} % |",
        f"| set-points sent per drone | {sp.min():.1f}–{sp.max():.1f} Hz (target {sp_hz:g} Hz); "
        f"{r['sp_coalesced']} coalesced |",
        f"| ground-station CPU | {r['cpu_core']:.2f} core (process_time / wall; virtual fleet: {fleet}) |",
        f"| estimate arrival → set-point sent | p50 {r['lat_p50_ms']:.2f} ms, p99 {r['lat_p99_ms']:.2f} ms, "
        f"max {r['lat_max_ms']:.1f} ms |",
        f"| send errors | {r['errors']} |",
    ])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--drones", type=int, default=9)
    ap.add_argument("--base-port", type=int, default=None, help="default: free ports")
    ap.add_argument("--write", action="store_true", help="append the figures to docs/performance.md")
    ap.add_argument("--dongles", action="store_true", help="through virtual Crazyradios, 3 drones per dongle")
    ap.add_argument("--transaction-ms", type=float, default=2.0, help="one dongle transaction (Crazyradio PA: 2)")
    ap.add_argument("--log-hz", type=float, help="default: 50 (UDP) or the mission's (--dongles)")
    ap.add_argument("--sp-hz", type=float, help="default: 30 (UDP) or the mission's (--dongles)")
    ap.add_argument("--ka-hz", type=float, help="default: 4 (UDP) or the mission's (--dongles)")
    args = ap.parse_args()
    if args.dongles:
        m = load_mission(ROOT / "missions" / "hover9.yaml")
        dflt = (m.spec.radio.log_rate_hz, m.spec.controller.rate_hz, m.spec.safety.keepalive_hz)
    else:
        dflt = (LOG_HZ, SP_HZ, KA_HZ)
    rates = tuple(v if v is not None else d for v, d in zip((args.log_hz, args.sp_hz, args.ka_hz), dflt, strict=True))
    r = run(args.seconds, args.drones, args.base_port, args.dongles, args.transaction_ms, rates)
    table = report(r)
    print(table)
    if args.write and not args.dongles:
        perf = ROOT / "docs" / "performance.md"
        text = perf.read_text()
        cmd = "python benchmarks/radio.py" + ("" if args.seconds == 20 else f" --seconds {args.seconds:g}") + " --write"
        block = (f"\nCommand: `{cmd}` ({datetime.date.today()}, {platform.python_version()}, shared 2-core machine). "
                 f"9 virtual drones at {LOG_HZ:g} Hz log + {SP_HZ:g} Hz position set-points + {KA_HZ:g} Hz "
                 "keep-alives through real cflib 0.1.34 and `CflibRadio`; the benchmark answers each estimate "
                 "with a set-point (3 of every 5) as soon as `poll()` returns it.\n\n" + table + "\n")
        if "\n## Radio" not in text:
            text = text.rstrip("\n") + "\n\n## Radio\n"
        perf.write_text(text.rstrip("\n") + "\n" + block)
        print(f"appended to {perf}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
