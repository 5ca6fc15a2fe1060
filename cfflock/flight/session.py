"""Wiring one run: mission + clock + radio + faults + recorder + observers + loop, in one place.

The CLI and the bench call `run_mission`. Whatever a caller wants to see or change in a run goes through
`RunOptions` (observers, a controller, a radio and its clock, an LLC model); nothing reaches into the loop.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cfflock.clock import Clock, SimClock, WallClock
from cfflock.flight.control import Controller, PaperViews, mission_controller
from cfflock.flight.loop import FlightLoop, Step
from cfflock.flight.observers import FrameSink, Observer, RecorderSink
from cfflock.flight.result import RunResult
from cfflock.mission import Mission
from cfflock.radio.base import Radio

if TYPE_CHECKING:
    from cfflock.sim.llc import LLCModel

__all__ = ["Run", "RunOptions", "RunResult", "make_radio", "run_mission", "wire"]


@dataclass
class RunOptions:
    mode: str = "sim"  # sim | mock | real
    log_dir: str | None = "logs"
    record_every: int = 1
    faults: list[Any] | None = None  # extra FaultSpec from --fault
    on_frame: Callable[[dict[str, Any]], None] | None = None
    on_preflight: Callable[[Any], None] | None = None  # receives the go/no-go report before take-off
    handle_sigint: bool = False
    radio: Radio | None = None  # injected (tests, vcf); built on `clock`
    clock: Clock | None = None  # the clock an injected radio runs on; default SimClock (sim) or WallClock
    controller: Controller | None = None  # default: the mission's SPC/PFC batch call
    observers: list[Observer] = field(default_factory=list)  # after the run's own, in this order
    llc_model: LLCModel | None = None  # the simulated drones' LLC instead of the mission's `sim.llc` entry
    live: Any = None  # a cfflock.log.live.LiveServer or (host, port): the run over Foxglove WebSocket (--live)
    time_steps: bool = False  # each step's wall time in TickRecord.step_s (benchmarks/tick_split.py)


def make_radio(mission: Mission, mode: str, clock: Clock, injector: Any = None,
               llc_model: LLCModel | None = None) -> Radio:
    """The mock radio over simulated drones (sim, mock), or cflib (real)."""
    if mode in ("sim", "mock"):
        from cfflock.sim.radio import MockRadio

        return MockRadio(mission, clock, faults=injector, llc=llc_model)
    from cfflock.radio.cflibradio import CflibRadio

    return CflibRadio(mission, clock)


@dataclass
class Run:
    """One wired run before it flies. `run_mission` flies it; a harness that must still act on the
    simulated drones after the loop ends (cfflock.lab.matrix) runs `loop.run()` itself."""

    loop: FlightLoop
    radio: Radio
    clock: Clock
    injector: Any = None  # the FaultInjector, if the run has faults
    recorder: Any = None
    live: Any = None  # the cfflock.log.live.LiveServer of --live


def wire(mission: Mission, opts: RunOptions) -> Run:
    """Clock, faults, radio, sensing, recorder and observers for `mission`, and the loop over them."""
    clock = opts.clock or (SimClock() if opts.mode == "sim" else WallClock())
    controller = opts.controller or mission_controller(mission)
    observers: list[Observer] = []
    steps: list[Step] = []
    injector = None
    faults = list(mission.spec.faults) + list(opts.faults or [])
    if faults:
        from cfflock.sim.faults import FaultInjector

        injector = FaultInjector(mission, faults, clock)
        controller = injector.wrap_controller(controller)
        observers.append(injector)
        steps = injector.loop_steps()
    radio = opts.radio or make_radio(mission, opts.mode, clock, injector, opts.llc_model)
    views = PaperViews(mission, mission.seed) if (
        mission.spec.sim.noise.mode == "paper" and opts.mode != "real") else None
    rec = live = out = None
    if opts.live is not None:  # first: a port that is taken must fail before a log file exists
        from cfflock.log.live import LiveServer

        live = out = opts.live if isinstance(opts.live, LiveServer) else LiveServer(
            *opts.live, name=f"cfflock {mission.name}")
    if opts.log_dir is not None:
        from cfflock.log.writer import Recorder

        # log time is wall clock from the run's start, after preflight (RecorderSink.on_start)
        rec = out = Recorder(opts.log_dir, mission.name, defer_start=True)
    if rec is not None and live is not None:
        from cfflock.log.live import Tee

        out = Tee(rec, live)
    if out is not None:
        sink = RecorderSink(out, mission, opts.record_every)
        sink.log_mission(opts.mode)
        observers.append(sink)
    if isinstance(clock, SimClock):
        from cfflock.flight.pacing import RealTimePacing, RecorderPacing

        if rec is not None:
            observers.append(RecorderPacing(rec))
        if live is not None:  # sim --live: the viewer sees the flight at its own speed
            observers.append(RealTimePacing())
    if opts.on_frame is not None:
        observers.append(FrameSink(opts.on_frame, mission))
    loop = FlightLoop(mission, radio, clock, controller=controller, views=views,
                      observers=[*observers, *opts.observers], log=None if out is None else out.log,
                      extra_steps=steps, time_steps=opts.time_steps, on_preflight=opts.on_preflight)
    return Run(loop, radio, clock, injector, rec, live)


#: the signals that land the flock: Ctrl-C (a second one emergency-stops the airborne), and the ways a ground
#: station is usually stopped, which only ever land: a service stop (SIGTERM) and a closed terminal (SIGHUP).
#: Left to their default they kill the process, and 1 s later the dead-man switch drops every drone.
ABORT_SIGNALS = {"SIGINT": "Ctrl-C", "SIGTERM": "SIGTERM", "SIGHUP": "SIGHUP"}


def _abort_on_signals(loop: FlightLoop) -> dict[int, Any]:
    """Route ABORT_SIGNALS to `loop.request_abort`; returns the handlers they replaced."""
    old: dict[int, Any] = {}
    for name, source in ABORT_SIGNALS.items():
        signum = getattr(signal, name, None)
        if signum is None:  # SIGHUP does not exist on Windows
            continue

        def on_signal(num: int, frame: Any, source: str = source) -> None:
            loop.request_abort(source, escalate=source == "Ctrl-C")

        old[signum] = signal.signal(signum, on_signal)
    return old


def run_mission(mission: Mission, opts: RunOptions) -> RunResult:
    run = wire(mission, opts)
    loop, radio, rec = run.loop, run.radio, run.recorder
    old_handlers: dict[int, Any] = {}
    if opts.handle_sigint and threading.current_thread() is threading.main_thread():
        old_handlers = _abort_on_signals(loop)
    if opts.mode != "sim":
        sys.setswitchinterval(0.0005)  # the loop thread gets the GIL back quickly from the recorder
    result: RunResult | None = None
    try:
        result = loop.run()
        return result
    finally:
        for signum, handler in old_handlers.items():
            signal.signal(signum, handler)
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
                result.log_note = getattr(rec, "kept_as_part", None)
                result.log_problem = getattr(rec, "problem", None)
        if run.live is not None:
            run.live.close()
