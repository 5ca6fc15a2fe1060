"""A fake but plausible flock run fed to a recorder as fast as possible: for the log tests, the recorder
benchmark and a demo log to open in Foxglove. It lives here, not in the product writer, because nothing
that flies uses it.

    python -c "from cfflock.log.writer import Recorder; from cfflock.lab.synthetic import synthetic_run;
               print(synthetic_run(Recorder('logs', 'demo'), 20)['path'])"
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np

from cfflock import __version__
from cfflock.log.fleet import estimates_payload, fleet_payload
from cfflock.log.foxglove import Scene, frame_transforms, log_message
from cfflock.log.schema import REPORT_THRESHOLDS
from cfflock.vocab import FLOCK


class RecorderLike(Protocol):
    """What ``synthetic_run`` needs of ``cfflock.log.writer.Recorder`` (benchmarks pass a null recorder)."""

    mission_name: str
    start_unix_ns: int

    def log(self, topic: str, t: float, payload: dict) -> None: ...

    def close(self, summary: dict | None = None) -> Path | None: ...


def synthetic_run(rec: RecorderLike, duration_s: float = 4.0, n: int = 9, rate_hz: float = 20.0,
                  scene_hz: float = 10.0, seed: int = 0, summary: dict | None = None,
                  close: bool = True) -> dict:
    """Feed ``rec`` a plausible flock run (all topics) as fast as possible; for tests, benchmarks and
    a demo log to open in Foxglove. Returns what was logged (counts, violation times; the log's path when
    ``close``) for checks: each tick (``rate_hz``) logs every topic, the scene and tf at ``scene_hz`` (0: none),
    and the metrics break dist_thr during 0.45-0.55 T and clear_thr during 0.60-0.65 T."""
    rng = np.random.default_rng(seed)
    names = [f"cf{i + 1}" for i in range(n)]
    obstacles = np.array([[0.0, 1.5, 0.2], [1.0, -1.0, 0.15]])
    fmin, fmax = np.array([-3.0, -3.0, 0.0]), np.array([3.0, 3.0, 2.5])
    thr = dict(REPORT_THRESHOLDS)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = np.c_[0.8 * np.cos(ang), 0.8 * np.sin(ang), np.zeros(n)]
    rec.log("/mission", 0.0, {
        "name": rec.mission_name, "path": "missions/synthetic.yaml", "yaml": "name: synthetic\n",
        "mode": "sim", "controller": "spc", "controller_preset": "A", "controller_source": "builtin",
        "controller_params": {"eps": 0.06}, "llc": "A", "seed": seed,
        "drones": [{"id": nm, "uri": f"radio://0/80/2M/E7E7E7E7{i:02X}"} for i, nm in enumerate(names)],
        "fence": {"min": fmin.tolist(), "max": fmax.tolist()}, "obstacles": obstacles.tolist(),
        "thresholds": thr, "rate_hz": rate_hz, "cfflock_version": __version__})
    dt = 1.0 / rate_hz
    ticks = int(round(duration_s * rate_hz))
    phase_at = {0: "preflight", int(0.1 * ticks): "takeoff", int(0.25 * ticks): "flock",
                int(0.85 * ticks): "land", ticks - 1: "landed"}
    T = duration_s
    viol = {"dist_min": (0.45 * T, 0.55 * T), "clear_obj": (0.6 * T, 0.65 * T)}
    scene_every = max(1, int(round(rate_hz / scene_hz))) if scene_hz > 0 else 0  # 0: no scene/tf
    late_total = 0
    counts: dict[str, int] = {}

    def log(topic: str, t: float, p: dict) -> None:
        counts[topic] = counts.get(topic, 0) + 1
        rec.log(topic, t, p)

    counts["/mission"] = 1
    scene = Scene(names, obstacles, fmin, fmax, z_top=float(fmax[2]))
    idx = np.arange(n)
    states, links, members = [FLOCK] * n, ["up"] * n, np.ones(n, bool)
    for k in range(ticks):
        t = k * dt
        if k in phase_at:
            log("/phase", t, {"t": t, "phase": phase_at[k], "detail": f"tick {k}"})
            log("/log", t, log_message(rec.start_unix_ns + round(t * 1e9), "info", f"phase {phase_at[k]}",
                                       "cfflock.mission"))
        z = min(1.0, t / (0.25 * T)) if t < 0.85 * T else max(0.0, 1.0 - (t - 0.85 * T))
        truth = base * (1 + 0.1 * np.sin(0.5 * t)) + np.array([0.2 * np.sin(0.3 * t), 0.0, z])
        est = truth + rng.normal(0, 0.01, (n, 3))
        sp = truth + 0.05
        vbat = 4.1 - 0.05 * t / T - 0.01 * idx
        log("/estimates", t, estimates_payload(t, idx, np.full(n, t), np.full(n, t - 0.004), est, vbat,
                                               np.full(n, 3)))
        sent = sp.copy()
        sent[0] = np.nan
        log("/fleet", t, fleet_payload(t, names, est, truth, sent, sp, np.full(n, 0.1), vbat, 0.004 + 0.001 * idx,
                                       states, links, members))
        in_win = 0.25 * duration_s <= t < 0.85 * duration_s
        dmin = 0.15 if viol["dist_min"][0] <= t < viol["dist_min"][1] else 0.35
        clr = 0.25 if viol["clear_obj"][0] <= t < viol["clear_obj"][1] else 0.6
        log("/metrics", t, {"t": t, "dist_min": dmin, "comp_max": 1.2 + 0.1 * np.sin(t),
                            "clear_obj": clr if k else math.inf, "in_window": in_win, "n_members": n, **thr})
        late = 0.002 if k % 50 == 7 else 0.0002
        late_total += k % 50 == 7
        log("/loop/timing", t, {"t": t, "tick": k, "duration_s": 0.003, "lateness_s": late, "missed_total": 0,
                                "late_total": late_total})
        if k == int(0.5 * ticks):
            log("/safety/event", t, {"t": t, "drone": "cf3", "kind": "separation", "action": "hold",
                                     "reason": "dist_min 0.15 < 0.20"})
        if k == int(0.62 * ticks):
            log("/safety/event", t, {"t": t, "drone": None, "kind": "obstacle", "action": "warn",
                                     "reason": "clear_obj 0.25 < 0.28"})
        if scene_every and k % scene_every == 0:
            t_ns = rec.start_unix_ns + round(t * 1e9)
            log("/scene", t, scene.update(t_ns, truth, np.array([0, 0, 1.0]), sp))
            log("/tf", t, frame_transforms(t_ns, truth, names))
    info = {"counts": counts, "ticks": ticks, "violations": viol, "names": names, "thresholds": thr}
    if close:
        info["path"] = rec.close({"outcome": "completed", "reason": "", "duration_s": (ticks - 1) * dt,
                                  "ticks": ticks, "missed_ticks": 0, "late_ticks": late_total,
                                  **(summary or {})})
    return info


__all__ = ["RecorderLike", "synthetic_run"]
