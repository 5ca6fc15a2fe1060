"""The flight loop: one code path for real flights, wall-clock dry runs and simulated-time runs.

Per tick, at the mission's fixed rate: drain the radio's estimates, run due timeline events, let the
safety layer judge the flock, run the controller (one batched call for every flock member), pass the
set-points through the safety filter, stream them, and record. Time comes only from the `Clock`; the
radio is only called through the `Radio` interface, so the same loop flies cflib, the mock or the UDP
fleet.
"""

from __future__ import annotations

import gc
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cfflock import metrics as flock_metrics
from cfflock.clock import Clock
from cfflock.controller import controller_batch
from cfflock.landing import SPOT_TOLERANCE_M, landing_spots, may_descend
from cfflock.log import foxglove
from cfflock.mission import Mission
from cfflock.radio.base import SUP_FLYING, SUP_LOCKED, EstimateBatch, LinkState, Radio
from cfflock.safety.layer import Action, SafetyLayer, Snapshot

# Ground-station view of each drone's state.
GROUND, TAKEOFF, HOVER, FLOCK, QUEUED, LANDING, LANDED, LOST, ESTOP = (
    "ground", "takeoff", "hover", "flock", "queued", "landing", "landed", "lost", "estop",
)
AIRBORNE_STATES = (TAKEOFF, HOVER, FLOCK, QUEUED, LANDING, LOST)
FINAL_STATES = (LANDED, ESTOP)
PREFLIGHT_LISTEN_S = 0.5
SCENE_HZ = 10.0
SPEED_WINDOW_S = 0.5
NEAR_GROUND_M = 0.35
SMOOTH_TAU_S = 0.5  # time constant of the smoothed estimates used for landing decisions


@dataclass
class RunResult:
    outcome: str  # completed | aborted
    reason: str
    ticks: int
    missed_ticks: int
    late_ticks: int
    mission_time: float
    wall_time: float
    window: tuple[float, float]
    worst: dict[str, float]  # min dist_min, max comp_max, min clear_obj over the metric window
    violations: dict[str, int]  # ticks violating each threshold in the window
    final_states: list[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    lateness_p50: float = 0.0
    lateness_p99: float = 0.0
    log_path: str | None = None
    log_complete: bool = True

    @property
    def realtime_factor(self) -> float:
        return self.mission_time / self.wall_time if self.wall_time > 0 else math.inf

    def to_json(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome,
            "reason": self.reason,
            "min_dist_min": _finite(self.worst["dist_min"]),
            "max_comp_max": _finite(self.worst["comp_max"]),
            "min_clear_obj": _finite(self.worst["clear_obj"]),
            "violations": self.violations,
            "window": list(self.window),
            "ticks": self.ticks,
            "missed_ticks": self.missed_ticks,
            "late_ticks": self.late_ticks,
            "mission_time_s": round(self.mission_time, 6),
            "wall_time_s": round(self.wall_time, 4),
            "realtime_factor": round(self.realtime_factor, 2),
            "final_states": self.final_states,
            "log": self.log_path,
            "log_complete": self.log_complete,
        }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class Observer:
    """Identity observation: every observer sees the estimates the radio delivered."""

    def views(self, est: np.ndarray, t: float) -> np.ndarray:
        return est


class FlightLoop:
    def __init__(
        self,
        mission: Mission,
        radio: Radio,
        clock: Clock,
        *,
        recorder: Any = None,
        observer: Any = None,
        on_frame: Callable[[dict[str, Any]], None] | None = None,
        frame_every_s: float = 0.25,
        record_every: int = 1,
        injector: Any = None,
        mode: str = "sim",
        on_preflight: Callable[[Any], None] | None = None,
    ) -> None:
        self.m = mission
        self.radio = radio
        self.clock = clock
        self.rec = recorder
        self.observer = observer or Observer()
        self.on_frame = on_frame
        self.frame_every_s = frame_every_s
        self.record_every = max(1, record_every)
        self.injector = injector
        self.mode = mode
        self.on_preflight = on_preflight
        self.preflight_report: Any = None
        n = mission.n
        self.n = n
        self.ids = [d.id for d in mission.drones]
        self.hover = np.array([d.hover for d in mission.drones])
        self.est = np.array([d.spawn for d in mission.drones], float)
        self.est_t = np.full(n, -np.inf)
        self.vbat = np.full(n, np.nan)
        self.sup = np.zeros(n, dtype=np.int64)
        self.state = [GROUND] * n
        self._members_key: tuple[str, ...] = ()
        self._members = np.zeros(n, bool)
        self._spot = np.full((n, 2), np.nan)  # side-step targets of queued drones, kept while they stay free
        self.last_sent = self.hover.copy()
        self.raw = np.full((n, 3), np.nan)
        self.sent = np.full((n, 3), np.nan)
        self.target: np.ndarray | None = None
        self.controller_on = False
        self.phase = "preflight"
        self.safety = SafetyLayer(mission)
        self.events: list[dict[str, Any]] = []
        self.recent_events: deque[dict[str, Any]] = deque(maxlen=6)
        self.abort_requested = 0  # 1: land everyone, 2: emergency-stop everyone airborne
        self.t_start = 0.0
        self._t = 0.0
        self._land_duration = mission.spec.safety.land_duration_s  # the timeline's land event may set it
        self._metrics_now: dict[str, Any] = {}
        self._next_scene = -np.inf
        self.est_smooth = np.full((n, 3), np.nan)
        self.speed = np.zeros(n)  # displayed speed: displacement over >= SPEED_WINDOW_S, robust to LPS noise
        self._speed_ref_t = np.full(n, -np.inf)
        self._speed_ref_p = self.est.copy()

    # ------------------------------------------------------------------ bookkeeping
    def event(self, kind: str, action: str, reason: str, drone: int | None = None) -> None:
        ev = {"t": round(self._t, 4), "drone": None if drone is None else self.ids[drone], "kind": kind,
              "action": action, "reason": reason}
        self.events.append(ev)
        self.recent_events.append(ev)
        if self.rec is not None:
            self.rec.log("/safety/event", self._t, ev)
            level = 4 if kind in ("abort", "estop", "exception") else 3  # foxglove.Log ERROR / WARNING
            text = f"{ev['drone'] or 'flock'}: {kind} -> {action}: {reason}"
            self.rec.log("/log", self._t, {"level": level, "message": text})

    def set_phase(self, phase: str, detail: str = "") -> None:
        if phase == self.phase:
            return
        self.phase = phase
        if self.rec is not None:
            self.rec.log("/phase", self._t, {"t": round(self._t, 4), "phase": phase, "detail": detail})

    def members(self) -> np.ndarray:
        key = tuple(self.state)  # states change a few times per flight; this is asked several times a tick
        if key != self._members_key:
            self._members_key, self._members = key, np.array([s == FLOCK for s in key], dtype=bool)
        return self._members.copy()

    # ------------------------------------------------------------------ commands
    def land_drone(self, i: int, reason: str, kind: str = "land") -> None:
        """Hand over to the high-level commander: notify-setpoint-stop immediately followed by land."""
        if self.state[i] not in AIRBORNE_STATES or self.state[i] == LANDING:
            return
        if self.state[i] in (FLOCK, LOST, QUEUED):
            self.radio.notify_setpoint_stop(i)
        self.radio.land(i, 0.0, self.m.spec.safety.land_duration_s if kind != "timeline" else self._land_duration)
        self.state[i] = LANDING
        if kind != "timeline":
            self.event(kind, "land", reason, i)

    def queue_landing(self, reason: str, kind: str) -> None:
        """Land the whole flock, lowest drone of each column first (cfflock.landing)."""
        self.controller_on = False
        for i in range(self.n):
            if self.state[i] in (TAKEOFF, HOVER, FLOCK):
                if self.state[i] == TAKEOFF and np.all(np.isfinite(self.est[i])):
                    self.last_sent[i] = self.est[i]  # an aborted take-off holds where it is, not at the top
                self.state[i] = QUEUED
        self._queue_reason, self._queue_kind = reason, kind
        self._release_landings()

    def _release_landings(self) -> None:
        """Queued drones first move clear of drones already on the ground, then land column by column."""
        if QUEUED not in self.state:
            return
        waiting = np.array([s == QUEUED for s in self.state])
        # a drone about to touch down (landing, below NEAR_GROUND_M) no longer blocks its column: the drone
        # above needs a whole land duration to come down; it does claim its touchdown spot. (Releasing the
        # drone above as soon as the one below starts descending was tried: pairs came within 0.07 m.)
        pos = self.est_smooth
        landing = np.array([s == LANDING for s in self.state])
        near = landing & (pos[:, 2] < NEAR_GROUND_M)
        airborne = np.array([s in AIRBORNE_STATES for s in self.state]) & ~near
        touchdown = np.array([s in (LANDED, ESTOP) for s in self.state]) | landing  # where drones come down
        margin = self.m.spec.geofence.margin
        bounds = (self.m.fence_min[:2] + margin, self.m.fence_max[:2] - margin)
        spots = landing_spots(pos, waiting, pos[touchdown, :2], airborne, descending=landing, bounds=bounds,
                              prefer=np.where(waiting[:, None], self._spot, np.nan))
        self._spot = np.where(waiting[:, None], spots, np.nan)
        has_spot = np.all(np.isfinite(spots), axis=1)
        off = np.linalg.norm(spots - pos[:, :2], axis=1)
        at_spot = has_spot & (off <= SPOT_TOLERANCE_M) | ~np.all(np.isfinite(pos), axis=1)
        for i in np.flatnonzero(waiting & has_spot & ~at_spot):
            if np.all(np.isfinite(self.last_sent[i])):
                self.last_sent[i, :2] = spots[i]  # streamed by _stream_holds at the held altitude
        for i in np.flatnonzero(waiting & ~has_spot & np.isfinite(pos).all(-1)):
            if np.all(np.isfinite(self.last_sent[i])):
                self.last_sent[i, :2] = pos[i, :2]  # no free spot now: stop where it is, not at a stale target
        for i in np.flatnonzero(may_descend(pos, waiting & at_spot, airborne)):
            self.state[i] = FLOCK  # streaming until the handover below
            self.land_drone(int(i), self._queue_reason, kind=self._queue_kind)

    _queue_reason, _queue_kind = "timeline", "timeline"

    def estop_drone(self, i: int, reason: str) -> None:
        if self.state[i] in FINAL_STATES or self.state[i] == GROUND:
            return
        self.radio.emergency_stop(i)
        self.state[i] = ESTOP
        self.event("estop", "emergency_stop", reason, i)

    def request_abort(self) -> None:
        """Operator abort: the first request lands everyone, the second emergency-stops the airborne."""
        self.abort_requested += 1

    def _run_event(self, ev: Any) -> None:
        a = ev.action
        if a == "takeoff":
            self.set_phase("takeoff")
            for i in range(self.n):
                if self.state[i] == GROUND:
                    h = ev.height if ev.height is not None else float(self.hover[i, 2])
                    self.radio.takeoff(i, h, ev.duration)
                    self.state[i] = TAKEOFF
        elif a == "goto_start":
            for i in range(self.n):
                if self.state[i] in (TAKEOFF, HOVER):
                    self.radio.go_to(i, self.hover[i], ev.duration)
                    self.state[i] = HOVER
        elif a == "enable_controller":
            self.controller_on = True
            self.set_phase("flock", self.m.controller)
            for i in range(self.n):
                if self.state[i] in (TAKEOFF, HOVER):
                    self.state[i] = FLOCK
                    self.last_sent[i] = self.hover[i]
        elif a == "set_target":
            self.target = np.array(ev.target, float)
            if self.rec is not None:
                self.rec.log("/log", self._t, {"level": 1, "message": f"flock target {list(ev.target)}"})
        elif a == "land":
            self.set_phase("land")
            self._land_duration = ev.duration
            self.queue_landing("timeline", "timeline")

    # ------------------------------------------------------------------ per tick
    def _ingest(self, b: EstimateBatch) -> None:
        """Keep the newest estimate per drone; the safety layer accepts or rejects them all at once."""
        if not len(b):
            return
        if self.rec is not None:
            for k, i in enumerate(b.drone.tolist()):
                tr = float(b.t_recv[k]) - self.t_start
                self.rec.log("/estimate", tr, {
                    "t_recv": round(tr, 4), "drone": self.ids[i], "index": i,
                    "t_drone": round(float(b.t_drone[k]), 4), "pos": [round(float(v), 4) for v in b.pos[k]],
                    "vbat": round(float(b.vbat[k]), 3), "supervisor": int(b.supervisor[k])})
        in_time = b.t_recv >= self.est_t[b.drone]  # late packets of a drone are dropped
        d = b.drone
        if in_time.all() and (len(d) < 2 or (d[1:] > d[:-1]).all()):  # the usual batch: take it whole
            sel = slice(None)
        else:
            sel = np.flatnonzero(in_time)
            d = b.drone[sel]
            if len(d) > 1 and not (d[1:] > d[:-1]).all():  # a drone twice in one batch: its last packet wins
                _, last = np.unique(d[::-1], return_index=True)
                sel = np.sort(sel[len(d) - 1 - last])
                d = b.drone[sel]
        idx = d
        pos = b.pos[sel]
        t_recv = b.t_recv[sel]
        var = None if b.var is None else b.var[sel]
        ok = self.safety.on_estimates(idx, pos, t_recv, var, self.est[idx], self.est_t[idx])
        self.vbat[idx] = b.vbat[sel]
        self.sup[idx] = b.supervisor[sel]
        good = idx[ok]
        self.est[good] = pos[ok]
        self.est_t[good] = t_recv[ok]
        dt = self.est_t[good] - self._speed_ref_t[good]
        due = good[dt >= SPEED_WINDOW_S]
        if len(due):
            span = self.est_t[due] - self._speed_ref_t[due]
            self.speed[due] = np.linalg.norm(self.est[due] - self._speed_ref_p[due], axis=1) / span
        fresh = good[~(dt < SPEED_WINDOW_S)]
        self._speed_ref_t[fresh] = self.est_t[fresh]
        self._speed_ref_p[fresh] = self.est[fresh]

    def _update_states(self, t: float) -> None:
        # landing decisions use smoothed estimates: one noisy LPS sample must not open a column
        ok = np.isfinite(self.est).all(-1)
        a = min(1.0, 1.0 / (self.m.rate_hz * SMOOTH_TAU_S))
        if ok.all() and np.isfinite(self.est_smooth).all():  # the usual tick: every row known
            self.est_smooth += a * (self.est - self.est_smooth)
        else:
            fresh = ok & ~np.isfinite(self.est_smooth).all(-1)
            self.est_smooth[ok] += a * (self.est[ok] - self.est_smooth[ok])
            self.est_smooth[fresh] = self.est[fresh]
        st = self.state
        if TAKEOFF not in st and LANDING not in st and LOST not in st and not (self.sup & SUP_LOCKED).any():
            return  # nothing below can change (the usual flocking tick)
        for i in range(self.n):
            s = st[i]
            if s in AIRBORNE_STATES and self.sup[i] & SUP_LOCKED and self.est_t[i] > self.t_start:
                self.state[i] = ESTOP  # the firmware stopped it (watchdog, e-stop): it is down, motors off
            elif s == LANDING or s == LOST:
                flying = bool(self.sup[i] & SUP_FLYING)
                down = not flying and self.est[i, 2] < 0.15 and self.est_t[i] > self.t_start
                if down or (self.sup[i] & SUP_LOCKED):
                    self.state[i] = LANDED if not self.sup[i] & SUP_LOCKED else ESTOP
            elif s == TAKEOFF and t > 0 and self.est[i, 2] > 0.5 * self.hover[i, 2]:
                self.state[i] = HOVER

    def _snapshot(self, t: float) -> Snapshot:
        links = [self.radio.link(i).state for i in range(self.n)]
        return Snapshot(t=t, est=self.est, est_t=self.est_t, vbat=self.vbat, sup=self.sup, states=self.state,
                        links=links)

    def _apply(self, actions: list[Action]) -> None:
        for act in actions:
            idx = range(self.n) if act.drone is None else [act.drone]
            if act.drone is None and act.kind == "land":  # one flock-wide event, so _judge sees it
                self.event(act.cause, "land_all", act.reason)
            for i in idx:
                if act.kind == "estop":
                    self.estop_drone(i, act.reason)
                elif act.kind == "lost":
                    if self.state[i] in (FLOCK, HOVER, TAKEOFF, QUEUED):
                        # still try the HL handover: if packets get through, the drone lands itself
                        self.land_drone(i, act.reason, kind="link")
                        self.state[i] = LOST
                elif act.drone is None:
                    self.queue_landing(act.reason, act.cause)
                    break
                else:
                    self.land_drone(i, act.reason, kind=act.cause)

    def _control(self, t: float) -> None:
        mem = self.members()
        self.raw[:] = np.nan
        if not mem.any():
            return
        idx = np.flatnonzero(mem)
        if self.target is None:
            self.raw[idx] = self.hover[idx]
        else:
            obstacles = self.safety.obstacles_with_gaps(self.m.obstacles, self.state, self.est)
            try:
                if self.injector is not None:
                    self.injector.before_controller(t)
                views = self.observer.views(self.est, t)
                if len(idx) < self.n:
                    views = views[np.ix_(idx, idx)] if views.ndim == 3 else views[idx]
                self.raw[idx] = controller_batch(self.m.controller, views, self.target, obstacles, self.m.params)
            except Exception as exc:  # any controller failure lands the flock, it never crashes the loop
                self._apply([Action("land", None, f"controller raised {type(exc).__name__}: {exc}", "exception")])
                return
        sent, evs = self.safety.filter(t, idx, self.raw[idx], self.est[idx], self.last_sent[idx])
        for i_local, kind, reason in evs:
            self.event(kind, "clamp", reason, int(idx[i_local]))
        self.sent[:] = np.nan
        self.sent[idx] = sent
        self.last_sent[idx] = sent
        self.radio.send_positions(idx, sent)

    def _stream_holds(self) -> None:
        """Streaming drones outside the flock (lost, waiting to land) keep receiving their last set-point:
        the firmware levels out after 0.5 s and cuts the motors after 2 s without one."""
        for i in range(self.n):
            if self.state[i] in (LOST, QUEUED) and self.radio.link(i).state is LinkState.UP:
                if self.state[i] == QUEUED and not np.all(np.isfinite(self.last_sent[i])):
                    continue
                self.radio.send_position(i, self.last_sent[i], 0.0)

    def _done(self, t: float) -> tuple[bool, str]:
        if all(s in FINAL_STATES or s == GROUND for s in self.state) and self.phase in ("land", "aborted"):
            return True, ""
        waves = max(4.0, float(self.n))  # room for staggered landing waves: a column may hold many drones
        if t > self.m.end_time + 15.0 + waves * max(self.m.spec.safety.land_duration_s, self._land_duration):
            return True, "landing timed out: " + ", ".join(
                f"{self.ids[i]} {s}" for i, s in enumerate(self.state) if s not in FINAL_STATES)
        return False, ""

    # ------------------------------------------------------------------ main
    def preflight(self) -> str | None:
        """Open links and wait for a first estimate from every drone; returns a no-go reason or None."""
        deadline = self.m.spec.radio.connect_timeout_s
        links = self.radio.open(deadline)
        bad = [info.detail if self.ids[i] in info.detail  # the radio already named the drone and its URI
               else f"{self.ids[i]} ({self.m.drones[i].uri}): {info.state.value} {info.detail}".strip()
               for i, info in links.items() if info.state is not LinkState.UP]
        if bad:
            return "link not up: " + "; ".join(bad)
        from cfflock.radio.preflight import preflight

        report = preflight(self.radio, self.m, self.clock, self.m.spec.radio.estimator_timeout_s + 2.0)
        self.preflight_report = report
        if self.rec is not None:
            self.rec.log("/log", 0.0, {"level": 2 if report.go else 4,
                                       "message": "preflight: " + (report.reason or "go")})
        if self.on_preflight is not None:
            self.on_preflight(report)
        if not report.go:
            return report.reason
        # Listen for PREFLIGHT_LISTEN_S and judge each drone on the median of what it sent, so one
        # positioning outlier does not ground the fleet.
        t0 = self.clock.now()
        t_end = t0 + min(deadline, 5.0)
        samples: list[list[np.ndarray]] = [[] for _ in range(self.n)]
        while self.clock.now() < t_end:
            for e in self.radio.poll():
                samples[e.drone].append(e.pos)
                self.vbat[e.drone], self.sup[e.drone] = e.vbat, e.supervisor
                self.est_t[e.drone] = e.t_recv
            if all(samples) and self.clock.now() - t0 >= PREFLIGHT_LISTEN_S:
                break
            self.clock.sleep_until(self.clock.now() + 0.01)
        missing = [self.ids[i] for i in range(self.n) if not samples[i]]
        if missing:
            return "no estimate from " + ", ".join(missing)
        for i in range(self.n):
            self.est[i] = np.median(np.array(samples[i]), axis=0)
        return self.safety.preflight(self.est, self.vbat, self.sup, self.ids)

    def run(self) -> RunResult:
        wall0 = time.perf_counter()
        period = 1.0 / self.m.rate_hz
        window = self.m.metrics_window()
        thr = self.m.thresholds
        worst = {"dist_min": math.inf, "comp_max": 0.0, "clear_obj": math.inf}
        viol = {"dist_thr": 0, "comp_thr": 0, "clear_thr": 0}
        ticks = missed = late = 0
        lateness: list[float] = []
        if self.rec is not None:
            self.rec.log("/mission", 0.0, {**self.m.summary_dict(), "yaml": self.m.text, "mode": self.mode})
        reason = self.preflight()
        if reason is not None:
            self.set_phase("aborted", reason)
            self.event("preflight", "no_go", reason)
            return self._result("aborted", f"preflight: {reason}", 0, 0, 0, 0.0, wall0, window, worst, viol, [])
        # everything built so far (mission, radio, cflib, numba) lives for the whole flight: move it out of
        # the collector's reach so a full collection mid-flight scans only what the flight itself allocates
        gc.collect()
        gc.freeze()
        self.t_start = self.clock.now()
        self.safety.t_offset = self.t_start
        if self.injector is not None:
            self.injector.t0 = self.t_start
        timeline = deque(self.m.timeline)
        k = 0
        outcome, why = "completed", ""
        next_frame = 0.0
        truth_fn = getattr(self.radio, "truth", None)
        try:
            while True:
                sched = self.t_start + k * period
                self.clock.sleep_until(sched)
                now = self.clock.now()
                lag = now - sched
                if lag > period:
                    skipped = int(lag // period)
                    missed += skipped
                    k += skipped
                    self.safety.on_missed_ticks(skipped * period)
                if lag > 0.2 * period:
                    late += 1
                lateness.append(lag)
                t = self._t = now - self.t_start
                tick0 = time.perf_counter()

                self._ingest(self.radio.poll_batch())
                self._update_states(t)
                while timeline and timeline[0].t <= t + 1e-9:
                    ev = timeline.popleft()
                    if self.abort_requested == 0 and self.phase != "aborted":
                        self._run_event(ev)
                if self.abort_requested and self.phase != "aborted":
                    self._operator_abort()
                if self.abort_requested >= 2:
                    for i in range(self.n):
                        if self.state[i] in AIRBORNE_STATES:
                            self.estop_drone(i, "second operator abort")
                actions = self.safety.check(self._snapshot(t))
                if actions:
                    self._apply(actions)
                    if any(a.drone is None for a in actions) and self.phase == "flock":
                        self.controller_on = False
                        self.set_phase("land", actions[0].reason)
                if self.controller_on:
                    self._control(t)
                self._release_landings()
                self._stream_holds()
                for i in self.safety.keepalives_due(t, self.state):
                    self.radio.keepalive(i)
                if self.injector is not None:
                    self.injector.after_tick(self, t)

                truth = truth_fn() if truth_fn is not None else None
                mem = self.members()
                pos = (truth if truth is not None else self.est)[mem]
                dmin = flock_metrics.dist_min(pos)
                cmax = flock_metrics.comp_max(pos) if len(pos) else 0.0
                clr = flock_metrics.clear_obj(pos, self.m.obstacles)
                in_win = window[0] <= t <= window[1] and mem.any()
                if in_win:
                    worst["dist_min"] = min(worst["dist_min"], dmin)
                    worst["comp_max"] = max(worst["comp_max"], cmax)
                    worst["clear_obj"] = min(worst["clear_obj"], clr)
                    viol["dist_thr"] += dmin < thr.dist_thr
                    viol["comp_thr"] += cmax > thr.comp_thr
                    viol["clear_thr"] += clr < thr.clear_thr
                self._metrics_now = {"t": round(t, 4), "dist_min": dmin, "comp_max": cmax, "clear_obj": clr,
                                     "in_window": bool(in_win), "n_members": int(mem.sum())}
                ticks += 1
                duration = time.perf_counter() - tick0
                if self.rec is not None and (ticks % self.record_every == 0):
                    self._record(t, truth, duration, lag, ticks, missed, late)
                if self.on_frame is not None and t >= next_frame:  # the dashboard refreshes at 1/frame_every_s
                    next_frame = t + self.frame_every_s
                    self.on_frame(self.frame(t, truth))
                done, why_done = self._done(t)
                if done:
                    if why_done:
                        outcome, why = "aborted", why_done
                    break
                k += 1
        except Exception as exc:  # a bug in the loop itself: bring everyone down, then report
            self.event("exception", "land_all", f"flight loop raised {type(exc).__name__}: {exc}")
            for i in range(self.n):
                self.land_drone(i, "flight loop exception", kind="exception")
            outcome, why = "aborted", f"flight loop exception: {type(exc).__name__}: {exc}"
        gc.unfreeze()
        if outcome == "completed":
            outcome, why = self._judge()
        return self._result(outcome, why, ticks, missed, late, self._t, wall0, window, worst, viol, lateness)

    def _judge(self) -> tuple[str, str]:
        """A run is aborted if the operator aborted, anything was emergency-stopped or the flock was landed
        early; it completed (with a note) if only single drones were landed by a safety rule."""
        landings = [e for e in self.events if e["action"] in ("land", "land_all", "emergency_stop", "no_go")]
        if any(s == ESTOP for s in self.state):
            return "aborted", "emergency stop: " + ", ".join(
                self.ids[i] for i, s in enumerate(self.state) if s == ESTOP)
        if self.abort_requested:
            return "aborted", "operator abort"
        flock_wide = [e for e in landings if e["drone"] is None]
        if flock_wide:
            return "aborted", f"{flock_wide[0]['kind']}: {flock_wide[0]['reason']}"
        if landings:
            return "completed", "safety landed " + "; ".join(f"{e['drone']} ({e['kind']})" for e in landings)
        return "completed", ""

    _abort_reason = ""

    def _operator_abort(self) -> None:
        self._abort_reason = "operator abort"
        self.event("abort", "land_all", "operator abort (Ctrl-C)")
        self.queue_landing("operator abort", "abort")
        self.set_phase("aborted", "operator abort")

    def _result(self, outcome, why, ticks, missed, late, t, wall0, window, worst, viol, lateness) -> RunResult:
        lat = np.array(lateness) if lateness else np.zeros(1)
        return RunResult(
            outcome=outcome, reason=why, ticks=ticks, missed_ticks=missed, late_ticks=late, mission_time=t,
            wall_time=time.perf_counter() - wall0, window=window, worst=worst, violations=viol,
            final_states=list(self.state), events=self.events,
            lateness_p50=float(np.percentile(lat, 50)), lateness_p99=float(np.percentile(lat, 99)),
        )

    # ------------------------------------------------------------------ recording and display
    def drone_payloads(self, t: float, truth: np.ndarray | None) -> list[dict[str, Any]]:
        t4 = round(t, 4)
        est = np.round(self.est, 4).tolist()
        tru = np.round(truth, 4).tolist() if truth is not None else [None] * self.n
        sent_ok = np.all(np.isfinite(self.sent), axis=1).tolist()
        sent = np.round(self.sent, 4).tolist()
        age = t + self.t_start - self.est_t
        ages = [None if not np.isfinite(a) else a for a in np.round(age, 4).tolist()]
        vbat = [None if not np.isfinite(v) else v for v in np.round(self.vbat, 3).tolist()]
        speed = np.round(self.speed, 3).tolist()
        out = []
        for i in range(self.n):
            member = self.state[i] == FLOCK
            out.append({
                "t": t4, "drone": self.ids[i], "index": i, "pos": est[i], "truth": tru[i],
                "setpoint": sent[i] if member and sent_ok[i] else None, "speed": speed[i], "vbat": vbat[i],
                "state": self.state[i], "link": self.radio.link(i).state.value, "age_s": ages[i], "member": member,
            })
        return out

    def frame(self, t: float, truth: np.ndarray | None) -> dict[str, Any]:
        return {
            "t": t, "phase": self.phase, "mission": self.m.name, "controller": self.m.controller,
            "drones": self.drone_payloads(t, truth), "metrics": self._metrics_now,
            "thresholds": {"dist_thr": self.m.thresholds.dist_thr, "clear_thr": self.m.thresholds.clear_thr,
                           "comp_thr": self.m.thresholds.comp_thr},
            "target": None if self.target is None else self.target.tolist(),
            "events": list(self.recent_events),
        }

    def _record(self, t, truth, duration, lag, ticks, missed, late) -> None:
        rec = self.rec
        for p in self.drone_payloads(t, truth):
            rec.log("/drone/state", t, p)
        if truth is not None:
            rec.log("/truth", t, {"t": round(t, 4), "pos": np.round(truth, 4).tolist()})

        def rows(a: np.ndarray) -> list[Any]:
            ok = np.all(np.isfinite(a), axis=1)
            return [r if k else None for r, k in zip(np.round(a, 4).tolist(), ok.tolist(), strict=True)]

        rec.log("/setpoint/raw", t, {"t": round(t, 4), "setpoints": rows(self.raw)})
        rec.log("/setpoint/sent", t, {"t": round(t, 4), "setpoints": rows(self.sent)})
        m = dict(self._metrics_now)
        for key in ("dist_min", "comp_max", "clear_obj"):
            m[key] = _finite(m[key]) if m else None
        rec.log("/metrics", t, m)
        rec.log("/loop/timing", t, {"t": round(t, 4), "tick": ticks, "duration_s": duration, "lateness_s": lag,
                                    "missed_total": missed, "late_total": late})
        if t >= self._next_scene:  # the 3D scene at SCENE_HZ is plenty for viewing and keeps logs small
            self._next_scene = t + 1.0 / SCENE_HZ
            t_ns = rec.start_unix_ns + round(t * 1e9)
            shown = truth if truth is not None else self.est
            rec.log("/scene", t, foxglove.scene_update(
                t_ns, shown, self.ids, self.m.obstacles, self.m.fence_min, self.m.fence_max, self.target,
                np.where(self.members()[:, None], self.sent, np.nan), z_top=float(self.m.fence_max[2])))
            rec.log("/tf", t, foxglove.frame_transforms(t_ns, shown, self.ids))
