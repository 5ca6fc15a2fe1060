"""Format 2's per-tick topics: the columnar ``/fleet`` and ``/estimates`` payloads, and the per-drone figures
of ``/summary.drone_stats`` computed from them.

Why columnar: 1.x wrote one JSON message per drone per tick (``/drone/state``, ``/estimate``) built from
Python lists, and that, not the disk, made recording cost several times the simulation itself. One message per
tick for the whole fleet is built from numpy arrays in a few microseconds and encoded by orjson straight from
them; its cost grows with the flock by one float per drone per column, with a small constant. Foxglove's Plot
panel still plots one drone: ``/fleet.est.z[3]`` is drone 3's estimated height (index into ``/mission.drones``).

The writer and the reader both import this module (it imports only ``schema``), so ``FleetStats`` is one code
for the figures the writer stores and those the reader recomputes from an unfinished log.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cfflock.log.schema import DroneStats, num


def _col(v: Any) -> np.ndarray:
    """A payload column as floats (null, non-numbers and bools: NaN); a numpy array as it is."""
    if type(v) is np.ndarray:
        return v if v.dtype == np.float64 else v.astype(float)
    if not isinstance(v, list):
        return np.zeros(0)
    try:
        if not any(isinstance(x, bool) for x in v):
            return np.array(v, dtype=float)
    except (TypeError, ValueError):
        pass
    return np.array([np.nan if num(x) is None else num(x) for x in v], dtype=float)


class FleetStats:
    """:class:`DroneStats` of a whole fleet from the columnar ``/fleet`` and ``/estimates`` messages (format 2):
    the same figures from the same floating-point operations in the same order (a battery sum is added up
    message by message, per drone), so a flight gives the same ``drone_stats`` in either format. Drone ``i`` is
    ``ids[i]`` (``/mission.drones``); a drone past the end of ``ids`` is named ``#i``.

    ``add`` only keeps the columns; every BATCH messages they are reduced in a few numpy calls (a sequential
    ``np.add.accumulate`` for the sums), so a tick costs a list append, not a dozen small numpy calls."""

    BATCH = 128

    def __init__(self, ids: list[str] | tuple[str, ...] = ()) -> None:
        self.ids = [str(i) for i in ids]
        self.n = 0
        self._fleet: list[tuple[np.ndarray, np.ndarray]] = []  # (vbat, age) of messages not yet reduced
        self._est: list[tuple[np.ndarray, np.ndarray]] = []  # (index, t_recv)
        self._grow(len(self.ids))

    def _grow(self, n: int) -> None:
        if n <= self.n and self.n:
            return
        old, k = getattr(self, "_a", None), self.n
        a = {"states": np.zeros(n, np.int64), "estimates": np.zeros(n, np.int64), "vbat_n": np.zeros(n, np.int64),
             "vbat_min": np.full(n, np.inf), "vbat_sum": np.zeros(n), "age_max": np.zeros(n),
             "t_first": np.full(n, np.inf), "t_last": np.full(n, -np.inf)}
        if old is not None:
            for key, arr in a.items():
                arr[:k] = old[key]
        self._a, self.n = a, max(n, k)

    def add(self, topic: str, p: dict) -> None:
        """Feed one ``/fleet`` or ``/estimates`` payload (numpy arrays or decoded JSON); others are ignored."""
        if topic == "/fleet":
            st = p.get("state")
            vbat, age = _col(p.get("vbat")), _col(p.get("age_s"))
            n = len(st) if isinstance(st, (list, tuple)) else len(vbat)
            if n == 0 or len(vbat) not in (0, n) or len(age) not in (0, n):
                return
            if self._fleet and len(self._fleet[0][0]) != n:
                self._reduce_fleet()
            self._fleet.append((vbat if len(vbat) else np.full(n, np.nan), age if len(age) else np.full(n, np.nan)))
            if len(self._fleet) >= self.BATCH:
                self._reduce_fleet()
        elif topic == "/estimates":
            t, idx = _col(p.get("t_recv")), _col(p.get("index"))
            if len(t) == len(idx) and len(t):
                self._est.append((idx, t))
                if len(self._est) >= self.BATCH:
                    self._reduce_estimates()

    def _reduce_fleet(self) -> None:
        if not self._fleet:
            return
        vbat = np.array([v for v, _ in self._fleet])  # (k, n)
        age = np.array([g for _, g in self._fleet])
        k, n = vbat.shape
        self._fleet.clear()
        self._grow(n)
        a = self._a
        a["states"][:n] += k
        ok = np.isfinite(vbat)
        a["vbat_n"][:n] += ok.sum(axis=0)
        np.minimum(a["vbat_min"][:n], np.where(ok, vbat, np.inf).min(axis=0), out=a["vbat_min"][:n])
        # in message order, one addition per message: the 1.x sum exactly (adding 0.0 for a missing value)
        a["vbat_sum"][:n] = np.add.accumulate(np.vstack([a["vbat_sum"][:n], np.where(ok, vbat, 0.0)]), axis=0)[-1]
        np.maximum(a["age_max"][:n], np.where(np.isfinite(age), age, 0.0).max(axis=0), out=a["age_max"][:n])

    def _reduce_estimates(self) -> None:
        if not self._est:
            return
        idx = np.concatenate([i for i, _ in self._est])
        t = np.concatenate([t for _, t in self._est])
        self._est.clear()
        ok = np.isfinite(t) & np.isfinite(idx) & (idx >= 0) & (idx < 1e6)
        t, i = t[ok], idx[ok].astype(np.intp)
        if not len(i):
            return
        self._grow(int(i.max()) + 1)
        a = self._a
        np.add.at(a["estimates"], i, 1)
        np.minimum.at(a["t_first"], i, t)
        np.maximum.at(a["t_last"], i, t)

    def as_summary(self) -> dict[str, dict]:
        """``/summary.drone_stats`` entries (as :meth:`DroneStats.as_summary`) of the drones seen at all."""
        self._reduce_fleet()
        self._reduce_estimates()
        a, out = self._a, {}
        for i in range(self.n):
            states, est, vn = int(a["states"][i]), int(a["estimates"][i]), int(a["vbat_n"][i])
            if not states and not est:
                continue
            out[self.ids[i] if i < len(self.ids) else f"#{i}"] = {
                "vbat_min": float(a["vbat_min"][i]) if vn else None,
                "vbat_mean": float(a["vbat_sum"][i]) / vn if vn else None, "age_max_s": float(a["age_max"][i]),
                "states": states, "estimates": est,
                "t_first_estimate": float(a["t_first"][i]) if est else None,
                "t_last_estimate": float(a["t_last"][i]) if est else None}
        return out


# --------------------------------------------------------------------------------------------- payloads


def _round_rows(buf: np.ndarray, scale: np.ndarray) -> None:
    """``np.round`` of each row to its decimals, in place and in three ufunc calls for all the rows: numpy rounds
    as x * 10**d, rint, / 10**d, so this gives the same numbers (``scale`` = 10**d per row, as a column)."""
    np.multiply(buf, scale, out=buf)
    np.rint(buf, out=buf)
    np.divide(buf, scale, out=buf)


_FLEET_SCALE = {k: np.array([1e4] * (3 * k) + [1e3, 1e3, 1e4])[:, None] for k in (3, 4)}  # xyz.. speed vbat age
_EST_SCALE = np.array([1e4] * 5 + [1e3])[:, None]  # t_recv t_drone x y z vbat


def fleet_payload(t: float, ids: list[str], est: np.ndarray, truth: np.ndarray | None, sent: np.ndarray,
                  raw: np.ndarray, speed: np.ndarray, vbat: np.ndarray, age: np.ndarray, state: Any, link: Any,
                  member: np.ndarray) -> dict[str, Any]:
    """One ``/fleet`` payload from the loop's (n, 3) and (n,) arrays: fresh rounded arrays (positions to 0.1 mm,
    speed and battery to 3 decimals, ages to 0.1 ms, as 1.x did), nothing the loop keeps; NaN/inf stay in the
    arrays and become ``null`` when encoded. ``state`` and ``link`` are sequences of (string) enums; ``ids`` (the
    drone names, the caller's list: never changed afterwards) make each message readable without ``/mission``."""
    k = 3 if truth is None else 4
    buf = np.empty((3 * k + 3, len(est)))  # est, sent, raw[, truth] as x, y, z rows, then speed, vbat, age
    buf[0:3] = est.T
    buf[3:6] = sent.T
    buf[6:9] = raw.T
    if truth is not None:
        buf[9:12] = truth.T
    j = 3 * k
    buf[j], buf[j + 1], buf[j + 2] = speed, vbat, age
    _round_rows(buf, _FLEET_SCALE[k])
    r = list(buf)
    return {"t": round(t, 4), "ids": ids, "est": {"x": r[0], "y": r[1], "z": r[2]},
            "truth": None if truth is None else {"x": r[9], "y": r[10], "z": r[11]},
            "sent": {"x": r[3], "y": r[4], "z": r[5]}, "raw": {"x": r[6], "y": r[7], "z": r[8]},
            "speed": r[j], "vbat": r[j + 1], "age_s": r[j + 2], "state": list(state), "link": list(link),
            "member": member.copy()}


def estimates_payload(t: float, index: np.ndarray, t_recv: np.ndarray, t_drone: np.ndarray, pos: np.ndarray,
                      vbat: np.ndarray, supervisor: np.ndarray) -> dict[str, Any]:
    """One ``/estimates`` payload: the packets of one tick (``t_recv`` in mission time)."""
    c = np.empty((6, len(index)))
    c[0], c[1], c[2:5], c[5] = t_recv, t_drone, pos.T, vbat
    _round_rows(c, _EST_SCALE)
    r = list(c)
    return {"t": round(t, 4), "index": index.astype(np.int64), "t_recv": r[0], "t_drone": r[1],
            "pos": {"x": r[2], "y": r[3], "z": r[4]}, "vbat": r[5], "supervisor": supervisor.astype(np.int64)}


def drone_stats(states: list[dict], estimates: list[dict], fleet: list[dict], estimates2: list[dict],
                ids: list[str]) -> dict[str, dict]:
    """``/summary.drone_stats`` recomputed from a log's messages, drones in id order: ``states`` and ``estimates``
    of a 1.x log, ``fleet`` (``/fleet``) and ``estimates2`` (``/estimates``) of a 2.x log (drone i = ``ids[i]``)."""
    out = DroneStats.of_messages(states, estimates)
    if fleet or estimates2:
        fs = FleetStats(fleet_ids(fleet[0], ids) if fleet else ids)
        for p in fleet:
            fs.add("/fleet", p)
        for p in estimates2:
            fs.add("/estimates", p)
        out.update(fs.as_summary())
    return {did: out[did] for did in sorted(out)}


def _get(col: Any, i: int) -> Any:
    return col[i] if isinstance(col, list) and i < len(col) else None


def _point(xyz: Any, i: int) -> list | None:
    """Drone ``i``'s [x, y, z] of a decoded ``{x, y, z}`` column set; None when absent or not all numbers."""
    if not isinstance(xyz, dict):
        return None
    p = [num(_get(xyz.get(k), i)) for k in ("x", "y", "z")]
    return None if None in p else p


def fleet_ids(p: dict, ids: list[str] | tuple[str, ...] = ()) -> list[str]:
    """The drone names of a ``/fleet`` payload: its own ``ids``, else ``ids`` (``/mission.drones``)."""
    own = p.get("ids")
    return [str(i) for i in own] if isinstance(own, list) else list(ids)


def drone_rows(p: dict, ids: list[str] | tuple[str, ...] = ()) -> list[dict]:
    """A decoded ``/fleet`` payload as one row per drone, the fields of a 1.x ``/drone/state`` message (the
    dashboard's rows): ``setpoint`` is the sent set-point of a flock member, else None."""
    n = len(p.get("state")) if isinstance(p.get("state"), list) else 0
    ids = fleet_ids(p, ids)
    out = []
    for i in range(n):
        member = _get(p.get("member"), i) is True
        out.append({"t": p.get("t"), "drone": ids[i] if i < len(ids) else f"#{i}", "index": i,
                    "pos": _point(p.get("est"), i), "truth": _point(p.get("truth"), i),
                    "setpoint": _point(p.get("sent"), i) if member else None, "speed": _get(p.get("speed"), i),
                    "vbat": _get(p.get("vbat"), i), "state": _get(p.get("state"), i),
                    "link": _get(p.get("link"), i), "age_s": _get(p.get("age_s"), i), "member": member})
    return out


__all__ = ["FleetStats", "drone_rows", "drone_stats", "estimates_payload", "fleet_ids", "fleet_payload"]
