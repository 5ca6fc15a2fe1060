"""Wiring one run: mission + radio + clock + recorder + loop. The CLI and the bench call `run_mission`."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cfflock.clock import SimClock, WallClock
from cfflock.flight.loop import FlightLoop, Observer, RunResult
from cfflock.mission import Mission
from cfflock.radio.base import Radio


class PaperObserver(Observer):
    """The paper's sensing: each observer sees every drone with its own clipped Gaussian offset."""

    def __init__(self, mission: Mission, seed: int) -> None:
        from cfflock.sim.noise import PaperNoise

        nz = mission.spec.sim.noise
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EC]))
        self.noise = PaperNoise(mission.n, sigma=nz.sigma, clip_sigma=nz.clip_sigma, hold_s=nz.hold_s, rng=rng)

    def views(self, est: np.ndarray, t: float) -> np.ndarray:
        return self.noise.views(est, t)


@dataclass
class RunOptions:
    mode: str = "sim"  # sim | mock | real
    log_dir: str | None = "logs"
    record_every: int = 1
    faults: list[Any] | None = None  # extra FaultSpec from --fault
    on_frame: Callable[[dict[str, Any]], None] | None = None
    on_preflight: Callable[[Any], None] | None = None  # receives the go/no-go report before take-off
    handle_sigint: bool = False
    radio: Radio | None = None  # injected (tests, vcf)


def make_radio(mission: Mission, mode: str, clock: Any, injector: Any) -> Radio:
    if mode in ("sim", "mock"):
        from cfflock.sim.radio import MockRadio

        return MockRadio(mission, clock, faults=injector)
    from cfflock.radio.cflibradio import CflibRadio

    return CflibRadio(mission, clock)


def run_mission(mission: Mission, opts: RunOptions) -> RunResult:
    clock = SimClock() if opts.mode == "sim" else WallClock()
    injector = None
    faults = list(mission.spec.faults) + list(opts.faults or [])
    if faults:
        from cfflock.sim.faults import FaultInjector

        injector = FaultInjector(mission, faults, clock)
    radio = opts.radio or make_radio(mission, opts.mode, clock, injector)
    observer = PaperObserver(mission, mission.seed) if (
        mission.spec.sim.noise.mode == "paper" and opts.mode != "real") else None
    rec = None
    if opts.log_dir is not None:
        from cfflock.log.writer import Recorder

        rec = Recorder(opts.log_dir, mission.name)
    loop = FlightLoop(mission, radio, clock, recorder=rec, observer=observer, on_frame=opts.on_frame,
                      record_every=opts.record_every, injector=injector, mode=opts.mode,
                      on_preflight=opts.on_preflight)
    old_handler = None
    if opts.handle_sigint and threading.current_thread() is threading.main_thread():
        def on_sigint(signum: int, frame: Any) -> None:
            loop.request_abort()

        old_handler = signal.signal(signal.SIGINT, on_sigint)
    if opts.mode != "sim":
        sys.setswitchinterval(0.0005)  # the loop thread gets the GIL back quickly from the recorder
    result: RunResult | None = None
    try:
        result = loop.run()
        return result
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
        try:
            radio.close()
        except Exception:  # noqa: BLE001 - closing must never hide the run's outcome
            pass
        if rec is not None:
            summary = result.to_json() if result is not None else {"outcome": "aborted", "reason": "exception"}
            summary.setdefault("duration_s", summary.get("mission_time_s"))
            summary["mode"] = opts.mode
            path = rec.close(summary)
            if result is not None:
                result.log_path = str(path)
                result.log_complete = bool(rec.complete)

