"""Recorder figures, each against a baseline measured in the same run:

    python benchmarks/recorder.py [--sections sim,scale,fly,kill,latency,live,long] [--reps 3]

* sim: the whole `cfflock sim missions/paper_obs3.yaml --json` command (a subprocess, the log closed and
  renamed included) recorded and with `--no-log`, side by side (alternating, --reps each), at 9, 30 and 100
  drones (100: missions/swarm.yaml, 20 Hz); the ratio of the command's wall time (of the fastest runs, and of
  the medians), of the loop's `wall_time_s` and of the child's CPU time. Goals: <= 1.3x at 9, <= 1.5x at 30.
* scale: the recorder's own cost per tick at 9, 30, 100 and 1000 drones (`--scale-drones`): the real
  RecorderSink and Recorder (every topic, the scene at 10 Hz) fed 20 Hz ticks of synthetic fleet arrays as
  fast as possible, CPU of all threads (time.process_time, the writer thread included, close included) minus the
  same loop without a recorder, per tick, per drone, and as a share of the 50 ms tick of a 20 Hz loop (what a
  flock at >= 1x real time can spend).
* fly: a real-time `cfflock fly missions/hover9.yaml --mock --no-dashboard` (9 drones, 20 Hz), recorded and with
  `--no-log`: the child's CPU time (user + sys) difference over the flight's wall time = the share of one core
  the recorder costs in a real-time flight. Goal: <= 2 %.
* kill: the data a SIGKILL loses. (a) a real `fly --mock` flight killed at a random moment: the newest record's
  log time in the .part against the wall clock at the kill; (b) a bare Recorder child logging /metrics at 500
  Hz. Goal: <= 0.5 s.
* latency: per-call wall time of `Recorder.log()` on a real file, a stuck disk and a full disk, against a bare
  deque append in the same timing loop.
* live: a LiveServer with one client that subscribed and then never reads (TCP backpressure), fed 100 kB
  messages as fast as possible: the time per `log()` (the loop never waits on a viewer) and the process's
  resident memory against the bytes sent (bounded by BACKLOG messages per client, not by the run).
* long: `summarize` of a finished 10-minute 9-drone log and of the same file without footer (linear scan).
"""

from __future__ import annotations

import argparse
import collections
import errno
import io
import json
import os
import random
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cfflock.lab.synthetic import synthetic_run  # noqa: E402
from cfflock.log.reader import load  # noqa: E402
from cfflock.log.summary import summarize  # noqa: E402
from cfflock.log.writer import Recorder  # noqa: E402

TICK_20HZ = 0.05  # s
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "cfflock.cli", *args]


# --------------------------------------------------------------------------------------------- sim


def _timed_cli(command: str, args: list[str]) -> tuple[subprocess.CompletedProcess[str], float, float]:
    """(the finished process, its wall s, its CPU s) of one `cfflock <command> <args>`; exit 0 or 1 expected."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(_cli(command, *args), capture_output=True, text=True, env=ENV, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode not in (0, 1):
        raise SystemExit(f"cfflock {command} failed ({p.returncode}): {p.stderr[-500:]}")
    return p, wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def _sim_once(mission: str, drones: int | None, log_dir: Path | None) -> tuple[float, float, float]:
    """(whole command wall s, loop wall_time_s, the child's CPU s) of one `cfflock sim`."""
    args = [mission, "--json"] + (["--drones", str(drones)] if drones else [])
    args += ["--log-dir", str(log_dir)] if log_dir else ["--no-log"]
    p, wall, cpu = _timed_cli("sim", args)
    out = json.loads(p.stdout)
    if log_dir and not out.get("log_complete", False):
        raise SystemExit(f"incomplete log: {out.get('log')}")
    return wall, out["wall_time_s"], cpu


def sim_section(tmp: Path, sizes: list[int], reps: int) -> None:
    """Alternating runs; the ratios of the fastest of each (the least disturbed by other jobs on a shared
    machine: another process only ever adds time) and, in brackets, of the medians; and the CPU time ratio."""
    goals = {9: 1.3, 30: 1.5}
    print(f"whole `cfflock sim` command, recorded vs --no-log ({reps} alternating runs each; best [median]):")
    for n in sizes:
        mission = "missions/swarm.yaml" if n not in (4, 9, 15, 30) else "missions/paper_obs3.yaml"
        _sim_once(mission, n, None)  # warm the disk cache and numba's
        rec, bare = [], []
        for k in range(reps):
            d = tmp / f"sim{n}_{k}"
            rec.append(_sim_once(mission, n, d))
            bare.append(_sim_once(mission, n, None))
            shutil.rmtree(d, ignore_errors=True)

        def ratio(i: int, f=min, rec=rec, bare=bare) -> float:
            return f(r[i] for r in rec) / f(r[i] for r in bare)
        goal = f" (goal <= {goals[n]}x)" if n in goals else ""
        cw, bw = min(r[0] for r in rec), min(r[0] for r in bare)
        med = statistics.median
        print(f"  {n:4d} drones {Path(mission).name}: command {cw:6.2f} s vs {bw:6.2f} s = {cw / bw:.2f}x "
              f"[{ratio(0, med):.2f}x]{goal}; loop {ratio(1):.2f}x [{ratio(1, med):.2f}x]; CPU {ratio(2):.2f}x")


# --------------------------------------------------------------------------------------------- scale


class _Null:
    """What RecorderSink writes to, doing nothing: the baseline of the scale section."""

    start_unix_ns = 0

    def log(self, topic, t, payload, data=None) -> None:
        pass

    def start(self, start_unix_ns=None) -> None:
        pass


def _ticks(n: int, ticks: int):
    """TickRecords of a flock of n drones at 20 Hz, the arrays moving a little each tick."""
    from cfflock.flight.observers import TickRecord
    from cfflock.radio.base import EstimateBatch, LinkState
    from cfflock.vocab import FLOCK, Phase

    rng = np.random.default_rng(n)
    pos = rng.uniform(-10, 10, (n, 3)) + [0, 0, 12]
    states, links, members = tuple([FLOCK] * n), [LinkState.UP] * n, np.ones(n, bool)
    idx = np.arange(n)
    metrics = {"t": 0.0, "dist_min": 0.5, "comp_max": 2.0, "clear_obj": 1.0, "in_window": True, "n_members": n}
    for k in range(ticks):
        t = k * TICK_20HZ
        pos = pos + rng.normal(0, 0.01, (n, 3))
        est = pos + 0.001
        batch = EstimateBatch(idx, np.full(n, t), np.full(n, t - 0.004), est, np.full(n, 3.9), np.full(n, 3))
        yield TickRecord(tick=k + 1, t=t, t_start=0.0, lag=1e-4, duration=1e-3, missed=0, late=0, phase=Phase.FLOCK,
                         target=np.zeros(3), states=states, links=links, members=members, est=est,
                         est_t=np.full(n, t - 0.01), vbat=np.full(n, 3.9), speed=np.full(n, 0.3), raw=pos + 0.1,
                         sent=pos + 0.1, truth=pos, metrics=metrics, estimates=batch, events=[], step_s=None)


def _feed(mission, n: int, ticks: int, out) -> float:
    """CPU (all threads) of feeding `ticks` prebuilt TickRecords through a RecorderSink into `out` (None: no sink,
    the bare loop over the records), the recorder's close included."""
    from cfflock.flight.observers import RecorderSink

    recs = list(_ticks(n, ticks))  # built before the clock starts: only the recorder is timed
    sink = None
    if out is not None:
        sink = RecorderSink(out, mission)
        sink.log_mission("sim")
        sink.on_start(0.0)
    c0 = time.process_time()
    for r in recs:
        if sink is not None:
            sink.on_tick(r)
    if isinstance(out, Recorder):
        out.close({"outcome": "completed"})
        assert out.complete, out.dropped
    return time.process_time() - c0


def scale_section(tmp: Path, sizes: list[int], seconds: float) -> None:
    from cfflock.flight.observers import scene_hz
    from cfflock.mission import load_mission

    print(f"recorder cost per tick (20 Hz ticks, {seconds:g} s of mission, close included; payloads = the "
          "RecorderSink's building, writer = encoding and writing):")
    for n in sizes:
        m = load_mission(ROOT / "missions" / "swarm.yaml", drones=n)
        ticks = int(seconds / TICK_20HZ)
        base = min(_feed(m, n, ticks, None) for _ in range(2))
        build = min(_feed(m, n, ticks, _Null()) for _ in range(2)) - base
        rec = Recorder(tmp, f"scale{n}", queue_max=10**7)
        cpu = _feed(m, n, ticks, rec) - base
        size = rec.path.stat().st_size
        per = cpu / ticks
        print(f"  {n:5d} drones (scene {scene_hz(n):4.1f} Hz): {1e6 * per:7.1f} µs/tick = payloads "
              f"{1e6 * build / ticks:6.1f} + writer {1e6 * (cpu - build) / ticks:6.1f} ({1e9 * per / n:5.0f} ns/drone);"
              f" {100 * per / TICK_20HZ:5.2f} % of a 20 Hz tick = of a core in real time; log "
              f"{size / 1e6 / seconds:.2f} MB/s")


# --------------------------------------------------------------------------------------------- fly


def _fly_cpu(log_dir: Path | None) -> tuple[float, float]:
    """(child CPU s, wall s) of one real-time `cfflock fly missions/hover9.yaml --mock`."""
    args = ["missions/hover9.yaml", "--mock", "--no-dashboard"]
    args += ["--log-dir", str(log_dir)] if log_dir else ["--no-log"]
    _, wall, cpu = _timed_cli("fly", args)
    return cpu, wall


def fly_section(tmp: Path, reps: int) -> None:
    rec, bare = [], []
    for k in range(reps):
        rec.append(_fly_cpu(tmp / f"fly{k}"))
        bare.append(_fly_cpu(None))
    cr, wr = statistics.median(c for c, _ in rec), statistics.median(w for _, w in rec)
    cb, wb = statistics.median(c for c, _ in bare), statistics.median(w for _, w in bare)
    print(f"real-time `fly missions/hover9.yaml --mock` (9 drones, 20 Hz; median of {reps}): CPU {cr:.2f} s in "
          f"{wr:.1f} s recorded, {cb:.2f} s in {wb:.1f} s with --no-log -> recorder {cr - cb:+.2f} s = "
          f"{100 * (cr - cb) / wr:.2f} % of one core (goal <= 2 %); the flight itself {100 * cb / wb:.1f} %")


# --------------------------------------------------------------------------------------------- kill

KILL_CHILD = textwrap.dedent("""
    import sys, time
    from cfflock.log.writer import Recorder
    rec = Recorder(sys.argv[1], "killme")
    t0 = time.monotonic()
    print(t0, rec.path, flush=True)
    while True:
        t = time.monotonic() - t0
        rec.log("/metrics", t, {"t": t, "dist_min": 0.5, "comp_max": 1.0, "clear_obj": 1.0,
                                "in_window": True, "n_members": 9})
        time.sleep(0.002)
""")


def _newest_ns(path: Path) -> int | None:
    data = load(path, None)
    times = [lt for lst in data.messages.values() for lt, _ in lst]
    return max(times) if times else None


def kill_section(tmp: Path, runs: int) -> None:
    rng = random.Random(1)
    losses = []
    for k in range(runs):  # a real flight: the newest record against the wall clock at the kill
        d = tmp / f"killfly{k}"
        p = subprocess.Popen(_cli("fly", "missions/hover9.yaml", "--mock", "--log-dir", str(d)),
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV, cwd=ROOT)
        try:
            for line in p.stdout:  # not a terminal: one status line a second once the loop runs
                if line.startswith("t="):
                    break
            time.sleep(rng.uniform(2.0, 6.0))
            os.kill(p.pid, signal.SIGKILL)
            t_kill = time.time_ns()
            p.wait(10)
        finally:
            if p.poll() is None:
                p.kill()
        (part,) = list(d.glob("*.mcap.part"))
        newest = _newest_ns(part)
        losses.append((t_kill - newest) / 1e9 if newest else float("inf"))
    print(f"SIGKILL of a real `fly --mock` flight, {runs} kills: newest record {statistics.mean(losses):.3f} s "
          f"(mean), {max(losses):.3f} s (max) older than the kill (goal <= 0.5 s; flush every 0.25 s)")
    losses = []
    for k in range(runs):
        d = tmp / f"kill{k}"
        p = subprocess.Popen([sys.executable, "-c", KILL_CHILD, str(d)], stdout=subprocess.PIPE, text=True,
                             env=ENV, cwd=ROOT)
        try:
            t0_s, path_s = p.stdout.readline().split()
            time.sleep(rng.uniform(1.5, 3.0))
            t_kill = time.monotonic() - float(t0_s)
            os.kill(p.pid, signal.SIGKILL)
            p.wait(10)
        finally:
            if p.poll() is None:
                p.kill()
        ts = [m["t"] for m in load(path_s, ("/metrics",)).payloads("/metrics")]
        losses.append(t_kill - max(ts) if ts else t_kill)
    print(f"SIGKILL of a bare Recorder at 500 msg/s, {runs} kills: mean {statistics.mean(losses):.3f} s, "
          f"max {max(losses):.3f} s lost")


# --------------------------------------------------------------------------------------------- latency


class StuckFile(io.BytesIO):
    """Every write blocks while `gate` is closed."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.gate.set()
        self.stuck = threading.Event()

    def write(self, b):
        if not self.gate.is_set():
            self.stuck.set()
            self.gate.wait()
        return super().write(b)


class FullDisk(io.BytesIO):
    def write(self, b):
        if self.tell() + len(b) > 20_000:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(b)


METRICS = {"t": 0.0, "dist_min": 0.5, "comp_max": 1.0, "clear_obj": 1.0, "in_window": True, "n_members": 9}


class BareQueue:
    """The call shape of Recorder.log() with nothing but the append: the floor of the timing loop."""

    def __init__(self) -> None:
        self.q: collections.deque = collections.deque(maxlen=20_000)  # bounded like the queue, never drained

    def log(self, topic: str, t: float, payload: dict) -> None:
        self.q.append((topic, t, payload))


def _timed(call, n: int) -> list[float]:
    out = []
    pc = time.perf_counter
    for k in range(n):
        t0 = pc()
        call("/metrics", k * 0.001, METRICS)
        out.append(pc() - t0)
    return out


def _fmt(ts: list[float]) -> str:
    q = statistics.quantiles(ts, n=100)
    return f"p50 {1e6 * q[49]:6.2f} µs  p99 {1e6 * q[98]:6.2f} µs  max {1e3 * max(ts):7.3f} ms"


def latency_section(tmp: Path, n: int) -> None:
    print(f"log() latency, {n} calls each (queue_max 20000; a stuck or full disk makes it drop):")
    floor = _timed(BareQueue().log, n)
    rows = {"bare append": floor}
    rec = Recorder(tmp, "fast", flush_interval_s=0.05)
    rows["real file"] = _timed(rec.log, n)
    rec.close({})
    files: list[StuckFile] = []
    rec = Recorder(tmp, "stuck", flush_interval_s=0.05, opener=lambda p: files.append(StuckFile()) or files[-1])
    files[0].gate.clear()
    rec.log("/phase", 0.0, {"t": 0.0, "phase": "preflight", "detail": ""})
    files[0].stuck.wait(30)
    rows["stuck disk"] = _timed(rec.log, n)
    dropped = sum(rec.dropped.values())
    files[0].gate.set()
    rec.close({})
    rec = Recorder(tmp, "full", flush_interval_s=0.05, chunk_size=4096, opener=lambda p: FullDisk())
    rows["full disk"] = _timed(rec.log, n)
    rec.close({})
    again = _timed(BareQueue().log, n)  # the floor once more, warm: keep the lower of the two
    if statistics.quantiles(again, n=100)[98] < statistics.quantiles(floor, n=100)[98]:
        rows["bare append"] = floor = again
    for name, ts in rows.items():
        print(f"  {name:12s} {_fmt(ts)}")
    fp99 = statistics.quantiles(floor, n=100)[98]
    for name in ("real file", "stuck disk", "full disk"):
        ts = rows[name]
        p99 = statistics.quantiles(ts, n=100)[98]
        print(f"  {name}: p99 = {p99 / fp99:.1f}x a bare append, worst = {100 * max(ts) / TICK_20HZ:.2f} % of a "
              f"20 Hz tick")
    print(f"  stuck disk: {dropped} of {n} dropped and counted while the writer was stuck")


# --------------------------------------------------------------------------------------------- live


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def live_section(count: int) -> None:
    import socket

    from cfflock.log.live import BACKLOG, LiveServer

    live = LiveServer("127.0.0.1", 0, name="bench")
    sock = socket.create_connection(("127.0.0.1", live.port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a slow viewer: its socket fills at once
    key = "dGhlIHNhbXBsZSBub25jZQ=="
    sock.sendall(f"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                 f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                 f"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n".encode())
    time.sleep(0.3)
    sock.recv(65536)  # handshake, serverInfo, advertise
    fleet = next(c for t, c in live._channels.items() if t == "/fleet")
    sub = json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": fleet.id()}]}).encode()
    mask = b"\x00\x00\x00\x00"
    hdr = bytes([0x81, 0x80 | 126]) + len(sub).to_bytes(2, "big") if len(sub) > 125 else bytes([0x81, 0x80 | len(sub)])
    sock.sendall(hdr + mask + sub)  # a masked text frame (mask 0: the payload as is); then it never reads again
    deadline = time.monotonic() + 5
    while not live.wants("/fleet") and time.monotonic() < deadline:
        time.sleep(0.01)
    assert live.wants("/fleet"), "the client did not subscribe"
    data = b'{"t":0.0,"x":[' + b",".join(b"1.2345" for _ in range(14_000)) + b"]}"  # ~100 kB
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    worst = 0.0
    for k in range(count):
        c0 = time.perf_counter()
        live.log("/fleet", k * 0.05, {}, data)
        worst = max(worst, time.perf_counter() - c0)
    per = (time.perf_counter() - t0) / count
    rss1 = _rss_mb()
    sent = count * len(data) / 1e6
    print(f"live view, one stalled client: {count} messages of {len(data) / 1e3:.0f} kB ({sent:.0f} MB) in "
          f"{count * per:.2f} s: log() {1e6 * per:.1f} µs each, worst {1e3 * worst:.2f} ms; resident memory "
          f"{rss0:.0f} -> {rss1:.0f} MB (+{rss1 - rss0:.0f} MB; the bound is {BACKLOG} messages = "
          f"{BACKLOG * len(data) / 1e6:.0f} MB per client)")
    sock.close()
    live.close()


# --------------------------------------------------------------------------------------------- long


def long_section(tmp: Path, seconds: float) -> None:
    rec = Recorder(tmp, "long", queue_max=10**8)
    t0 = time.perf_counter()
    info = synthetic_run(rec, seconds, 9, 50.0, scene_hz=10.0)
    gen = time.perf_counter() - t0
    p = info["path"]
    n = sum(info["counts"].values())
    print(f"long log: {seconds:g} s, 9 drones at 50 Hz, {n} messages, {p.stat().st_size / 1e6:.1f} MB "
          f"(written in {gen:.1f} s)")
    best = min(_wall(lambda: summarize(p)) for _ in range(3))
    print(f"  summarize (finished file): {best:.2f} s")
    part = tmp / "cut.mcap.part"
    data = p.read_bytes()
    part.write_bytes(data[: int(len(data) * 0.999)])  # no footer/summary: linear-scan path
    w = _wall(lambda: summarize(part))
    print(f"  summarize (unfinished copy, linear scan of all messages): {w:.2f} s = {w / best:.1f}x the finished file")


def _wall(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sections", default="sim,scale,fly,kill,latency,live,long")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--sim-drones", default="9,30,100")
    ap.add_argument("--scale-drones", default="9,30,100,1000")
    ap.add_argument("--scale-s", type=float, default=60.0, help="mission seconds fed per size")
    ap.add_argument("--calls", type=int, default=100_000, help="log() calls per latency case")
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--long-s", type=float, default=600.0)
    ap.add_argument("--live-messages", type=int, default=5000)
    a = ap.parse_args()
    sections = a.sections.split(",")
    tmp = Path(tempfile.mkdtemp(prefix="cfflock-bench-"))
    try:
        for s in sections:
            if s == "sim":
                sim_section(tmp, [int(x) for x in a.sim_drones.split(",")], a.reps)
            elif s == "scale":
                scale_section(tmp, [int(x) for x in a.scale_drones.split(",")], a.scale_s)
            elif s == "fly":
                fly_section(tmp, max(1, a.reps - 1))
            elif s == "kill":
                kill_section(tmp, a.kills)
            elif s == "latency":
                latency_section(tmp, a.calls)
            elif s == "live":  # in a fresh process: its resident memory is the server's and the messages'
                subprocess.run([sys.executable, __file__, "--sections", "live-here", "--live-messages",
                                str(a.live_messages)], env=ENV, cwd=ROOT, check=True)
            elif s == "live-here":
                live_section(a.live_messages)
            elif s == "long":
                long_section(tmp, a.long_s)
            else:
                raise SystemExit(f"unknown section {s!r}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
