"""One thread per drone that performs its (possibly stalling) cflib sends in order (cflib-notes §7, §10).

Why: over radio a send can stall up to 2 s on the dongle's one-slot out-queue, and the flight loop must
never wait. Order per drone is kept (notify-setpoint-stop then land stay back to back); since the last
command, each of the kinds where only the newest matters (a position set-point, a go_to move, a keep-alive)
has one slot: a newer set-point takes the pending one's place in the queue, a keep-alive with one pending is
not queued again. Before, a set-point was coalesced only with a set-point right before it, so keep-alives in
between queued every stale one on a slow link (1.0-1.4 s old when sent at 16.7 sends/s,
benchmarks/sender.py). The emergency stop jumps the queue. The jobs are plain callables, so nothing here knows
cflib.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cfflock.clock import Clock

#: Pending commands per drone beyond which the oldest droppable ones (set-points, keep-alives) are dropped.
MAX_QUEUE = 32
#: kinds of which only the newest unsent one matters: a position set-point, a flock's go_to move, a keep-alive
_NEWEST_WINS = ("sp", "mv", "ka")


@dataclass
class Job:
    kind: str  # "sp" (position set-point), "mv" (a flock go_to), "ka" (keep-alive), "cmd" (never dropped)
    fn: Callable[[], None]
    seq: int = -1  # per-drone set-point number (trace only)
    t_enq: float = 0.0


class Sender:
    """One thread per drone that performs the (possibly stalling) cflib sends in order."""

    def __init__(self, name: str, clock: Clock, trace: deque | None) -> None:
        self._q: deque[Job] = deque()
        self._cv = threading.Condition()
        self._stop = False
        self._clock = clock
        self.trace = trace  # (drone name, seq, t_enq, t_sent | None) per set-point when benchmarking
        self.name = name
        self.sent = {"sp": 0, "mv": 0, "ka": 0, "cmd": 0}
        self.coalesced = 0
        self.dropped = 0
        self.errors: list[str] = []
        self.busy_since: float | None = None
        self._t = threading.Thread(target=self._run, name=f"cfflock-send-{name}", daemon=True)
        self._t.start()

    def put(self, job: Job) -> None:
        job.t_enq = self._clock.now()
        with self._cv:
            if self._stop:
                return
            if self._coalesce(job):
                return
            q = self._q
            q.append(job)
            if len(q) > MAX_QUEUE:
                for k, j in enumerate(q):
                    if j.kind != "cmd":
                        del q[k]
                        self.dropped += 1
                        break
            self._cv.notify()

    def _superseded(self, old: Job) -> None:
        self.coalesced += 1
        if old.kind == "sp" and self.trace is not None:
            self.trace.append((self.name, old.seq, old.t_enq, None))

    def _coalesce(self, job: Job) -> bool:
        """One slot per kind since the last command: the newest takes it, in place. True: `job` is queued."""
        pending = self._pending_of(job.kind) if job.kind in _NEWEST_WINS else None
        if pending is None:
            return False
        self._superseded(self._q[pending])
        if job.kind != "ka":  # a pending keep-alive says the same, and goes out no later
            self._q[pending] = job  # the newest set-point goes out where the oldest waited, not behind a keep-alive
        return True

    def _pending_of(self, kind: str) -> int | None:
        """Index of the unsent job of `kind` after the last command, if any (a command is a barrier: what was
        queued before it goes before it, so a set-point never overtakes a notify-stop + land)."""
        for k in range(len(self._q) - 1, -1, -1):
            j = self._q[k]
            if j.kind == "cmd":
                return None
            if j.kind == kind:
                return k
        return None

    def urgent(self, job: Job) -> None:
        """Jump the queue and discard what is pending (used for the emergency stop)."""
        job.t_enq = self._clock.now()
        with self._cv:
            self.dropped += len(self._q)
            self._q.clear()
            self._q.append(job)
            self._cv.notify()

    def stop(self, timeout: float) -> bool:
        """Send what is queued, then end the thread; False if it is still stuck after `timeout`."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._t.join(timeout)
        return not self._t.is_alive()

    def pending(self) -> int:
        return len(self._q)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._q and not self._stop:
                    self._cv.wait()
                if not self._q:
                    return
                job = self._q.popleft()
            self.busy_since = time.monotonic()
            try:
                job.fn()
                self.sent[job.kind] += 1
                if job.kind == "sp" and self.trace is not None:
                    self.trace.append((self.name, job.seq, job.t_enq, self._clock.now()))
            except Exception as exc:  # noqa: BLE001 - a failed send must never kill the sender
                if len(self.errors) < 20:
                    self.errors.append(f"{type(exc).__name__}: {exc}")
            finally:
                self.busy_since = None
