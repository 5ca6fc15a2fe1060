"""Recorder CPU cost at 9 drones / 50 Hz and `summarize` time for a 10-minute log.

    python benchmarks/recorder.py [--mission-s 60] [--long-s 600]

CPU is time.process_time() (all threads, so the writer thread counts) for a synthetic run fed as fast as
possible, with the real Recorder (all topics, scene + tf at 10 Hz) minus the same loop with a recorder
that does nothing and no scene building; divided by the mission time it is the fraction of one core the
recorder would use in real time.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cfflock.lab.synthetic import synthetic_run  # noqa: E402
from cfflock.log import reader as replay  # noqa: E402
from cfflock.log.writer import Recorder  # noqa: E402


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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mission-s", type=float, default=60.0)
    ap.add_argument("--long-s", type=float, default=600.0)
    ap.add_argument("--keep", type=Path, default=None, help="copy the long log here")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="cfflock-bench-"))
    try:
        T = a.mission_s
        base = min(cpu_of(lambda: synthetic_run(NullRecorder("bench"), T, 9, 50.0, scene_hz=0))[0]
                   for _ in range(2))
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

        L = a.long_s
        rec = Recorder(tmp, "long", queue_max=10**8)
        t0 = time.perf_counter()
        info = synthetic_run(rec, L, 9, 50.0, scene_hz=10.0)
        gen = time.perf_counter() - t0
        p = info["path"]
        n = sum(info["counts"].values())
        print(f"long log: {L:g} s, {n} messages, {p.stat().st_size / 1e6:.1f} MB (written in {gen:.1f} s)")
        best = min(cpu_of(lambda: replay.summarize(p))[1] for _ in range(3))
        print(f"  summarize (finished file): {best:.2f} s")
        part = tmp / "cut.mcap.part"
        data = p.read_bytes()
        part.write_bytes(data[: int(len(data) * 0.999)])  # no footer/summary: linear-scan path
        w = cpu_of(lambda: replay.summarize(part))[1]
        print(f"  summarize (unfinished copy, linear scan of all messages): {w:.2f} s")
        if a.keep:
            shutil.copy(p, a.keep)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
