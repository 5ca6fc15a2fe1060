"""The controller is a guest of the flight loop: it runs on a worker thread, under a deadline, on copies.

Why: a controller is any registered class, a plug-in the ground station does not own. One whose step raises
`SystemExit` or `KeyboardInterrupt`, never returns, takes longer than the control period, or writes into the
arrays it is handed must not stop the loop that streams the drones' set-points and keep-alives: a loop that
waits on a hung step leaves every drone to its firmware's watchdogs, and one that dies closes the links in the
air. So the loop hands each step to a worker thread and waits at most `wait_s`:

* a step that is late holds the flock (the loop streams the last safe set-points) and its late answer is
  dropped: it was computed from estimates a period old or more;
* a step that has not returned after `hang_s`, or a controller that missed more than `MISS_SHARE` of the
  ticks in the last `MISS_WINDOW_S`, is reported (`StepResult.land`) and the loop lands the flock;
* anything a step raises, `BaseException` included, comes back as a reason to land (`StepResult.land`);
* every array it is given is a copy: writing into one changes nothing of the fleet's.

In simulated time a deadline would make results depend on the machine's speed, so there the loop waits up to
`hang_s` (at least `SIM_HANG_S` of wall time) and only a step that never returns changes the flight.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from cfflock.flight.control import Controller

MISS_WINDOW_S = 2.0  # a controller that misses its rate this long (or hang_s, if longer) ...
MISS_SHARE = 0.5  # ... on more than this share of the ticks lands the flock
SIM_HANG_S = 30.0  # in simulated time only a step that has not returned after this long (wall) is hung


@dataclass(frozen=True)
class StepResult:
    setpoints: np.ndarray | None  # None: no answer in time (the loop holds the flock)
    land: str | None = None  # why the flock must land: the step raised, hung, or the controller misses its rate
    cause: str = "controller"  # the safety event's kind: exception (it raised) or controller
    note: str | None = None  # said once when the holds begin


def _copy(a: Any) -> Any:
    """A copy of an array argument (None as it is): what a step writes into stays its own. A copy, not a
    read-only view: compiled kernels with explicit signatures (numba) take writeable arrays only."""
    return None if a is None else np.array(a, copy=True)


class GuestController:
    """`inner` on a worker thread; `step` never waits longer than `wait_s` (see the module docstring)."""

    def __init__(self, inner: Controller, *, wait_s: float, hang_s: float, rate_hz: float) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "") or type(inner).__name__
        self.wait_s = float(wait_s)
        self.hang_s = float(hang_s)
        self._go = threading.Event()
        self._done = threading.Event()
        self._job: tuple[Any, ...] | None = None
        self._answer: tuple[np.ndarray | None, BaseException | None] = (None, None)
        self._busy_since: float | None = None  # perf_counter of the step still running
        self._thread: threading.Thread | None = None
        # True: missed. A hang limit longer than the window widens it: a step may not answer for that long
        self._ticks: deque[bool] = deque(maxlen=max(2, int(round(max(MISS_WINDOW_S, hang_s) * rate_hz))))
        self.late_steps = 0  # steps that did not answer within wait_s
        self._holding = False  # the flock holds since the last step without an answer
        self.closed = False

    @classmethod
    def of(cls, mission: Any, inner: Controller, realtime: bool) -> GuestController:
        """The mission's guest: `controller.deadline_s` (default two periods) on a wall clock, in simulated time
        only the hang limit (at least SIM_HANG_S)."""
        cfg = mission.spec.controller
        wait = (cfg.deadline_s or 2.0 / mission.rate_hz) if realtime else max(cfg.hang_s, SIM_HANG_S)
        return cls(inner, wait_s=wait, hang_s=cfg.hang_s, rate_hz=mission.rate_hz)

    # ------------------------------------------------------------------ the worker
    def _run(self) -> None:
        while True:
            self._go.wait()
            self._go.clear()
            job = self._job
            if job is None:
                return
            try:
                out = np.asarray(self.inner(*job), dtype=float)
                if out.shape != (len(job[1]), 3):  # else it would broadcast silently into the set-points
                    raise ValueError(f"controller {self.name} returned set-points of shape {out.shape}, expected "
                                     f"({len(job[1])}, 3)")
                answer: tuple[np.ndarray | None, BaseException | None] = (out, None)
            except BaseException as exc:  # noqa: BLE001 - SystemExit, KeyboardInterrupt too: the loop decides
                answer = (None, exc)
            self._answer = answer
            self._done.set()

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="cfflock-controller", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ the loop's side
    def step(self, t: float, idx: np.ndarray, views: np.ndarray, target: np.ndarray | None,
             obstacles: np.ndarray) -> StepResult:
        """One control step: set-points for `idx`, or None (hold) with, when it is time, why to land."""
        if self._busy_since is not None:  # the previous step is still running, or finished late
            if not self._done.is_set():
                busy = time.perf_counter() - self._busy_since
                if busy >= self.hang_s:
                    return self._missed(f"controller step has not returned for {busy:.1f} s (limit {self.hang_s:g} s)")
                return self._missed()
            self._busy_since = None  # its answer came too late: dropped
        self._start()
        self._done.clear()
        self._job = (float(t), _copy(idx), _copy(views), _copy(target), _copy(obstacles))
        self._busy_since = time.perf_counter()
        self._go.set()
        if not self._done.wait(self.wait_s):
            self.late_steps += 1
            return self._missed()
        self._busy_since = None
        out, exc = self._answer
        self._ticks.append(False)
        self._holding = False
        if exc is not None:  # any controller failure lands the flock, it never crashes the loop
            return StepResult(None, land=f"controller raised {type(exc).__name__}: {exc}", cause="exception")
        return StepResult(out)

    def _missed(self, hung: str | None = None) -> StepResult:
        self._ticks.append(True)
        note = None if self._holding else (f"controller {self.name}: no answer within {self.wait_s:g} s; holding the "
                                           "flock's last set-points")
        self._holding = True
        if hung is not None:
            return StepResult(None, land=hung, note=note)
        full = len(self._ticks) == self._ticks.maxlen
        missed = sum(self._ticks)
        if full and missed > MISS_SHARE * len(self._ticks):
            return StepResult(None, land=f"controller missed {missed} of the last {len(self._ticks)} ticks "
                                         f"(answer within {self.wait_s:g} s)", note=note)
        return StepResult(None, note=note)

    def close(self) -> None:
        """Stop the worker if it is idle; a hung one is a daemon thread and dies with the process."""
        self.closed = True
        if self._thread is not None and self._busy_since is None:
            self._job = None
            self._go.set()
