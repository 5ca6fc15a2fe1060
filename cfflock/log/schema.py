"""What a cfflock log is, for the writer and the reader alike: the format version, the topics and their JSON
schemas, the JSON conventions (no inf/NaN: non-finite is ``null``), and the per-drone statistics.

Both sides import this module and nothing of each other, so the format has one definition: the writer
cannot write a field the reader does not know, and a log without ``/summary`` gets its per-drone numbers from
the same :class:`DroneStats` code the writer ran while recording.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from cfflock import __version__
from cfflock.log.foxglove import FOXGLOVE_SCHEMAS, log_message
from cfflock.vocab import RULE_OF, MetricRule

#: ``cfflock_log_version`` in the file's ``cfflock`` Metadata and in ``/mission``: bump the major on
#: incompatible payload changes (the reader refuses a newer major). 2.0: the per-drone topics of 1.x
#: (``/drone/state``, ``/estimate``, ``/truth``, ``/setpoint/raw``, ``/setpoint/sent``) became one columnar
#: ``/fleet`` and one ``/estimates`` message per tick; ``/mission`` names the controller's preset, source and
#: params. The reader reads both (it goes by the topics a file has, not by the version).
LOG_VERSION = "2.0"
SUPPORTED_MAJOR = int(LOG_VERSION.split(".")[0])

# --------------------------------------------------------------------------------------------- schemas
# one object schema per topic ("type": "object", so Foxglove's Plot panel can use the fields)

_NUM = {"type": "number"}
_NNUM = {"type": ["number", "null"]}
_STR = {"type": "string"}
_NSTR = {"type": ["string", "null"]}
_BOOL = {"type": "boolean"}
_INT = {"type": "integer"}
_VEC3 = {"type": "array", "items": _NNUM, "minItems": 3, "maxItems": 3}
_NUMS = {"type": "array", "items": _NNUM}
_INTS = {"type": "array", "items": _INT}


def _xyz(desc: str, nullable: bool = False) -> dict:
    """Columns x, y, z (element i: drone i of /mission.drones; null: none or not finite)."""
    return {"type": ["object", "null"] if nullable else "object", "description": desc,
            "properties": {"x": _NUMS, "y": _NUMS, "z": _NUMS}, "required": ["x", "y", "z"]}
_NVEC3 = {"type": ["array", "null"], "items": _NNUM, "minItems": 3, "maxItems": 3}


def _schema(name: str, desc: str, props: dict[str, Any], required: list[str] | None = None) -> dict:
    return {"title": name, "description": desc, "type": "object", "properties": props,
            "required": list(props) if required is None else required}


CUSTOM_SCHEMAS: dict[str, dict] = {
    "cfflock.Mission": _schema("cfflock.Mission", "The mission as loaded, once per run", {
        "name": _STR, "path": _NSTR, "yaml": _STR, "mode": {"enum": ["sim", "mock", "real"]},
        "controller": _STR, "controller_preset": _NSTR, "controller_source": _NSTR,
        "controller_params": {"type": "object"}, "llc": _NSTR, "seed": {"type": ["integer", "null"]},
        "drones": {"type": "array", "items": {"type": "object", "properties": {"id": _STR, "uri": _STR},
                                              "required": ["id"]}},
        "fence": {"type": "object", "properties": {"min": _VEC3, "max": _VEC3}, "required": ["min", "max"]},
        "obstacles": {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 3,
                                                 "maxItems": 3}},
        "thresholds": {"type": "object", "properties": {"dist_thr": _NNUM, "clear_thr": _NNUM,
                                                        "comp_thr": _NNUM}},
        "rate_hz": _NUM, "cfflock_version": _STR, "cfflock_log_version": _STR,
    }, required=["name", "drones", "cfflock_log_version"]),
    "cfflock.Fleet": _schema("cfflock.Fleet", (
        "Every drone at one loop tick, columnar: element i of each array is drone i of /mission.drones"), {
        "t": _NUM, "ids": {"type": "array", "items": _STR}, "est": _xyz("last accepted state estimates [m]"),
        "truth": _xyz("ground truth [m] (simulation only, else null)", nullable=True),
        "sent": _xyz("set-points streamed after the safety filter [m]"), "raw": _xyz("controller output [m]"),
        "speed": _NUMS, "vbat": _NUMS, "age_s": _NUMS, "state": {"type": "array", "items": _STR},
        "link": {"type": "array", "items": _STR}, "member": {"type": "array", "items": _BOOL},
    }),
    "cfflock.Estimates": _schema("cfflock.Estimates", (
        "The state estimates the radio delivered in one tick, columnar, one element per packet"), {
        "t": _NUM, "index": _INTS, "t_recv": _NUMS, "t_drone": _NUMS, "pos": _xyz("estimated position [m]"),
        "vbat": _NUMS, "supervisor": _INTS,
    }),
    "cfflock.DroneState": _schema("cfflock.DroneState", "One drone, one loop tick (format 1.x)", {
        "t": _NUM, "drone": _STR, "index": _INT, "pos": _VEC3, "truth": _NVEC3, "setpoint": _NVEC3,
        "speed": _NNUM, "vbat": _NNUM, "state": _STR, "link": _STR, "age_s": _NNUM, "member": _BOOL,
    }),
    "cfflock.Estimate": _schema("cfflock.Estimate", "One state estimate as received", {
        "t_recv": _NUM, "drone": _STR, "index": _INT, "t_drone": _NNUM, "pos": _VEC3, "vbat": _NNUM,
        "supervisor": _INT,
    }),
    "cfflock.Truth": _schema("cfflock.Truth", "Ground truth (simulation only)", {
        "t": _NUM, "pos": {"type": "array", "items": _VEC3}}),
    "cfflock.Setpoints": _schema("cfflock.Setpoints", "Set-points of every drone (null = none)", {
        "t": _NUM, "setpoints": {"type": "array", "items": _NVEC3}}),
    "cfflock.Phase": _schema("cfflock.Phase", "Mission phase change", {
        "t": _NUM, "phase": {"enum": ["preflight", "takeoff", "flock", "land", "landed", "aborted"]},
        "detail": _NSTR}, required=["t", "phase"]),
    "cfflock.SafetyEvent": _schema("cfflock.SafetyEvent", "A safety-layer decision", {
        "t": _NUM, "drone": _NSTR, "kind": _STR, "action": _STR, "reason": _STR}),
    "cfflock.Metrics": _schema("cfflock.Metrics", (
        "Flock metrics per tick; null = infinite/undefined; the thresholds repeated (2.0) so a plot draws them"), {
        "t": _NUM, "dist_min": _NNUM, "comp_max": _NNUM, "clear_obj": _NNUM, "in_window": _BOOL,
        "n_members": _INT, "dist_thr": _NNUM, "comp_thr": _NNUM, "clear_thr": _NNUM},
        required=["t", "dist_min", "comp_max", "clear_obj", "in_window", "n_members"]),
    "cfflock.LoopTiming": _schema("cfflock.LoopTiming", "Control loop timing per tick", {
        "t": _NUM, "tick": _INT, "duration_s": _NNUM, "lateness_s": _NNUM, "missed_total": _INT,
        "late_total": _INT}),
    "cfflock.Summary": _schema("cfflock.Summary", "Run outcome, written once at close", {
        "outcome": {"enum": ["completed", "aborted"]}, "reason": _NSTR, "duration_s": _NNUM,
        "ticks": {"type": ["integer", "null"]}, "missed_ticks": {"type": ["integer", "null"]},
        "late_ticks": {"type": ["integer", "null"]},
        "dropped": {"type": "object", "additionalProperties": _INT}, "complete": _BOOL,
        "errors": {"type": "array", "items": _STR}, "drone_stats": {"type": "object"},
    }, required=["outcome", "dropped", "complete"]),
    "cfflock.Any": {"title": "cfflock.Any", "description": "Untyped cfflock topic", "type": "object"},
}

#: the per-drone topics of format 1.x, read but no longer written
V1_TOPIC_SCHEMAS: dict[str, str] = {
    "/drone/state": "cfflock.DroneState", "/estimate": "cfflock.Estimate", "/truth": "cfflock.Truth",
    "/setpoint/raw": "cfflock.Setpoints", "/setpoint/sent": "cfflock.Setpoints"}
#: topic -> schema name (a topic not listed here is written with ``cfflock.Any``)
TOPIC_SCHEMAS: dict[str, str] = {
    "/mission": "cfflock.Mission", "/fleet": "cfflock.Fleet", "/estimates": "cfflock.Estimates",
    **V1_TOPIC_SCHEMAS, "/phase": "cfflock.Phase", "/safety/event": "cfflock.SafetyEvent",
    "/metrics": "cfflock.Metrics",
    "/loop/timing": "cfflock.LoopTiming", "/summary": "cfflock.Summary", "/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms", "/log": "foxglove.Log",
}
TOPICS = tuple(TOPIC_SCHEMAS)
ALL_SCHEMAS: dict[str, dict] = {**CUSTOM_SCHEMAS, **FOXGLOVE_SCHEMAS}

#: the /metrics fields with their threshold rules (cfflock.vocab.RULE_OF), in the order a run report and the plot
#: show them: distance, clearance, compactness
REPORT_RULES: tuple[MetricRule, ...] = tuple(RULE_OF[m] for m in ("dist_min", "clear_obj", "comp_max"))
#: the thresholds a log without them in /mission is judged by (cfflock.vocab's defaults, in report order)
REPORT_THRESHOLDS: dict[str, float] = {r.threshold: r.default for r in REPORT_RULES}

# --------------------------------------------------------------------------------------------- JSON
# JSON has no inf/NaN tokens and Foxglove's parser rejects them: non-finite floats are written as null, and
# the reader takes null as "infinite or undefined".


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):  # not C-contiguous (orjson takes the others as they are)
        return np.ascontiguousarray(o)
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, frozenset)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, enum.Enum):
        return o.value
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def finite_json(o: Any) -> Any:
    """``o`` as plain JSON data: non-finite floats become None, numpy values Python ones, tuples lists."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): finite_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_json(v) for v in o]
    if isinstance(o, np.ndarray):
        return finite_json(o.tolist())
    if isinstance(o, np.generic):
        return finite_json(o.item())
    return o


_OPT = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def encode_json(payload: dict) -> bytes:
    """Compact JSON straight from numpy arrays (orjson): non-finite floats, numpy's too, become null."""
    return orjson.dumps(payload, default=_default, option=_OPT)


def complete_payload(topic: str, log_time_ns: int, payload: dict) -> dict:
    """What is written for ``payload``: ``/mission`` gets the log format version, a short ``/log``
    ``{level, message}`` becomes a full ``foxglove.Log`` (the live view sends the same)."""
    if topic == "/mission":
        payload = {**payload, "cfflock_log_version": LOG_VERSION}
        payload.setdefault("cfflock_version", __version__)
    elif topic == "/log" and len(payload) < 6:
        payload = log_message(log_time_ns, payload.get("level", 2), payload.get("message", ""),
                              payload.get("name", "cfflock")) | {
            k: v for k, v in payload.items() if k in ("file", "line", "timestamp")}
    return payload


def log_time(start_unix_ns: int, t: float) -> int:
    """The log time (Unix ns) of mission time ``t``; a value that is no time gives the start."""
    try:
        return max(start_unix_ns + round(float(t) * 1e9), 0)
    except (TypeError, ValueError, OverflowError):
        return start_unix_ns


def num(v: Any) -> float | None:
    """A payload value as a finite float, or None (null, missing, non-numeric, bool, inf, NaN)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


# --------------------------------------------------------------------------------------------- drones


@dataclass
class DroneStats:
    """One drone's battery and link figures over a run, from its ``/drone/state`` and ``/estimate`` messages.

    The writer feeds every message it writes and stores :meth:`as_summary` in ``/summary.drone_stats``, so
    replay need not decode every state of a finished log; the reader feeds the messages of a log without
    ``/summary`` (unfinished, damaged) through the same code. Values that are not finite numbers are skipped.
    """

    states: int = 0
    estimates: int = 0
    vbat_min: float | None = None
    vbat_sum: float = 0.0  # summed in message order: the mean is bit-identical on both sides
    vbat_n: int = 0
    age_max_s: float = 0.0
    t_first_estimate: float | None = None
    t_last_estimate: float | None = None

    def add_state(self, p: dict) -> None:
        self.states += 1
        v = num(p.get("vbat"))
        if v is not None:
            self.vbat_min = v if self.vbat_min is None else min(self.vbat_min, v)
            self.vbat_sum += v
            self.vbat_n += 1
        a = num(p.get("age_s"))
        if a is not None and a > self.age_max_s:
            self.age_max_s = a

    def add_estimate(self, p: dict) -> None:
        t = num(p.get("t_recv"))
        if t is None:
            return
        self.estimates += 1
        self.t_first_estimate = t if self.t_first_estimate is None else min(self.t_first_estimate, t)
        self.t_last_estimate = t if self.t_last_estimate is None else max(self.t_last_estimate, t)

    def as_summary(self) -> dict:
        """The ``/summary.drone_stats`` entry of this drone."""
        return {"vbat_min": self.vbat_min, "vbat_mean": self.vbat_sum / self.vbat_n if self.vbat_n else None,
                "age_max_s": self.age_max_s, "states": self.states, "estimates": self.estimates,
                "t_first_estimate": self.t_first_estimate, "t_last_estimate": self.t_last_estimate}

    @staticmethod
    def add(stats: dict[str, DroneStats], topic: str, p: dict) -> None:
        """Feed one message of any topic into the per-drone table ``stats`` (messages without a drone are
        skipped)."""
        if topic not in ("/drone/state", "/estimate") or p.get("drone") is None:
            return
        did = str(p["drone"])
        s = stats.get(did)
        if s is None:
            s = stats[did] = DroneStats()
        if topic == "/drone/state":
            s.add_state(p)
        else:
            s.add_estimate(p)

    @staticmethod
    def of_messages(states: list[dict], estimates: list[dict]) -> dict[str, dict]:
        """``/summary.drone_stats`` recomputed from a 1.x log's messages, drones in id order (a 2.x log:
        :func:`cfflock.log.fleet.drone_stats`)."""
        stats: dict[str, DroneStats] = {}
        for p in states:
            DroneStats.add(stats, "/drone/state", p)
        for p in estimates:
            DroneStats.add(stats, "/estimate", p)
        return {did: stats[did].as_summary() for did in sorted(stats)}

    @staticmethod
    def report(entry: dict) -> dict:
        """A ``/summary.drone_stats`` entry (as written, or recomputed) plus ``estimate_rate_hz``."""
        out = dict(entry)
        n, t0, t1 = out.get("estimates") or 0, num(out.get("t_first_estimate")), num(out.get("t_last_estimate"))
        ok = n > 1 and t0 is not None and t1 is not None and t1 > t0
        out["estimate_rate_hz"] = (n - 1) / (t1 - t0) if ok else None
        return out

