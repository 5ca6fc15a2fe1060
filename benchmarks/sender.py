"""Sender benchmark: how old a position set-point is when it leaves the per-drone sender, against link speed.

A slow link (a busy Crazyradio, a drone far away) stalls each send; the loop keeps queueing 20 Hz set-points and
10 Hz keep-alives. The figure that matters is the age of the set-point at the moment it is sent (the drone
flies to where the controller wanted it that long ago). Measured for cfflock's sender (one slot per kind since
the last command) and, as the baseline in the same run, the policy it replaced (coalesce a set-point only with
one right before it in the queue, so keep-alives in between queue every stale one).

    python benchmarks/sender.py [--seconds 4] [--rates 200 50 25 16.7 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cfflock.clock import WallClock  # noqa: E402
from cfflock.radio.sender import _NEWEST_WINS, Job, Sender  # noqa: E402


class OldSender(Sender):
    """The sender before issue 22: a newer job replaced only an unsent one of its kind right before it."""

    def _coalesce(self, job: Job) -> bool:
        if job.kind in _NEWEST_WINS and self._q and self._q[-1].kind == job.kind:
            self._superseded(self._q.pop())
        return False


def run(cls: type[Sender], sends_per_s: float, seconds: float) -> np.ndarray:
    """Ages (s) at send of the set-points that were sent, with a link that takes 1/sends_per_s per send."""
    trace: deque = deque()
    sender = cls("cf01", WallClock(), trace)
    per_send = 1.0 / sends_per_s
    t0 = time.monotonic()
    k = 0
    try:
        while time.monotonic() - t0 < seconds:
            sender.put(Job("sp", lambda: time.sleep(per_send), seq=k))
            if k % 2 == 0:
                sender.put(Job("ka", lambda: time.sleep(per_send)))
            k += 1
            time.sleep(0.05)  # the loop's 20 Hz
    finally:
        sender.stop(10.0)
    return np.array([t_sent - t_enq for _, _, t_enq, t_sent in trace if t_sent is not None])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[200.0, 50.0, 25.0, 16.7, 10.0],
                    help="link speeds to try, sends per second")
    a = ap.parse_args()
    print("set-point age when sent (20 Hz set-points + 10 Hz keep-alives), p50 / p99 / max in ms")
    print(f"{'link [sends/s]':>15} {'before: p50':>12} {'p99':>7} {'max':>7} {'now: p50':>10} {'p99':>7} "
          f"{'max':>7} {'max ratio':>10}")
    for r in a.rates:
        old, new = run(OldSender, r, a.seconds), run(Sender, r, a.seconds)
        fo = [np.percentile(old, 50), np.percentile(old, 99), old.max()]
        fn = [np.percentile(new, 50), np.percentile(new, 99), new.max()]
        print(f"{r:15g} {fo[0] * 1e3:12.0f} {fo[1] * 1e3:7.0f} {fo[2] * 1e3:7.0f} {fn[0] * 1e3:10.0f} "
              f"{fn[1] * 1e3:7.0f} {fn[2] * 1e3:7.0f} {fo[2] / max(fn[2], 1e-9):9.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
