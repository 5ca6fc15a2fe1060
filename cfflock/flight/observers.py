"""What the loop hands out each tick (`TickRecord`) and the observers that use it: the metrics window (the
run's verdict numbers), the recorder sink (the per-tick MCAP payloads) and the dashboard frames.

Observers only read: the loop never waits on them for a decision, so a test, a harness or a benchmark
watches a flight by passing one more observer (`RunOptions.observers`), never by patching the loop.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cfflock import metrics as flock_metrics
from cfflock.dashboard import MAX_ROWS, worst_indices
from cfflock.log import foxglove
from cfflock.mission import Mission
from cfflock.radio.base import EstimateBatch, LinkState
from cfflock.vocab import FLOCK, METRIC_RULES, DroneState, Phase

SCENE_HZ = 10.0


@dataclass(slots=True)
class TickRecord:
    """One tick as it ended. The arrays are the loop's own (no copies, the tick is hot): read them during
    `on_tick`, copy what you keep."""

    tick: int  # ticks run so far, this one included
    t: float  # mission time (s)
    t_start: float  # mission time 0 on the loop's clock (estimate times `est_t` are on that clock)
    lag: float  # how late the tick started after its schedule (s)
    duration: float  # wall time the tick's steps took (s)
    missed: int  # ticks skipped so far (the loop fell a whole period behind)
    late: int  # ticks so far that started more than 20 % of a period late
    phase: Phase
    target: np.ndarray | None  # the flock target, None before the first set_target
    states: tuple[DroneState, ...]
    links: list[LinkState]  # as the safety layer saw them this tick
    members: np.ndarray  # (n,) bool: flocking under the controller
    est: np.ndarray  # (n, 3) last accepted estimates
    est_t: np.ndarray  # (n,) their receive times (clock)
    vbat: np.ndarray  # (n,) V
    speed: np.ndarray  # (n,) m/s, displacement over >= 0.5 s
    raw: np.ndarray  # (n, 3) controller output this tick (NaN: none)
    sent: np.ndarray  # (n, 3) set-points streamed this tick after the safety filter (NaN: none)
    truth: np.ndarray | None  # (n, 3) ground truth (simulation only)
    metrics: dict[str, Any]  # t, dist_min, comp_max, clear_obj (of the flock members), in_window, n_members
    estimates: EstimateBatch  # the packets the radio delivered this tick
    events: list[dict[str, Any]]  # every safety event of the run so far
    step_s: dict[str, float] | None  # wall time of each named step (FlightLoop(time_steps=True)), else None


class Observer(Protocol):
    """Sees the run start (after preflight) and every tick. Subclass it to inherit both as no-ops."""

    def on_start(self, t_start: float) -> None:
        """`t_start`: mission time 0 on the loop's clock."""

    def on_tick(self, rec: TickRecord) -> None: ...


def measure(t: float, pos: np.ndarray, obstacles: np.ndarray, window: tuple[float, float],
            members: np.ndarray) -> dict[str, Any]:
    """The flock metrics of one tick, on the members' positions (ground truth where the radio has it)."""
    dmin = flock_metrics.dist_min(pos)
    cmax = flock_metrics.comp_max(pos) if len(pos) else 0.0
    clr = flock_metrics.clear_obj(pos, obstacles)
    in_win = window[0] <= t <= window[1] and members.any()
    return {"t": round(t, 4), "dist_min": dmin, "comp_max": cmax, "clear_obj": clr, "in_window": bool(in_win),
            "n_members": int(members.sum())}


class MetricsWindow(Observer):
    """The worst value of each metric and the ticks violating its threshold, inside the metrics window."""

    def __init__(self, mission: Mission) -> None:
        thr = mission.thresholds
        # (metric, threshold key, threshold, lower bound?): the rules' directions, unrolled for the hot path
        self._rules = [(r.metric, r.threshold, getattr(thr, r.threshold), r.below_is_bad) for r in METRIC_RULES]
        self.worst: dict[str, float] = {r.metric: r.best_start for r in METRIC_RULES}
        self.violations: dict[str, int] = {r.threshold: 0 for r in METRIC_RULES}

    def on_tick(self, rec: TickRecord) -> None:
        m = rec.metrics
        if not m["in_window"]:
            return
        worst, viol = self.worst, self.violations
        for metric, key, thr, below in self._rules:
            v = m[metric]  # NaN never becomes the worst value nor counts as a violation
            if below:
                if v < worst[metric]:
                    worst[metric] = v
                viol[key] += v < thr
            else:
                if v > worst[metric]:
                    worst[metric] = v
                viol[key] += v > thr


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def drone_payloads(rec: TickRecord, ids: list[str]) -> list[dict[str, Any]]:
    """The `/drone/state` payloads of a tick, one per drone (also the dashboard's rows)."""
    t4 = round(rec.t, 4)
    n = len(ids)
    est = np.round(rec.est, 4).tolist()
    tru = np.round(rec.truth, 4).tolist() if rec.truth is not None else [None] * n
    sent_ok = np.all(np.isfinite(rec.sent), axis=1).tolist()
    sent = np.round(rec.sent, 4).tolist()
    age = rec.t + rec.t_start - rec.est_t
    ages = [None if not np.isfinite(a) else a for a in np.round(age, 4).tolist()]
    vbat = [None if not np.isfinite(v) else v for v in np.round(rec.vbat, 3).tolist()]
    speed = np.round(rec.speed, 3).tolist()
    out = []
    for i in range(n):
        member = rec.states[i] == FLOCK
        out.append({
            "t": t4, "drone": ids[i], "index": i, "pos": est[i], "truth": tru[i],
            "setpoint": sent[i] if member and sent_ok[i] else None, "speed": speed[i], "vbat": vbat[i],
            "state": rec.states[i], "link": rec.links[i].value, "age_s": ages[i], "member": member,
        })
    return out


def _rows(a: np.ndarray) -> list[Any]:
    ok = np.all(np.isfinite(a), axis=1)
    return [r if k else None for r, k in zip(np.round(a, 4).tolist(), ok.tolist(), strict=True)]


class RecorderSink(Observer):
    """The per-tick MCAP payloads: every estimate each tick; drone states, truth, set-points, metrics and
    timing every `record_every` ticks; the 3D scene at SCENE_HZ. `rec` is a `cfflock.log.writer.Recorder`."""

    def __init__(self, rec: Any, mission: Mission, record_every: int = 1) -> None:
        self.rec = rec
        self.m = mission
        self.ids = [d.id for d in mission.drones]
        self.every = max(1, record_every)
        self._next_scene = -math.inf

    def log_mission(self, mode: str) -> None:
        """The `/mission` record, first in the file (before preflight, so a no-go run has it too)."""
        self.rec.log("/mission", 0.0, {**self.m.summary_dict(), "yaml": self.m.text, "mode": mode})

    def on_tick(self, r: TickRecord) -> None:
        rec, ids = self.rec, self.ids
        b = r.estimates
        for k, i in enumerate(b.drone.tolist()):
            tr = float(b.t_recv[k]) - r.t_start
            rec.log("/estimate", tr, {
                "t_recv": round(tr, 4), "drone": ids[i], "index": i,
                "t_drone": round(float(b.t_drone[k]), 4), "pos": [round(float(v), 4) for v in b.pos[k]],
                "vbat": round(float(b.vbat[k]), 3), "supervisor": int(b.supervisor[k])})
        if r.tick % self.every:
            return
        t = r.t
        for p in drone_payloads(r, ids):
            rec.log("/drone/state", t, p)
        if r.truth is not None:
            rec.log("/truth", t, {"t": round(t, 4), "pos": np.round(r.truth, 4).tolist()})
        rec.log("/setpoint/raw", t, {"t": round(t, 4), "setpoints": _rows(r.raw)})
        rec.log("/setpoint/sent", t, {"t": round(t, 4), "setpoints": _rows(r.sent)})
        m = dict(r.metrics)
        for rule in METRIC_RULES:
            m[rule.metric] = _finite(m[rule.metric])
        rec.log("/metrics", t, m)
        rec.log("/loop/timing", t, {"t": round(t, 4), "tick": r.tick, "duration_s": r.duration, "lateness_s": r.lag,
                                    "missed_total": r.missed, "late_total": r.late})
        if t >= self._next_scene:  # the 3D scene at SCENE_HZ is plenty for viewing and keeps logs small
            self._next_scene = t + 1.0 / SCENE_HZ
            t_ns = rec.start_unix_ns + round(t * 1e9)
            shown = r.truth if r.truth is not None else r.est
            mm = self.m
            rec.log("/scene", t, foxglove.scene_update(
                t_ns, shown, ids, mm.obstacles, mm.fence_min, mm.fence_max, r.target,
                np.where(r.members[:, None], r.sent, np.nan), z_top=float(mm.fence_max[2])))
            rec.log("/tf", t, foxglove.frame_transforms(t_ns, shown, ids))


class FrameSink(Observer):
    """Dashboard frames (cfflock.dashboard) to `on_frame`, one every `every_s` of mission time. A flock larger
    than the dashboard's table gets the payloads of the drones it shows only, chosen on arrays
    (`dashboard.worst_indices`), with `counts` per state and `n_drones`."""

    def __init__(self, on_frame: Callable[[dict[str, Any]], None], mission: Mission, every_s: float = 0.25,
                 max_rows: int | None = None) -> None:
        self.on_frame = on_frame
        self.m = mission
        self.ids = [d.id for d in mission.drones]
        self.every_s = every_s
        self.max_rows = MAX_ROWS if max_rows is None else max_rows
        self._next = 0.0
        self._thresholds = {r.threshold: getattr(mission.thresholds, r.threshold) for r in METRIC_RULES}

    def on_tick(self, r: TickRecord) -> None:
        if r.t < self._next:
            return
        self._next = r.t + self.every_s
        frame = {
            "t": r.t, "phase": r.phase, "mission": self.m.name, "controller": self.m.controller,
            "metrics": r.metrics, "thresholds": dict(self._thresholds),
            "target": None if r.target is None else r.target.tolist(), "events": r.events[-6:],
        }
        n = len(self.ids)
        if n <= self.max_rows:
            frame["drones"] = drone_payloads(r, self.ids)
        else:
            states = [str(s) for s in r.states]
            idx = worst_indices(states, r.t + r.t_start - r.est_t, r.vbat, self.ids, self.max_rows)
            frame["drones"] = self._payloads(r, idx)
            frame["counts"] = dict(collections.Counter(states))
            frame["n_drones"] = n
        self.on_frame(frame)

    def _payloads(self, r: TickRecord, idx: np.ndarray) -> list[dict[str, Any]]:
        """`drone_payloads` of drones `idx` only (the same fields and values)."""
        sub = dataclasses.replace(
            r, states=tuple(r.states[i] for i in idx), links=[r.links[i] for i in idx], est=r.est[idx],
            est_t=r.est_t[idx], vbat=r.vbat[idx], speed=r.speed[idx], sent=r.sent[idx],
            truth=None if r.truth is None else r.truth[idx])
        out = drone_payloads(sub, [self.ids[i] for i in idx])
        for p, i in zip(out, idx.tolist(), strict=True):
            p["index"] = i
        return out
