"""What the loop hands out each tick (`TickRecord`) and the observers that use it: the metrics window (the
run's verdict numbers), the recorder sink (the per-tick MCAP payloads) and the dashboard frames.

Observers only read: the loop never waits on them for a decision, so a test, a harness or a benchmark
watches a flight by passing one more observer (`RunOptions.observers`), never by patching the loop.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cfflock import metrics as flock_metrics
from cfflock.dashboard import MAX_ROWS, worst_indices
from cfflock.log import foxglove
from cfflock.log.fastjson import FleetEncoder, SceneEncoder
from cfflock.log.schema import encode_json
from cfflock.mission import Mission
from cfflock.radio.base import EstimateBatch, LinkState
from cfflock.vocab import FLOCK, METRIC_RULES, DroneState, Phase

SCENE_HZ = 10.0
#: drone updates per second the 3D scene may cost: a flock above SCENE_DRONE_HZ / SCENE_HZ = 250 drones gets its
#: scene less often (1000 drones: 2.5 Hz), so the scene never dominates the recorder (docs/logging.md, "Big
#: flocks"); /fleet still has every drone every tick
SCENE_DRONE_HZ = 2500.0


def scene_hz(n: int) -> float:
    """The rate of `/scene` for a flock of n drones."""
    return min(SCENE_HZ, SCENE_DRONE_HZ / max(n, 1))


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
    truth_t: float = math.nan  # mission time `truth` was read at (after a stalled tick: after the stall)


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


class RecorderSink(Observer):
    """The per-tick payloads of the log (format 2, `cfflock.log.fleet`): one columnar `/estimates` message of
    the tick's packets every tick; `/fleet` (every drone), `/metrics` and `/loop/timing` every `record_every`
    ticks; the 3D scene at `scene_hz(n)`. O(n) numpy per tick with a small constant and no per-drone Python dict
    (the scene's few per drone aside). `out` is a `cfflock.log.writer.Recorder`, a `cfflock.log.live.LiveServer`
    or a `Tee` of both: `log(topic, t, payload, data)` (data: the payload encoded), `start(unix_ns)`,
    `start_unix_ns`."""

    def __init__(self, out: Any, mission: Mission, record_every: int = 1) -> None:
        self.out = out
        self.m = mission
        self.ids = [d.id for d in mission.drones]
        self.every = max(1, record_every)
        self._next_scene = -math.inf
        self._scene_dt = 1.0 / scene_hz(len(self.ids))
        self._scene = SceneEncoder(foxglove.Scene(self.ids, mission.obstacles, mission.fence_min, mission.fence_max,
                                                  z_top=float(mission.fence_max[2])))
        self._tf = len(self.ids) <= foxglove.LABEL_MAX  # a frame per drone to follow; clutter for a big flock
        self._thresholds = {r.threshold: getattr(mission.thresholds, r.threshold) for r in METRIC_RULES}
        self._enc = FleetEncoder(self.ids)

    def log_mission(self, mode: str) -> None:
        """The `/mission` record, first in the file (before preflight, so a no-go run has it too)."""
        self.out.log("/mission", 0.0, {**self.m.summary_dict(), "yaml": self.m.text, "mode": mode})

    def on_start(self, t_start: float) -> None:
        """Mission time 0 is now: log times are wall clock from here (the start of the run, after preflight)."""
        self.out.start(time.time_ns())

    def on_tick(self, r: TickRecord) -> None:
        out, t = self.out, r.t
        b = r.estimates
        if len(b):  # encoded now, in one compiled pass (cfflock.log.fastjson): nothing waits in the queue but bytes
            out.log("/estimates", t, *self._enc.estimates(t, b.drone, b.t_recv, r.t_start, b.t_drone, b.pos, b.vbat,
                                                         b.supervisor))
        if r.tick % self.every:
            return
        out.log("/fleet", t, *self._enc.fleet(t, r.est, r.truth, r.sent, r.raw, r.speed, r.vbat, r.t + r.t_start,
                                             r.est_t, r.states, r.links, r.members))
        m = dict(r.metrics)
        for rule in METRIC_RULES:
            m[rule.metric] = _finite(m[rule.metric])
        m |= self._thresholds  # the thresholds too: a Foxglove plot draws them
        out.log("/metrics", t, m, encode_json(m))
        p = {"t": round(t, 4), "tick": r.tick, "duration_s": r.duration, "lateness_s": r.lag, "missed_total": r.missed,
             "late_total": r.late}
        out.log("/loop/timing", t, p, encode_json(p))
        if t >= self._next_scene:  # the 3D scene at scene_hz(n) is plenty for viewing and keeps logs small
            self._next_scene = t + self._scene_dt
            t_ns = out.start_unix_ns + round(t * 1e9)
            shown = r.truth if r.truth is not None else r.est
            out.log("/scene", t, None, self._scene.encode(t_ns, shown, r.target,
                                                          np.where(r.members[:, None], r.sent, np.nan)))
            if self._tf:
                out.log("/tf", t, None, encode_json(foxglove.frame_transforms(t_ns, shown, self.ids)))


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
        self._enc = FleetEncoder(self.ids)

    def on_tick(self, r: TickRecord) -> None:
        if r.t < self._next:
            return
        self._next = r.t + self.every_s
        frame = {
            "t": r.t, "phase": r.phase, "mission": self.m.name, "controller": self.m.controller,
            "metrics": r.metrics, "thresholds": dict(self._thresholds),
            "target": None if r.target is None else r.target.tolist(), "events": r.events[-6:],
            "loop": {"ticks": r.tick, "missed": r.missed, "late": r.late}, "live": True,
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
