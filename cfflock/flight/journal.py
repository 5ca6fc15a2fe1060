"""The run's discrete record: safety events, phase changes and log lines.

The events are kept for the verdict and the dashboard, and every message goes at once to the message sink
(the recorder's `log`), not at the end of the tick: an event raised by a tick that never finishes (a bug
in the loop) is still on disk.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cfflock.vocab import Phase

#: a message sink: `Recorder.log(topic, t, payload)`
MessageSink = Callable[[str, float, dict[str, Any]], None]
#: foxglove.Log levels of the events that end a flight or a drone's (ERROR: an abort, a drone stopped by the
#: ground station or by its firmware, a failure, a landing given up); every other event is a WARNING
_ERROR_KINDS = ("abort", "estop", "exception", "watchdog", "timeout")


class Journal:
    """Events, the mission phase and log lines, stamped with the loop's current mission time `t`."""

    def __init__(self, ids: list[str], log: MessageSink | None = None) -> None:
        self.ids = ids
        self.log = log
        self.t = 0.0  # mission time of the tick being run; the loop sets it
        self.events: list[dict[str, Any]] = []
        self.phase = Phase.PREFLIGHT

    def event(self, kind: str, action: str, reason: str, drone: int | None = None) -> None:
        ev = {"t": round(self.t, 4), "drone": None if drone is None else self.ids[drone], "kind": kind,
              "action": action, "reason": reason}
        self.events.append(ev)
        if self.log is not None:
            self.log("/safety/event", self.t, ev)
            text = f"{ev['drone'] or 'flock'}: {kind} -> {action}: {reason}"
            self.log("/log", self.t, {"level": 4 if kind in _ERROR_KINDS else 3, "message": text})

    def set_phase(self, phase: Phase, detail: str = "") -> None:
        if phase == self.phase:
            return
        self.phase = phase
        if self.log is not None:
            self.log("/phase", self.t, {"t": round(self.t, 4), "phase": phase, "detail": detail})

    def note(self, level: int, message: str, t: float | None = None) -> None:
        """A foxglove.Log line (1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR)."""
        if self.log is not None:
            self.log("/log", self.t if t is None else t, {"level": level, "message": message})
