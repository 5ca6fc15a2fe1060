"""The flight loop: one schedule and one tick order for real flights, wall-clock dry runs and simulated time.

A tick is an ordered list of named steps (`FlightLoop.steps`): drain the radio's estimates, advance the
drones' states, run due timeline events, handle an operator abort, let the safety layer judge the flock,
run the controller (one batched call for every flock member) through the safety filter to the radio,
release queued landings, stream holds, send keep-alives, and measure. Then every observer gets the tick's
`TickRecord`. Time comes only from the `Clock` and the radio is only called through `Radio`, so the same
loop flies cflib, the mock or the UDP fleet; what a run does beyond that is passed in (controller,
sensing, observers, extra steps), never patched in.
"""

from __future__ import annotations

import gc
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from cfflock.clock import Clock
from cfflock.flight import ending
from cfflock.flight.control import Controller, SharedViews, Views, mission_controller
from cfflock.flight.fleet_state import FleetState
from cfflock.flight.guest import GuestController
from cfflock.flight.journal import Journal, MessageSink
from cfflock.flight.observers import MetricsWindow, Observer, TickRecord, measure
from cfflock.flight.preflight import run_preflight
from cfflock.flight.result import RunResult, Ticks
from cfflock.flight.truth import FlightTruth
from cfflock.mission import Mission
from cfflock.radio.base import EstimateBatch, Radio
from cfflock.safety.layer import Action, SafetyLayer
from cfflock.vocab import Phase

#: one step of a tick: a name (timings, docs) and a function of the mission time
Step = tuple[str, Callable[[float], None]]
_NO_ESTIMATES = EstimateBatch.concat([])


class FlightLoop:
    """Runs one mission at its fixed rate until every drone is down (see the module docstring).

    `controller` defaults to the mission's SPC/PFC batch call and `views` to every drone seeing the
    radio's estimates; `observers` get `on_start` after preflight and a `TickRecord` after every tick;
    `log` receives the discrete messages (events, phases, log lines) at once; `extra_steps` run after the
    tick's own work, before it is measured (a stalled ground station, `cfflock.sim.faults`);
    `time_steps` puts each step's wall time into the record (`benchmarks/tick_split.py`).
    """

    def __init__(self, mission: Mission, radio: Radio, clock: Clock, *, controller: Controller | None = None,
                 views: Views | None = None, observers: Sequence[Observer] = (), log: MessageSink | None = None,
                 extra_steps: Sequence[Step] = (), time_steps: bool = False,
                 on_preflight: Callable[[Any], None] | None = None) -> None:
        self.m = mission
        self.radio = radio
        self.clock = clock
        self.n = mission.n
        self.journal = Journal([d.id for d in mission.drones], log)
        self.safety = SafetyLayer(mission)
        self.fleet = FleetState(mission, radio, self.safety, self.journal)
        self.guest = GuestController.of(mission, controller or mission_controller(mission), clock.realtime)
        self.views = views or SharedViews()
        self._keepalives = getattr(radio, "keepalives", None) or (lambda due: [radio.keepalive(i) for i in due])
        self.window = mission.metrics_window()
        self.metrics = MetricsWindow(mission)
        self.truth = FlightTruth(mission)
        self.observers: list[Observer] = [self.metrics, self.truth, *observers]
        self.time_steps = time_steps
        self.on_preflight = on_preflight
        self.preflight_report: Any = None
        self.target: np.ndarray | None = None
        self.abort_requested = 0  # 1: land everyone, 2: emergency-stop everyone airborne
        self.abort_reason: str | None = None  # the first request's, for the verdict
        self.land_event_run = False  # the timeline's land event came (else an end is early)
        self.observer_errors: list[str] = []
        self._abort_source, self.t_start = "Ctrl-C", 0.0
        self._timeline: deque[Any] = deque()
        self._batch = _NO_ESTIMATES
        self._truth: np.ndarray | None = None
        self._truth_t = 0.0
        self._members = np.zeros(self.n, bool)
        self._metrics_now: dict[str, Any] = {}
        fleet = self.fleet
        self.steps: list[Step] = [
            ("ingest", self._ingest),
            ("states", fleet.update),
            ("timeline", self._run_timeline),
            ("operator", self._operator_abort),
            ("safety", self._safety),
            ("control", self._control),
            ("landings", fleet.landings),
            ("holds", lambda t: fleet.stream_holds()),
            ("keepalive", self._keepalive),
            *extra_steps,
            ("measure", self._measure),
        ]

    def request_abort(self, source: str = "Ctrl-C", escalate: bool = True) -> None:
        """Operator abort: the first request lands everyone, the second emergency-stops the airborne.
        `escalate=False` (SIGTERM, SIGHUP: a service stop or a closed SSH session) only ever lands."""
        if self.abort_reason is None:
            self.abort_reason = "operator abort" if source == "Ctrl-C" else f"operator abort ({source})"
            self._abort_source = source
        self.abort_requested = self.abort_requested + 1 if escalate else max(self.abort_requested, 1)

    # ------------------------------------------------------------------ the steps
    def _ingest(self, t: float) -> None:
        self._batch = self.radio.poll_batch()
        self.fleet.ingest(self._batch)

    def _run_timeline(self, t: float) -> None:
        while self._timeline and self._timeline[0].t <= t + 1e-9:
            ev = self._timeline.popleft()
            # a flock-wide landing (abort, safety rule, the land event) ends the timeline
            if self.abort_requested == 0 and self.journal.phase != Phase.ABORTED and not self.fleet.landing_all:
                self._run_event(ev)

    def _run_event(self, ev: Any) -> None:
        a, fleet, journal = ev.action, self.fleet, self.journal
        if a == "takeoff":
            journal.set_phase(Phase.TAKEOFF)
            fleet.take_off(ev.height, ev.duration)
        elif a == "goto_start":
            fleet.go_to_start(ev.duration)
        elif a == "enable_controller":
            journal.set_phase(Phase.FLOCK, self.m.controller)
            fleet.join_flock()
        elif a == "set_target":
            self.target = np.array(ev.target, float)
            journal.note(1, f"flock target {list(ev.target)}")
        elif a == "land":
            self.land_event_run = True
            journal.set_phase(Phase.LAND)
            fleet.land_duration = ev.duration
            fleet.queue_landing("timeline", "timeline")

    def _operator_abort(self, t: float) -> None:
        if self.abort_requested and self.journal.phase != Phase.ABORTED:
            self.journal.event("abort", "land_all", f"operator abort ({self._abort_source})")
            self.fleet.queue_landing("operator abort", "abort")
            self.journal.set_phase(Phase.ABORTED, "operator abort")
        if self.abort_requested >= 2:
            self.fleet.estop_airborne("second operator abort")

    def _safety(self, t: float) -> None:
        actions = self.safety.check(self.fleet.snapshot(t))
        if actions:
            self._apply(actions)

    def _apply(self, actions: list[Action]) -> None:
        """Safety actions; a flock-wide one also ends the flocking phase (in any phase but an abort)."""
        self.fleet.apply(actions)
        flock_wide = [a for a in actions if a.drone is None]
        if flock_wide and self.journal.phase not in (Phase.ABORTED, Phase.LAND):
            self.fleet.controller_on = False
            self.journal.set_phase(Phase.LAND, flock_wide[0].reason)

    def _control(self, t: float) -> None:
        f = self.fleet
        if not f.controller_on:
            return
        mem = f.members()
        f.raw[:] = np.nan
        if not mem.any():
            return
        idx = np.flatnonzero(mem)
        if self.target is None:
            f.raw[idx] = f.hover[idx]
        else:
            obstacles = self.safety.obstacles_with_gaps(self.m.obstacles, f.state, f.est)
            views = self.views.views(f.est, t)
            if len(idx) < self.n:
                views = views[np.ix_(idx, idx)] if views.ndim == 3 else views[idx]
            res = self.guest.step(t, idx, views, self.target, obstacles)
            if res.note is not None:
                self.journal.event("controller", "hold", res.note)
            if res.land is not None:
                self._apply([Action("land", None, res.land, res.cause)])
                return
            f.raw[idx] = f.last_sent[idx] if res.setpoints is None else res.setpoints  # no answer in time: hold
        sent, evs = self.safety.filter(t, idx, f.raw[idx], f.est[idx], f.last_sent[idx])
        for i_local, kind, reason in evs:
            self.journal.event(kind, "clamp", reason, int(idx[i_local]))
        f.sent[:] = np.nan
        f.sent[idx] = sent
        f.last_sent[idx] = sent
        f.stream(idx, sent)

    def _keepalive(self, t: float) -> None:  # the mock takes a whole fleet's keep-alives in one call
        if due := self.safety.keepalives_due(t, self.fleet.state, self.fleet.flown):
            self._keepalives(due)

    def _measure(self, t: float) -> None:
        self._truth = self.radio.truth()  # None on real hardware
        self._truth_t = self.clock.now() - self.t_start
        mem = self._members = self.fleet.members()
        pos = (self._truth if self._truth is not None else self.fleet.est)[mem]
        self._metrics_now = measure(t, pos, self.m.obstacles, self.window, mem)

    # ------------------------------------------------------------------ the schedule
    def _tick(self, t: float) -> dict[str, float] | None:
        if not self.time_steps:
            for _, step in self.steps:
                step(t)
            return None
        out = {}
        for name, step in self.steps:
            s0 = time.perf_counter()
            step(t)
            out[name] = time.perf_counter() - s0
        return out

    def _record(self, tick: int, t: float, lag: float, duration: float, missed: int, late: int,
                step_s: dict[str, float] | None) -> TickRecord:
        f = self.fleet
        return TickRecord(
            tick=tick, t=t, t_start=self.t_start, lag=lag, duration=duration, missed=missed, late=late,
            phase=self.journal.phase, target=self.target, states=tuple(f.state),
            links=f.links, members=self._members, est=f.est,
            est_t=f.est_t, vbat=f.vbat, speed=f.speed, raw=f.raw, sent=f.sent, truth=self._truth,
            metrics=self._metrics_now, estimates=self._batch, events=self.journal.events, step_s=step_s,
            truth_t=self._truth_t)

    def run(self) -> RunResult:
        wall0 = time.perf_counter()
        period = 1.0 / self.m.rate_hz
        if self.clock.realtime:  # simulated time has no pauses to avoid: a collection per flight is pure cost
            gc.collect()  # now, not between preflight and the first tick: the drones' silence is timed from there
        reason, self.preflight_report = run_preflight(self.m, self.radio, self.clock, self.fleet, self.safety,
                                                      self.journal, self.on_preflight)
        if reason is not None:
            self.journal.set_phase(Phase.ABORTED, reason)
            self.journal.event("preflight", "no_go", reason)
            ending.account(self.fleet, self.journal, False, no_go=reason)
            return self._result("aborted", f"preflight: {reason}", Ticks(), wall0, ending.fates(self.fleet))
        # everything built so far (mission, radio, cflib, numba) lives for the whole flight: out of the collector's
        # reach, so a full collection mid-flight scans only what the flight itself allocates (no collection here)
        if self.clock.realtime:
            gc.freeze()
        self.t_start = self.fleet.t_start = self.safety.t_offset = self.clock.now()
        for ob in self.observers:
            ob.on_start(self.t_start)
        self._timeline = deque(self.m.timeline)
        n = Ticks()
        ended, timed_out = None, False  # why the loop itself ended the flight early, if it did
        while True:
            try:
                t = self._next_tick(n, period)
                done, timed_out = ending.check(self.m, self.fleet, self.journal, t)
                if done:
                    ended = "landing timed out: " + self.fleet.not_down() if timed_out else None
                    break
            except KeyboardInterrupt:  # Ctrl-C without the CLI's handlers (sim, a script): land as the first does
                self.request_abort()
            except BaseException as exc:  # noqa: BLE001 - a bug in the loop, SystemExit: land everyone, then report
                self.journal.event("exception", "land_all", f"flight loop raised {type(exc).__name__}: {exc}")
                self.fleet.land_all_now("flight loop exception", "exception")
                ended = f"flight loop exception: {type(exc).__name__}: {exc}"
                ending.land_out(self._safe_steps(), self.clock, period, self.fleet, self.journal, self.t_start)
                break
        self.guest.close()
        gc.unfreeze()
        outcome, why, fates = ending.verdict(self.m, self.fleet, self.journal, timed_out, ended, self.abort_reason,
                                             self.land_event_run)
        return self._result(outcome, why, n, wall0, fates)

    def _next_tick(self, n: Ticks, period: float) -> float:
        """Wait for the next tick on the schedule, run it, hand it to the observers; its mission time."""
        sched = self.t_start + n.k * period
        self.clock.sleep_until(sched)
        now = self.clock.now()
        lag = now - sched
        if lag > period:
            skipped = int(lag // period)
            n.missed += skipped
            n.k += skipped
            self.safety.on_missed_ticks(skipped * period)
        if lag > 0.2 * period:
            n.late += 1
            self.safety.on_pause(now - lag, now)  # the ground station's own pause is not the drones' silence
        n.lateness.append(lag)
        t = self.journal.t = now - self.t_start
        tick0 = time.perf_counter()
        step_s = self._tick(t)
        n.ticks += 1
        n.k += 1
        self._notify(self._record(n.ticks, t, lag, time.perf_counter() - tick0, n.missed, n.late, step_s))
        return t

    def _safe_steps(self) -> list[Step]:
        """What still runs after the loop failed: hear the drones, see them land, keep the queue going and the
        holds and keep-alives coming (cfflock.flight.ending.land_out)."""
        f = self.fleet
        return [("ingest", self._ingest), ("states", f.update), ("landings", f.landings),
                ("holds", lambda t: f.stream_holds()), ("keepalive", self._keepalive)]

    def _notify(self, rec: TickRecord) -> None:
        """Every observer sees the tick; one that raises (a dashboard on a closed terminal) is dropped with a
        log line, and the flight goes on: landing is never left to whether a display works."""
        for ob in self.observers:
            try:
                ob.on_tick(rec)
            except (Exception, SystemExit) as exc:  # noqa: BLE001 - see the docstring
                self.observers = [o for o in self.observers if o is not ob]
                self.observer_errors.append(f"{type(ob).__name__}: {type(exc).__name__}: {exc}")
                self.journal.note(4, f"observer {self.observer_errors[-1]} (dropped; the flight goes on)")

    def _result(self, outcome: str, why: str, n: Ticks, wall0: float, fates: list[dict[str, Any]]) -> RunResult:
        lat = np.array(n.lateness) if n.lateness else np.zeros(1)
        return RunResult(
            outcome=outcome, reason=why, ticks=n.ticks, missed_ticks=n.missed, late_ticks=n.late,
            mission_time=self.journal.t, wall_time=time.perf_counter() - wall0, window=self.window,
            worst=self.metrics.worst, violations=self.metrics.violations,
            final_states=[s.value for s in self.fleet.state], events=self.journal.events,
            lateness_p50=float(np.percentile(lat, 50)), lateness_p99=float(np.percentile(lat, 99)),
            flight=self.truth.to_json(), fates=fates,
        )

