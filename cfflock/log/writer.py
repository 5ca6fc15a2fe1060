"""Flight recorder: every run to one MCAP file, written off the control loop's hot path.

Why it looks like this:
* ``log()`` only appends to a bounded deque (no lock, no I/O, no JSON), so a slow or full disk can
  never stall the loop; when the deque is full the message is dropped and counted per topic.
* One writer thread owns the (not thread-safe) ``mcap`` Writer, encodes JSON, and calls
  ``writer.flush()`` + ``os.fsync()`` every ``flush_interval_s`` so a SIGKILL loses at most that much
  (the Python writer otherwise keeps up to 1 MiB in memory and the header in an 8 KiB buffer).
* The file is ``*.mcap.part`` until ``finish()`` succeeded, then renamed to ``*.mcap``: an unfinished
  log is obvious from its name, and ``cfflock.log.reader`` recovers it by a linear scan.
* JSON has no inf/NaN: every non-finite float is written as ``null`` (documented in docs/logging.md).

Memory: the deque is bounded (``queue_max`` messages); the mcap Writer keeps one ChunkIndex and the
message indexes of the open chunk, i.e. ~100 bytes per closed chunk (one per flush, so about
0.7 MB per hour at 2 flushes/s) — slow, bounded by run length, and noted here on purpose.
"""

from __future__ import annotations

import collections
import json
import math
import os
import re
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from cfflock import __version__
from cfflock.log.foxglove import FOXGLOVE_SCHEMAS, log_message

LOG_VERSION = "1.0"  # cfflock_log_version: bump the major on incompatible payload changes

# --------------------------------------------------------------------------------------------
# custom schemas (one per topic, "type": "object" so Foxglove can plot fields)

_NUM = {"type": "number"}
_NNUM = {"type": ["number", "null"]}
_STR = {"type": "string"}
_NSTR = {"type": ["string", "null"]}
_BOOL = {"type": "boolean"}
_INT = {"type": "integer"}
_VEC3 = {"type": "array", "items": _NNUM, "minItems": 3, "maxItems": 3}
_NVEC3 = {"type": ["array", "null"], "items": _NNUM, "minItems": 3, "maxItems": 3}


def _schema(name: str, desc: str, props: dict[str, Any], required: list[str] | None = None) -> dict:
    return {"title": name, "description": desc, "type": "object", "properties": props,
            "required": list(props) if required is None else required}


CUSTOM_SCHEMAS: dict[str, dict] = {
    "cfflock.Mission": _schema("cfflock.Mission", "The mission as loaded, once per run", {
        "name": _STR, "path": _NSTR, "yaml": _STR, "mode": {"enum": ["sim", "mock", "real"]},
        "controller": {"enum": ["spc", "pfc"]}, "llc": _NSTR, "seed": {"type": ["integer", "null"]},
        "drones": {"type": "array", "items": {"type": "object", "properties": {"id": _STR, "uri": _STR},
                                              "required": ["id"]}},
        "fence": {"type": "object", "properties": {"min": _VEC3, "max": _VEC3}, "required": ["min", "max"]},
        "obstacles": {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 3,
                                                 "maxItems": 3}},
        "thresholds": {"type": "object", "properties": {"dist_thr": _NNUM, "clear_thr": _NNUM,
                                                        "comp_thr": _NNUM}},
        "rate_hz": _NUM, "cfflock_version": _STR, "cfflock_log_version": _STR,
    }, required=["name", "drones", "cfflock_log_version"]),
    "cfflock.DroneState": _schema("cfflock.DroneState", "One drone, one loop tick", {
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
    "cfflock.Metrics": _schema("cfflock.Metrics", "Flock metrics per tick; null = infinite/undefined", {
        "t": _NUM, "dist_min": _NNUM, "comp_max": _NNUM, "clear_obj": _NNUM, "in_window": _BOOL,
        "n_members": _INT}),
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

#: topic -> schema name
TOPIC_SCHEMAS: dict[str, str] = {
    "/mission": "cfflock.Mission", "/drone/state": "cfflock.DroneState", "/estimate": "cfflock.Estimate",
    "/truth": "cfflock.Truth", "/setpoint/raw": "cfflock.Setpoints", "/setpoint/sent": "cfflock.Setpoints",
    "/phase": "cfflock.Phase", "/safety/event": "cfflock.SafetyEvent", "/metrics": "cfflock.Metrics",
    "/loop/timing": "cfflock.LoopTiming", "/summary": "cfflock.Summary", "/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms", "/log": "foxglove.Log",
}

ALL_SCHEMAS: dict[str, dict] = {**CUSTOM_SCHEMAS, **FOXGLOVE_SCHEMAS}

# --------------------------------------------------------------------------------------------
# JSON encoding without inf/NaN tokens


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, tuple)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _sanitize(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): _sanitize(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_sanitize(v) for v in o]
    if isinstance(o, np.ndarray):
        return _sanitize(o.tolist())
    if isinstance(o, np.generic):
        return _sanitize(o.item())
    return o


_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_default).encode


def encode_json(payload: dict) -> bytes:
    """Compact JSON; non-finite floats become null (fast path first, sanitise only on failure)."""
    try:
        return _dumps(payload).encode()
    except ValueError:
        return _dumps(_sanitize(payload)).encode()


# --------------------------------------------------------------------------------------------


def _safe_name(mission: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", mission).strip("-.") or "run"
    return s[:64]


def _claim_path(directory: Path, stem: str) -> tuple[Path, Path]:
    """Final and .part paths that collide with nothing on disk (O_EXCL claims the .part)."""
    for k in range(1, 10_000):
        base = stem if k == 1 else f"{stem}_{k}"
        final = directory / f"{base}.mcap"
        part = directory / f"{base}.mcap.part"
        if final.exists():
            continue
        try:
            fd = os.open(part, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            continue
        os.close(fd)
        return final, part
    raise FileExistsError(f"no free log name for {stem} in {directory}")


class Recorder:
    """MCAP flight recorder; see module docstring. Not reusable after ``close()``."""

    def __init__(self, directory: str | Path, mission_name: str, start_unix_ns: int | None = None,
                 flush_interval_s: float = 0.5, queue_max: int = 20_000,
                 opener: Callable[[Path], IO[bytes]] | None = None, chunk_size: int = 1024 * 1024,
                 close_timeout_s: float = 30.0) -> None:
        """``opener(path) -> binary stream`` is injectable (tests simulate slow/full disks)."""
        self.start_unix_ns = int(time.time_ns() if start_unix_ns is None else start_unix_ns)
        self.mission_name = mission_name
        self.flush_interval_s = float(flush_interval_s)
        self.queue_max = int(queue_max)
        self.close_timeout_s = float(close_timeout_s)
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        stamp = datetime.fromtimestamp(self.start_unix_ns / 1e9).strftime("%Y%m%d-%H%M%S")
        self._final, self._part = _claim_path(directory, f"{stamp}_{_safe_name(mission_name)}")
        self.path: Path = self._part
        self._q: collections.deque = collections.deque()
        self._dropped_loop: dict[str, int] = {}
        self._dropped_writer: dict[str, int] = {}
        self.errors: list[str] = []
        self.messages_written = 0
        self._closing = False
        self._closed = False
        self._summary: dict = {}
        self._broken = False
        self._stats = _DroneStats()
        self._stream = opener(self._part) if opener else open(self._part, "wb")  # noqa: SIM115
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"cfflock/{__version__}")
        self._writer.add_metadata("cfflock", {
            "cfflock_log_version": LOG_VERSION, "cfflock_version": __version__,
            "mission": mission_name, "start_unix_ns": str(self.start_unix_ns)})
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._sync()
        self._thread = threading.Thread(target=self._run, name="cfflock-recorder", daemon=True)
        self._thread.start()

    # ---- hot path ---------------------------------------------------------------------------
    def log(self, topic: str, t: float, payload: dict) -> None:
        """Enqueue one message; never blocks. Do not mutate ``payload`` afterwards."""
        if self._closing or len(self._q) >= self.queue_max:
            self._dropped_loop[topic] = self._dropped_loop.get(topic, 0) + 1
            return
        self._q.append((topic, t, payload))

    # ---- status -----------------------------------------------------------------------------
    @property
    def dropped(self) -> dict[str, int]:
        out = dict(self._dropped_loop)
        for k, v in list(self._dropped_writer.items()):
            out[k] = out.get(k, 0) + v
        return out

    @property
    def complete(self) -> bool:
        """True only if every logged message reached the file and nothing failed."""
        return not self.errors and not any(self.dropped.values())

    @property
    def queued(self) -> int:
        return len(self._q)

    # ---- close ------------------------------------------------------------------------------
    def close(self, summary: dict | None = None) -> Path:
        """Drain, write /summary, finish (index + footer), fsync, rename .part -> .mcap."""
        if self._closed:
            return self.path
        self._summary = dict(summary or {})
        self._closing = True
        self._thread.join(self.close_timeout_s)
        if self._thread.is_alive():
            self.errors.append(
                f"recorder did not finish within {self.close_timeout_s:g} s; log left unfinished")
        self._closed = True
        return self.path

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close({"outcome": "completed", "reason": ""} | self._summary)
        else:
            self.close({"outcome": "aborted", "reason": f"{exc_type.__name__}: {exc}"})

    # ---- writer thread ----------------------------------------------------------------------
    def _sync(self) -> None:
        self._writer.flush()
        try:
            os.fsync(self._stream.fileno())
        except (AttributeError, OSError, ValueError):  # injected streams may have no fd
            pass

    def _fail(self, what: str, e: BaseException) -> None:
        if not self._broken:
            self.errors.append(f"{what}: {type(e).__name__}: {e}")
        self._broken = True

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sname = TOPIC_SCHEMAS.get(topic, "cfflock.Any")
            sid = self._schema_ids.get(sname)
            if sid is None:
                data = json.dumps(ALL_SCHEMAS[sname], separators=(",", ":")).encode()
                sid = self._schema_ids[sname] = self._writer.register_schema(sname, "jsonschema", data)
            cid = self._channels[topic] = self._writer.register_channel(topic, "json", sid)
        return cid

    def _write(self, topic: str, t: float, payload: dict) -> None:
        if topic == "/mission":
            payload = {**payload, "cfflock_log_version": LOG_VERSION}
            payload.setdefault("cfflock_version", __version__)
        elif topic == "/log" and len(payload) < 6:  # complete short {level, message} into foxglove.Log
            payload = log_message(self.start_unix_ns + round(float(t) * 1e9), payload.get("level", 2),
                                  payload.get("message", ""), payload.get("name", "cfflock")) | {
                k: v for k, v in payload.items() if k in ("file", "line", "timestamp")}
        self._stats.update(topic, payload)
        data = encode_json(payload)
        try:
            lt = self.start_unix_ns + round(float(t) * 1e9)
        except (TypeError, ValueError, OverflowError):
            lt = self.start_unix_ns
        lt = max(lt, 0)
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._writer.add_message(self._channel(topic), lt, data, lt, seq)
        self.messages_written += 1

    def _drain(self) -> None:
        q = self._q
        while q:
            topic, t, payload = q.popleft()
            if self._broken:
                self._dropped_writer[topic] = self._dropped_writer.get(topic, 0) + 1
                continue
            try:
                self._write(topic, t, payload)
            except OSError as e:
                self._fail("write", e)
                self._dropped_writer[topic] = self._dropped_writer.get(topic, 0) + 1
            except Exception as e:  # a bad payload must not kill the recorder
                self._dropped_writer[topic] = self._dropped_writer.get(topic, 0) + 1
                self.errors.append(f"{topic}: could not encode payload: {type(e).__name__}: {e}")

    def _run(self) -> None:
        last = time.monotonic()
        while True:
            closing = self._closing
            self._drain()
            now = time.monotonic()
            if not self._broken and now - last >= self.flush_interval_s:
                try:
                    self._sync()
                except OSError as e:
                    self._fail("flush", e)
                last = now
            if closing and not self._q:
                break
            if not self._q:
                time.sleep(min(0.01, self.flush_interval_s / 4))
        self._finish()

    def _finish(self) -> None:
        s = self._summary
        s.setdefault("outcome", "completed")
        s.setdefault("reason", "")
        t_end = s.get("duration_s")
        s["drone_stats"] = self._stats.result()
        finished = False
        if not self._broken:
            try:
                s["dropped"] = self.dropped
                s["complete"] = self.complete
                s["errors"] = list(self.errors)
                self._write("/summary", float(t_end) if isinstance(t_end, (int, float)) else 0.0, s)
                self._writer.finish()
                self._sync()
                finished = True
            except OSError as e:
                self._fail("finish", e)
        try:
            self._stream.close()
        except OSError as e:
            self._fail("close", e)
        if finished:
            try:
                os.replace(self._part, self._final)
                self.path = self._final
            except OSError as e:
                self._fail("rename", e)


class _DroneStats:
    """Per-drone battery/link aggregates kept by the writer so replay need not rescan every state."""

    def __init__(self) -> None:
        self.d: dict[str, list] = {}  # id -> [vmin, vsum, vn, age_max, n_state, n_est, t0, t1]

    def _get(self, did: str) -> list:
        r = self.d.get(did)
        if r is None:
            r = self.d[did] = [math.inf, 0.0, 0, 0.0, 0, 0, None, None]
        return r

    def update(self, topic: str, p: dict) -> None:
        try:
            if topic == "/drone/state":
                r = self._get(str(p["drone"]))
                r[4] += 1
                v = p.get("vbat")
                if isinstance(v, (int, float)) and math.isfinite(v):
                    r[0] = min(r[0], v)
                    r[1] += v
                    r[2] += 1
                a = p.get("age_s")
                if isinstance(a, (int, float)) and a > r[3]:
                    r[3] = float(a)
            elif topic == "/estimate":
                r = self._get(str(p["drone"]))
                r[5] += 1
                t = float(p["t_recv"])
                r[6] = t if r[6] is None else min(r[6], t)
                r[7] = t if r[7] is None else max(r[7], t)
        except (KeyError, TypeError, ValueError):
            pass

    def result(self) -> dict:
        return {k: {"vbat_min": r[0] if r[2] else None, "vbat_mean": r[1] / r[2] if r[2] else None,
                    "age_max_s": r[3], "states": r[4], "estimates": r[5],
                    "t_first_estimate": r[6], "t_last_estimate": r[7]}
                for k, r in self.d.items()}


def synthetic_run(rec: Recorder, duration_s: float = 4.0, n: int = 9, rate_hz: float = 20.0,
                  scene_hz: float = 10.0, seed: int = 0, summary: dict | None = None,
                  close: bool = True) -> dict:
    """Feed ``rec`` a plausible flock run (all topics) as fast as possible; for tests, benchmarks and
    a demo log to open in Foxglove. Returns what was logged (counts, violation times) for checks."""
    from cfflock.log.foxglove import frame_transforms, log_message, scene_update

    rng = np.random.default_rng(seed)
    names = [f"cf{i + 1}" for i in range(n)]
    obstacles = np.array([[0.0, 1.5, 0.2], [1.0, -1.0, 0.15]])
    fmin, fmax = np.array([-3.0, -3.0, 0.0]), np.array([3.0, 3.0, 2.5])
    thr = {"dist_thr": 0.20, "clear_thr": 0.28, "comp_thr": 4.0}
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = np.c_[0.8 * np.cos(ang), 0.8 * np.sin(ang), np.zeros(n)]
    rec.log("/mission", 0.0, {
        "name": rec.mission_name, "path": "missions/synthetic.yaml", "yaml": "name: synthetic\n",
        "mode": "sim", "controller": "spc", "llc": "A", "seed": seed,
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
        for i, nm in enumerate(names):
            log("/estimate", t, {"t_recv": t, "drone": nm, "index": i, "t_drone": t - 0.004,
                                 "pos": est[i].tolist(), "vbat": 4.1 - 0.05 * t / T - 0.01 * i,
                                 "supervisor": 3})
            log("/drone/state", t, {
                "t": t, "drone": nm, "index": i, "pos": est[i].tolist(), "truth": truth[i].tolist(),
                "setpoint": sp[i].tolist(), "speed": 0.1, "vbat": 4.1 - 0.05 * t / duration_s - 0.01 * i,
                "state": "flying", "link": "up", "age_s": 0.004 + 0.001 * i, "member": True})
        log("/truth", t, {"t": t, "pos": truth.tolist()})
        log("/setpoint/raw", t, {"t": t, "setpoints": sp.tolist()})
        log("/setpoint/sent", t, {"t": t, "setpoints": [None] + sp[1:].tolist()})
        in_win = 0.25 * duration_s <= t < 0.85 * duration_s
        dmin = 0.15 if viol["dist_min"][0] <= t < viol["dist_min"][1] else 0.35
        clr = 0.25 if viol["clear_obj"][0] <= t < viol["clear_obj"][1] else 0.6
        log("/metrics", t, {"t": t, "dist_min": dmin, "comp_max": 1.2 + 0.1 * np.sin(t),
                            "clear_obj": clr if k else math.inf, "in_window": in_win, "n_members": n})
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
            log("/scene", t, scene_update(t_ns, truth, names, obstacles, fmin, fmax, np.array([0, 0, 1.0]),
                                          sp))
            log("/tf", t, frame_transforms(t_ns, truth, names))
    info = {"counts": counts, "ticks": ticks, "violations": viol, "names": names, "thresholds": thr}
    if close:
        info["path"] = rec.close({"outcome": "completed", "reason": "", "duration_s": (ticks - 1) * dt,
                                  "ticks": ticks, "missed_ticks": 0, "late_ticks": late_total,
                                  **(summary or {})})
    return info


__all__ = ["Recorder", "synthetic_run", "LOG_VERSION", "TOPIC_SCHEMAS", "CUSTOM_SCHEMAS", "ALL_SCHEMAS",
           "encode_json"]
