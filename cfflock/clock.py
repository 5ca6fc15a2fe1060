"""The clock seam: one flight loop runs on wall-clock time (real flights, dry runs) or simulated time."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds since the mission started."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return once now() >= t (at once if t is past)."""
        ...

    @property
    def realtime(self) -> bool: ...


class WallClock:
    """Monotonic time; sleeps coarsely, then spins the last stretch so ticks start on time."""

    realtime = True

    def __init__(self, spin_s: float = 0.0015) -> None:
        self._t0 = time.monotonic()
        self._spin = spin_s

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t: float) -> None:
        while True:
            left = t - self.now()
            if left <= 0:
                return
            if left > self._spin:
                time.sleep(left - self._spin)
            else:
                time.sleep(0)  # yield the GIL while spinning


class SimClock:
    """Simulated time: sleeping is free, so a 90 s mission runs as fast as the machine allows."""

    realtime = False

    def __init__(self, t0: float = 0.0) -> None:
        self._t = t0

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        if t > self._t:
            self._t = t

    def advance(self, dt: float) -> None:
        """Simulate time that passes inside a tick (used to inject a ground-station stall)."""
        self._t += dt
