"""The format-1.0 per-tick payloads, as `cfflock.flight.observers.RecorderSink` wrote them up to commit 424ae40
(one `/drone/state` per drone per tick, one `/estimate` per packet, `/truth`, `/setpoint/raw|sent`), kept only
so a test can record one flight in both formats at once and compare what `cfflock replay` makes of each."""

from __future__ import annotations

from typing import Any

import numpy as np

from cfflock.flight.observers import Observer, TickRecord
from cfflock.vocab import FLOCK


def drone_payloads(rec: TickRecord, ids: list[str]) -> list[dict[str, Any]]:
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


class V1Sink(Observer):
    """The 1.0 RecorderSink without the scene (what the drone figures and the metrics come from)."""

    def __init__(self, rec: Any, mission: Any) -> None:
        self.rec, self.m = rec, mission
        self.ids = [d.id for d in mission.drones]
        rec.log("/mission", 0.0, {**mission.summary_dict(), "yaml": mission.text, "mode": "sim"})

    def on_start(self, t_start: float) -> None:
        self.rec.start()

    def on_tick(self, r: TickRecord) -> None:
        rec, ids = self.rec, self.ids
        b = r.estimates
        for k, i in enumerate(b.drone.tolist()):
            tr = float(b.t_recv[k]) - r.t_start
            rec.log("/estimate", tr, {
                "t_recv": round(tr, 4), "drone": ids[i], "index": i,
                "t_drone": round(float(b.t_drone[k]), 4), "pos": [round(float(v), 4) for v in b.pos[k]],
                "vbat": round(float(b.vbat[k]), 3), "supervisor": int(b.supervisor[k])})
        t = r.t
        for p in drone_payloads(r, ids):
            rec.log("/drone/state", t, p)
        if r.truth is not None:
            rec.log("/truth", t, {"t": round(t, 4), "pos": np.round(r.truth, 4).tolist()})
        rec.log("/setpoint/raw", t, {"t": round(t, 4), "setpoints": _rows(r.raw)})
        rec.log("/setpoint/sent", t, {"t": round(t, 4), "setpoints": _rows(r.sent)})
        m = dict(r.metrics)
        for key in ("dist_min", "comp_max", "clear_obj"):
            m[key] = float(m[key]) if np.isfinite(m[key]) else None
        rec.log("/metrics", t, m)
        rec.log("/loop/timing", t, {"t": round(t, 4), "tick": r.tick, "duration_s": r.duration,
                                    "lateness_s": r.lag, "missed_total": r.missed, "late_total": r.late})
