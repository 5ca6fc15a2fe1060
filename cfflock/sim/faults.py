"""Fault injection for simulated drones and for the ground station itself.

Faults come from a mission's `faults:` list or from `--fault kind@t[:drone][:key=value,...]` (the one
grammar, `cfflock.vocab.parse_fault`). They wrap what the loop already calls instead of being hooks in
it: the mock radio asks the injector about every estimate and command, `wrap_controller` wraps the
controller callable (controller_exception), and `loop_steps` gives the loop one more step at the end of
its tick (loop_stall: the ground station freezes). The injector learns mission time 0 as an observer
(`on_start`). Every fault is a window [t, t + duration) (duration omitted: for good), so runs stay
deterministic for a given seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from cfflock.errors import UsageError
from cfflock.radio.base import LinkInfo, LinkState
from cfflock.vocab import DRONE_FAULTS, FAULT_KINDS, parse_fault

if TYPE_CHECKING:
    from cfflock.mission import FaultSpec, Mission

__all__ = ["DRONE_FAULTS", "FAULT_KINDS", "FaultInjector", "InjectedFault", "parse_fault_option"]


class InjectedFault(RuntimeError):
    """Raised by the controller_exception fault."""


def parse_fault_option(spec: str) -> FaultSpec:
    """`kind@t[:drone][:key=value,...]`, e.g. `link_drop@20:cf03:duration=2`. Raises UsageError."""
    from cfflock.mission import FaultSpec

    f = parse_fault(spec)
    try:
        return FaultSpec(kind=f.kind, t=f.t, drone=f.drone, **f.fields)
    except Exception as exc:  # pydantic ValidationError
        raise UsageError(f"--fault {spec!r}: {str(exc).splitlines()[-1].strip()}") from None


class FaultInjector:
    def __init__(self, mission: Mission, faults: list[FaultSpec], clock: Any) -> None:
        self.clock = clock
        self.ids = [d.id for d in mission.drones]
        self.faults = list(faults)
        self.t0: float | None = None  # mission time 0 on the clock (`on_start`); no fault acts before it
        self.rng = np.random.default_rng(np.random.SeedSequence([mission.seed, 0xFA17]))
        self._frozen: dict[int, np.ndarray] = {}
        self._stalled: set[int] = set()
        # per kind, in the faults' order: (fault, its drone's index or None, start, end). Asked per packet and
        # per drone for every kind, most of which a run does not inject
        self._by_kind: dict[str, list[tuple[FaultSpec, int | None, float, float]]] = {}
        for f in self.faults:
            idx = self.ids.index(f.drone) if f.drone is not None and f.drone in self.ids else (
                None if f.drone is None else -1)
            end = f.t + f.duration if f.duration is not None else math.inf
            self._by_kind.setdefault(f.kind, []).append((f, idx, f.t, end))

    # ------------------------------------------------------------------ the loop's observer
    def on_start(self, t_start: float) -> None:
        self.t0 = t_start

    def on_tick(self, rec: Any) -> None:
        pass

    # ------------------------------------------------------------------ helpers
    def _mt(self, t_clock: float) -> float:
        return t_clock - (self.t0 if self.t0 is not None else math.inf)

    def _active(self, kind: str, i: int | None, t_clock: float) -> list[FaultSpec]:
        faults = self._by_kind.get(kind)
        if not faults:
            return []
        t = self._mt(t_clock)
        return [f for f, d, t0, end in faults if (i is None or d is None or d == i) and t0 <= t < end]

    # ------------------------------------------------------------------ mock radio hooks
    def link_dead(self, i: int, t: float) -> bool:
        return bool(self._active("link_drop", i, t))

    def update_links(self, radio: Any, t: float) -> None:
        for i in range(radio.n):
            dead = bool(self._active("link_drop", i, t))
            state = radio.link(i).state
            if dead and state is LinkState.UP:
                radio.set_link(i, LinkInfo(LinkState.LOST, "injected link drop"))
            elif not dead and state is LinkState.LOST and self.t0 is not None:
                radio.set_link(i, LinkInfo(LinkState.UP, "link back"))
            f = self._active("battery_sag", i, t)
            # BatteryModel.voltage subtracts the offset: a positive offset reads lower
            radio.fleet.battery_offset[i] = (f[0].magnitude or 0.5) if f else 0.0

    def on_estimate(self, i: int, t: float, pos: np.ndarray) -> tuple[np.ndarray, float, bool]:
        if self._active("silent_link", i, t):
            return pos, 0.0, True
        loss = self._active("packet_loss", i, t)
        if loss and self.rng.random() < (loss[0].rate if loss[0].rate is not None else 0.5):
            return pos, 0.0, True
        if self._active("estimate_freeze", i, t):
            pos = self._frozen.setdefault(i, np.array(pos, float))
        else:
            self._frozen.pop(i, None)
        out = self._active("estimate_outliers", i, t)
        if out and self.rng.random() < (out[0].rate if out[0].rate is not None else 0.2):
            d = self.rng.normal(size=3)
            pos = pos + (out[0].magnitude or 1.0) * d / np.linalg.norm(d)
        if self._active("nonfinite_estimate", i, t):
            pos = np.full(3, np.nan)
        spike = self._active("latency_spike", i, t)
        return pos, (spike[0].magnitude or 0.3) if spike else 0.0, False

    def on_command(self, i: int, t: float) -> tuple[float, bool]:
        if self._active("silent_link", i, t):
            return 0.0, True
        loss = self._active("packet_loss", i, t)
        if loss and self.rng.random() < (loss[0].rate if loss[0].rate is not None else 0.5):
            return 0.0, True
        spike = self._active("latency_spike", i, t)
        return (spike[0].magnitude or 0.3) if spike else 0.0, False

    # ------------------------------------------------------------------ the ground station
    def wrap_controller(self, controller: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
        """The controller, raising InjectedFault while a controller_exception fault is active."""

        def faulty(t: float, idx: np.ndarray, views: np.ndarray, target: np.ndarray,
                   obstacles: np.ndarray) -> np.ndarray:
            if self.t0 is not None and self._active("controller_exception", None, self.t0 + t):
                raise InjectedFault(f"injected controller exception at t = {t:.2f} s")
            return controller(t, idx, views, target, obstacles)

        return faulty

    def loop_steps(self) -> list[tuple[str, Callable[[float], None]]]:
        """Steps for the end of the loop's tick: loop_stall, if the run has one. A step, not an observer: the
        freeze comes after the tick's commands and before the tick is measured, so its ground truth is read
        after the freeze (as the drones drifted meanwhile)."""
        return [("loop_stall", self.stall)] if any(f.kind == "loop_stall" for f in self.faults) else []

    def stall(self, t: float) -> None:
        """Freeze the ground station once per loop_stall fault that is due: its clock runs on meanwhile
        (simulated time jumps, a wall clock is slept through)."""
        for k, f in enumerate(self.faults):
            if f.kind == "loop_stall" and k not in self._stalled and t >= f.t:
                self._stalled.add(k)
                self.clock.sleep_until(self.clock.now() + (f.magnitude or 1.0))
