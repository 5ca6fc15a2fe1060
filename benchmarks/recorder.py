"""Recorder figures: CPU at 9 drones / 50 Hz, `log()` latency on a fast, stuck and full disk, the data a
SIGKILL loses, and `summarize` time for a 10-minute log.

    python benchmarks/recorder.py [--sections cpu,latency,kill,long] [--mission-s 60] [--long-s 600]

* cpu: time.process_time() (all threads, so the writer thread counts) for a synthetic run fed as fast as
  possible with the real Recorder (all topics, scene + tf at 10 Hz), minus the same loop with a recorder that
  does nothing and no scene building; divided by the mission time it is the fraction of one core the recorder
  would use in real time.
* latency: per-call wall time of `Recorder.log()` (perf_counter around each call) while the writer thread
  writes to a real file, is stuck in a write that never returns (until released), or hits ENOSPC; a bare
  method appending the same tuple to a deque, in the same timing loop, is the floor. The unit tests assert only the
  behaviour (drops counted, queue bounded, log() returns while the disk is stuck); these are the figures,
  set against the 50 ms tick of a 20 Hz loop.
* kill: a subprocess logs /metrics at ~500 Hz with wall-clock mission time and is SIGKILLed at a random
  moment; the loss is the kill time minus the last recovered message time, set against flush_interval_s.
* long: `summarize` of a finished 10-minute log and of the same file without footer (linear scan).
"""

from __future__ import annotations

import argparse
import collections
import errno
import io
import os
import random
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cfflock.lab.synthetic import synthetic_run  # noqa: E402
from cfflock.log.reader import load  # noqa: E402
from cfflock.log.summary import summarize  # noqa: E402
from cfflock.log.writer import Recorder  # noqa: E402

TICK_20HZ = 0.05  # s: the budget a log() call must stay far below (the old test's bound)


class NullRecorder:
    """Same interface, records nothing: the baseline loop."""

    def __init__(self, mission_name: str) -> None:
        self.mission_name = mission_name
        self.start_unix_ns = time.time_ns()

    def log(self, topic, t, payload) -> None:
        pass

    def close(self, summary=None):
        return None


def cpu_of(fn) -> tuple[float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c0, time.perf_counter() - w0


def cpu_section(tmp: Path, T: float) -> None:
    base = min(cpu_of(lambda: synthetic_run(NullRecorder("bench"), T, 9, 50.0, scene_hz=0))[0] for _ in range(2))
    recs = []

    def with_rec():
        rec = Recorder(tmp, "bench", queue_max=10**7)
        info = synthetic_run(rec, T, 9, 50.0, scene_hz=10.0)
        recs.append((rec, info))

    cpu, wall = cpu_of(with_rec)
    rec, info = recs[-1]
    n = sum(info["counts"].values())
    size = info["path"].stat().st_size
    assert rec.complete, rec.dropped
    frac = (cpu - base) / T
    print(f"recorder: {T:g} s mission, 9 drones, 50 Hz, scene+tf 10 Hz: {n} messages ({n / T:.0f} msg/s), "
          f"{size / 1e6:.2f} MB ({size / n:.1f} B/msg, {size / T / 1e3:.0f} kB/s)")
    print(f"  CPU with recorder {cpu:.2f} s (wall {wall:.2f} s), without {base:.2f} s -> recorder "
          f"{cpu - base:.2f} s = {100 * frac:.1f} % of one core in real time")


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


STATE = {"t": 0.0, "drone": "cf1", "index": 0, "pos": [0.0, 0.0, 1.0], "truth": None, "setpoint": None,
         "speed": 0.0, "vbat": 4.0, "state": "flock", "link": "up", "age_s": 0.0, "member": True}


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
        call("/drone/state", k * 0.001, STATE)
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
    print(f"  (the max of every row, the bare append's too, is the GIL switch interval "
          f"({1e3 * sys.getswitchinterval():g} ms: the writer thread's JSON encoding) and the machine, not the disk)")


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


def kill_section(tmp: Path, runs: int) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    rng = random.Random(1)
    losses = []
    for k in range(runs):
        d = tmp / f"kill{k}"
        p = subprocess.Popen([sys.executable, "-c", KILL_CHILD, str(d)], stdout=subprocess.PIPE, text=True,
                             env=env, cwd=ROOT)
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
    flush = 0.5
    print(f"SIGKILL loss over {runs} kills (flush_interval_s {flush}): mean {statistics.mean(losses):.3f} s, "
          f"max {max(losses):.3f} s = {max(losses) / flush:.2f}x the flush interval "
          f"(docs/logging.md promises <= 1 s)")


# --------------------------------------------------------------------------------------------- long


def long_section(tmp: Path, L: float, keep: Path | None) -> None:
    rec = Recorder(tmp, "long", queue_max=10**8)
    t0 = time.perf_counter()
    info = synthetic_run(rec, L, 9, 50.0, scene_hz=10.0)
    gen = time.perf_counter() - t0
    p = info["path"]
    n = sum(info["counts"].values())
    print(f"long log: {L:g} s, {n} messages, {p.stat().st_size / 1e6:.1f} MB (written in {gen:.1f} s)")
    best = min(cpu_of(lambda: summarize(p))[1] for _ in range(3))
    print(f"  summarize (finished file): {best:.2f} s")
    part = tmp / "cut.mcap.part"
    data = p.read_bytes()
    part.write_bytes(data[: int(len(data) * 0.999)])  # no footer/summary: linear-scan path
    w = cpu_of(lambda: summarize(part))[1]
    print(f"  summarize (unfinished copy, linear scan of all messages): {w:.2f} s = {w / best:.1f}x the finished file")
    if keep:
        shutil.copy(p, keep)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sections", default="cpu,latency,kill,long")
    ap.add_argument("--mission-s", type=float, default=60.0)
    ap.add_argument("--long-s", type=float, default=600.0)
    ap.add_argument("--calls", type=int, default=100_000, help="log() calls per latency case")
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--keep", type=Path, default=None, help="copy the long log here")
    a = ap.parse_args()
    sections = set(a.sections.split(","))
    tmp = Path(tempfile.mkdtemp(prefix="cfflock-bench-"))
    try:
        if "cpu" in sections:
            cpu_section(tmp, a.mission_s)
        if "latency" in sections:
            latency_section(tmp, a.calls)
        if "kill" in sections:
            kill_section(tmp, a.kills)
        if "long" in sections:
            long_section(tmp, a.long_s, a.keep)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
