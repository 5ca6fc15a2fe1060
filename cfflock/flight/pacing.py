"""Pacing a simulated flight: it waits for the recorder, so a seeded run always writes the same complete log
(RecorderPacing), and, with a live viewer, for the wall clock (RealTimePacing).

A simulated flight runs ~100× faster than real time; the recorder's writer thread (JSON, MCAP chunks) on a
shared machine does not always keep up, its bounded queue overflows and records are dropped, and `cfflock
sim` then exits 3 on some runs of a seed and 0 or 1 on others. Simulated time does not pass while the loop
waits, so waiting here changes no number of the flight. A real-time flight never waits on a disk: this
observer is wired only on a `SimClock` (`cfflock.flight.session.wire`).
"""

from __future__ import annotations

import time
from typing import Any

from cfflock.flight.observers import Observer, TickRecord

HIGH, LOW = 0.5, 0.25  # wait when the queue is above HIGH of its capacity, until it is below LOW
POLL_S = 0.001
MAX_WAIT_S = 30.0  # a writer that stopped draining (a dead disk) must not hang the run: the recorder reports it


class RecorderPacing(Observer):
    """See the module docstring; `rec` is a `cfflock.log.writer.Recorder` (`queued`, `queue_max`)."""

    def __init__(self, rec: Any) -> None:
        self.rec = rec
        self.waited_s = 0.0

    def on_tick(self, r: TickRecord) -> None:
        rec = self.rec
        if rec.queued <= HIGH * rec.queue_max:
            return
        t0 = time.perf_counter()
        while rec.queued > LOW * rec.queue_max and time.perf_counter() - t0 < MAX_WAIT_S:
            time.sleep(POLL_S)
        self.waited_s += time.perf_counter() - t0


class RealTimePacing(Observer):
    """`sim --live`: each tick waits until as much wall time as mission time has passed since the start, so a
    live viewer sees the flight at real speed. Only the waiting changes: simulated time and every number of
    the flight are those of a run without it (wired on a `SimClock` only)."""

    def __init__(self) -> None:
        self._wall0: float | None = None

    def on_start(self, t_start: float) -> None:
        self._wall0 = time.monotonic()

    def on_tick(self, r: TickRecord) -> None:
        if self._wall0 is None:
            self._wall0 = time.monotonic() - r.t
        ahead = r.t - (time.monotonic() - self._wall0)
        if ahead > 0:
            time.sleep(ahead)
