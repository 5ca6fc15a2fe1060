"""Read cfflock MCAP logs back: run tables, run summaries, repair, dashboard playback.

Why it is built this way:
* Finished files are read with the seeking reader (summary + chunk indexes), topic-filtered, so a
  10-minute log is summarised without decoding all per-drone messages (the recorder keeps per-drone
  battery/link aggregates in ``/summary``).
* Unfinished (``*.mcap.part``, no footer) or damaged files fall back to a linear scan with
  ``StreamReader`` up to the last complete record: "unfinished log, recovered up to t = ... s".
* Every public function raises only :class:`ReplayError` (one line, for the CLI to print and exit 2)
  or returns a partial result; unexpected exceptions from the mcap library or from damaged payloads
  are converted at the boundary.
"""

from __future__ import annotations

import functools
import json
import math
import struct
import sys
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, TypeVar

import lz4.frame
import numpy as np
import zstandard
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from cfflock.log.writer import LOG_VERSION

MAGIC = b"\x89MCAP0\r\n"
_RECORD_LIMIT = 256 * 2**20  # garbage lengths -> error instead of a huge allocation
SUPPORTED_MAJOR = int(LOG_VERSION.split(".")[0])
DEFAULT_THRESHOLDS = {"dist_thr": 0.20, "clear_thr": 0.28, "comp_thr": 4.0}
# metric -> (threshold key, violated when value is "below" or "above" it)
METRIC_RULES = {"dist_min": ("dist_thr", "below"), "clear_obj": ("clear_thr", "below"),
                "comp_max": ("comp_thr", "above")}
LIGHT_TOPICS = ("/mission", "/summary", "/phase", "/safety/event", "/metrics", "/loop/timing")
HEAVY_TOPICS = ("/drone/state", "/estimate")


class ReplayError(Exception):
    """A log cannot be read at all (the message is one line, fit for the CLI)."""


F = TypeVar("F", bound=Callable[..., Any])


def _guard(fn: F) -> F:
    @functools.wraps(fn)
    def wrapper(*a, **kw):
        try:
            return fn(*a, **kw)
        except ReplayError:
            raise
        except MemoryError as e:
            raise ReplayError(f"{_p(a)}: log too damaged to read (out of memory)") from e
        except Exception as e:
            raise ReplayError(f"{_p(a)}: cannot read log: {type(e).__name__}: {e}".splitlines()[0]) from e
    return wrapper  # type: ignore[return-value]


def _p(a: tuple) -> str:
    return str(a[0]) if a else "log"


# --------------------------------------------------------------------------------------------
# low-level reading


@dataclass
class LogData:
    """Decoded messages of the requested topics plus how the file was read."""

    path: Path
    messages: dict[str, list[tuple[int, dict]]]
    metadata: dict[str, dict[str, str]]
    finished: bool  # footer read and summary usable
    recovered: bool  # unfinished or damaged: read by linear scan, possibly partial
    note: str  # human-readable reading note ("" when all fine)
    corrupt: int  # messages whose JSON could not be decoded (skipped)
    start_ns: int | None
    last_ns: int | None

    def t(self, log_time: int) -> float:
        return (log_time - (self.start_ns or 0)) / 1e9

    def payloads(self, topic: str) -> list[dict]:
        return [p for _, p in self.messages.get(topic, [])]


def _check_magic(path: Path) -> None:
    if not path.exists():
        raise ReplayError(f"{path}: no such file")
    if not path.is_file():
        raise ReplayError(f"{path}: not a file")
    with open(path, "rb") as f:
        head = f.read(8)
    if head != MAGIC:
        raise ReplayError(f"{path}: not an MCAP file" + (" (empty)" if not head else ""))


def _decode(data: bytes) -> dict | None:
    try:
        d = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    return d if isinstance(d, dict) else None


_HDR = struct.Struct("<BQ")
_MSG = struct.Struct("<BQHIQQ")  # opcode, length, channel_id, sequence, log_time, publish_time
_OP_FOOTER, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA, _OP_DATA_END = 0x02, 0x04, 0x05, 0x06, 0x0C, 0x0F


class _Sink:
    """Collects decoded messages of the wanted topics while records are scanned."""

    def __init__(self, topics: set[str] | None) -> None:
        self.topics = topics
        self.msgs: dict[str, list] = {}
        self.chans: dict[int, str] = {}
        self.meta: dict[str, dict] = {}
        self.corrupt = 0
        self.last: int | None = None


def _str_at(buf, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError("string overruns record")
    return bytes(buf[pos + 4:end]).decode(), end


def _scan(buf: bytes, sink: _Sink) -> None:
    """Walk the records of a chunk (or of a record body run) without building record objects: only
    Channel and Message records are looked at, and only wanted messages are JSON-decoded."""
    pos, n = 0, len(buf)
    chans, topics, msgs = sink.chans, sink.topics, sink.msgs
    while pos < n:
        op, ln = _HDR.unpack_from(buf, pos)
        end = pos + 9 + ln
        if end > n:
            raise ValueError("record overruns chunk")
        if op == _OP_MESSAGE:
            _, _, cid, _, lt, _ = _MSG.unpack_from(buf, pos)
            topic = chans.get(cid)
            if topic is None:
                sink.corrupt += 1
            else:
                if sink.last is None or lt > sink.last:
                    sink.last = lt
                if topics is None or topic in topics:
                    d = _decode(buf[pos + 31:end])
                    if d is None:
                        sink.corrupt += 1
                    else:
                        msgs.setdefault(topic, []).append((lt, d))
        elif op == _OP_CHANNEL:
            (cid,) = struct.unpack_from("<H", buf, pos + 9)
            chans[cid], _ = _str_at(buf, pos + 13)
        pos = end


def _chunk_records(body: bytes) -> bytes:
    """Decompressed, CRC-checked records of one Chunk record body."""
    _t0, _t1, usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
    comp = bytes(body[32:32 + clen]).decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    data = body[40 + clen:40 + clen + rlen]
    if len(data) != rlen or usize > _RECORD_LIMIT:
        raise ValueError("chunk overruns record")
    if comp == "zstd":
        raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    elif comp == "lz4":
        raw = lz4.frame.decompress(data)
    elif comp == "":
        raw = bytes(data)
    else:
        raise ValueError(f"unknown compression {comp!r}")
    if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
        raise ValueError("chunk CRC mismatch")
    return raw


def _metadata(body: bytes, sink: _Sink) -> None:
    name, pos = _str_at(body, 0)
    (mlen,) = struct.unpack_from("<I", body, pos)
    pos += 4
    end = pos + mlen
    d = {}
    while pos < end:
        k, pos = _str_at(body, pos)
        v, pos = _str_at(body, pos)
        d[k] = v
    sink.meta[name] = d


def _read_seeking(path: Path, topics: set[str] | None) -> tuple[dict, dict, int, int | None]:
    """Finished file: summary gives channels and chunk offsets; chunks are scanned directly."""
    sink = _Sink(topics)
    with open(path, "rb") as f:
        r = SeekingReader(f, validate_crcs=True, record_size_limit=_RECORD_LIMIT)
        summary = r.get_summary()
        if summary is None or not summary.chunk_indexes:
            raise ValueError("no summary")
        for m in r.iter_metadata():
            sink.meta[m.name] = dict(m.metadata)
        sink.chans.update({cid: ch.topic for cid, ch in summary.channels.items()})
        wanted = None if topics is None else {cid for cid, t in sink.chans.items() if t in topics}
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if wanted is not None and ci.message_index_offsets and not wanted & set(ci.message_index_offsets):
                continue
            f.seek(ci.chunk_start_offset)
            op, ln = _HDR.unpack(f.read(9))
            if op != _OP_CHUNK or ln > _RECORD_LIMIT:
                raise ValueError("chunk index points at no chunk")
            body = f.read(ln)
            if len(body) != ln:
                raise ValueError("chunk cut short")
            _scan(_chunk_records(body), sink)
        last = summary.statistics.message_end_time if summary.statistics else sink.last
    return sink.msgs, sink.meta, sink.corrupt, last


def _read_linear(path: Path, topics: set[str] | None) -> tuple[dict, dict, int, int | None, bool, str]:
    """Unfinished/damaged file: records in file order up to the first bad or incomplete one.
    Returns (..., footer_seen, error name or "")."""
    sink = _Sink(topics)
    footer = False
    err = ""
    with open(path, "rb") as f:
        f.read(8)
        while True:
            head = f.read(9)
            if len(head) < 9:
                err = "EndOfFile" if head else ""
                break
            op, ln = _HDR.unpack(head)
            if ln > _RECORD_LIMIT:
                err = "RecordLengthLimitExceeded"
                break
            body = f.read(ln)
            if len(body) != ln:
                err = "EndOfFile"
                break
            try:
                if op == _OP_CHUNK:
                    _scan(_chunk_records(body), sink)
                elif op in (_OP_MESSAGE, _OP_CHANNEL):
                    _scan(head + body, sink)
                elif op == _OP_METADATA:
                    _metadata(body, sink)
                elif op == _OP_DATA_END:
                    footer = True  # data section complete; the summary that follows is not needed
                    break
                elif op == _OP_FOOTER:
                    footer = True
                    break
            except Exception as e:  # CRC, zstd, struct ...: keep what was read before this record
                err = type(e).__name__
                break
    return sink.msgs, sink.meta, sink.corrupt, sink.last, footer, err


def _start_ns(meta: dict, msgs: dict) -> int | None:
    try:
        return int(meta["cfflock"]["start_unix_ns"])
    except (KeyError, ValueError, TypeError):
        pass
    for topic in ("/phase", "/metrics", "/loop/timing", "/drone/state"):
        for lt, p in msgs.get(topic, [])[:1]:
            if isinstance(p.get("t"), (int, float)):
                return lt - round(p["t"] * 1e9)
    for lst in msgs.values():
        if lst:
            return min(lt for lt, _ in lst)
    return None


def _check_version(path: Path, meta: dict, msgs: dict) -> None:
    versions = []
    if "cfflock" in meta:
        versions.append(meta["cfflock"].get("cfflock_log_version"))
    for _, p in msgs.get("/mission", [])[:1]:
        versions.append(p.get("cfflock_log_version"))
    for v in versions:
        if v is None:
            continue
        try:
            major = int(str(v).split(".")[0])
        except ValueError as e:
            raise ReplayError(f"{path}: unknown log version {v!r}") from e
        if major > SUPPORTED_MAJOR:
            raise ReplayError(f"{path}: log version {v} is newer than this cfflock reads "
                              f"({LOG_VERSION}); upgrade cfflock")
    if not versions and not msgs.get("/mission") and not any(msgs.values()):
        raise ReplayError(f"{path}: no cfflock data in this MCAP file")


def _load(path: str | Path, topics: tuple[str, ...] | list[str] | None = None) -> LogData:
    """Read ``topics`` (all if None) from a finished or unfinished log; see module docstring."""
    path = Path(path)
    _check_magic(path)
    tset = set(topics) | {"/mission", "/summary"} if topics is not None else None
    note = ""
    try:
        msgs, meta, corrupt, last = _read_seeking(path, tset)
        finished, recovered = True, False
    except Exception:
        msgs, meta, corrupt, last, footer, err = _read_linear(path, tset)
        finished, recovered = False, True
        if footer and not err:
            note = "log index damaged; read by linear scan"
        elif not footer and err in ("", "EndOfFile"):
            note = "unfinished log"
        else:
            note = f"damaged log ({err})" if err else "damaged log"
    for lst in msgs.values():
        lst.sort(key=lambda x: x[0])
    start = _start_ns(meta, msgs)
    _check_version(path, meta, msgs)
    if corrupt and not note:
        note = f"{corrupt} corrupt messages skipped"
    data = LogData(path, msgs, meta, finished, recovered, note, corrupt, start, last)
    if recovered:
        up_to = data.t(last) if last is not None and start is not None else 0.0
        data.note = f"{note}, recovered up to t = {up_to:.2f} s"
    return data


# --------------------------------------------------------------------------------------------
# analysis


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def _intervals(ts: list[float], bad: list[bool]) -> list[list[float]]:
    out: list[list[float]] = []
    start = prev = None
    for t, b in zip(ts, bad, strict=False):
        if b:
            if start is None:
                start = t
            prev = t
        elif start is not None:
            out.append([start, prev])
            start = None
    if start is not None:
        out.append([start, prev])
    return out


def _metric_stats(metrics: list[dict], thr: dict) -> dict:
    """Min/max and violation intervals per metric. Only samples with in_window=True count when the
    flag is present (the mission's evaluation window); null (= infinite) values never violate."""
    rows = [m for m in metrics if m.get("in_window", True) is True] or metrics
    out = {}
    for name, (tkey, sense) in METRIC_RULES.items():
        ts, vals = [], []
        for m in rows:
            t, v = _num(m.get("t")), _num(m.get(name))
            if t is None:
                continue
            ts.append(t)
            vals.append(v)
        limit = _num(thr.get(tkey))
        bad = [v is not None and limit is not None and (v < limit if sense == "below" else v > limit)
               for v in vals]
        finite = [(v, t) for v, t in zip(vals, ts, strict=False) if v is not None]
        iv = _intervals(ts, bad)
        out[name] = {
            "min": min(finite)[0] if finite else None, "t_min": min(finite)[1] if finite else None,
            "max": max(finite)[0] if finite else None, "t_max": max(finite)[1] if finite else None,
            "threshold": limit, "violated_when": sense, "samples": len(ts),
            "violations": iv, "violation_samples": int(sum(bad)),
            "worst": (min(finite)[0] if sense == "below" else max(finite)[0]) if finite else None,
        }
    return out


def _timing(rows: list[dict]) -> dict:
    lat = np.array([v for v in (_num(r.get("lateness_s")) for r in rows) if v is not None])
    dur = np.array([v for v in (_num(r.get("duration_s")) for r in rows) if v is not None])
    last = rows[-1] if rows else {}
    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else None
    return {"ticks": len(rows), "missed": last.get("missed_total"), "late": last.get("late_total"),
            "lateness_p50_s": pct(lat, 50), "lateness_p99_s": pct(lat, 99),
            "lateness_max_s": float(lat.max()) if lat.size else None,
            "duration_p50_s": pct(dur, 50), "duration_p99_s": pct(dur, 99)}


def _drone_stats_from_messages(states: list[dict], estimates: list[dict]) -> dict:
    out: dict[str, dict] = {}
    acc: dict[str, list] = {}
    for s in states:
        did = str(s.get("drone"))
        a = acc.setdefault(did, [[], 0.0, 0])
        v = _num(s.get("vbat"))
        if v is not None:
            a[0].append(v)
        age = _num(s.get("age_s"))
        if age is not None and age > a[1]:
            a[1] = age
        a[2] += 1
    est: dict[str, list[float]] = {}
    for e in estimates:
        t = _num(e.get("t_recv"))
        if t is not None:
            est.setdefault(str(e.get("drone")), []).append(t)
    for did in sorted(set(acc) | set(est)):
        v, age, n = acc.get(did, [[], 0.0, 0])
        ts = est.get(did, [])
        out[did] = {"vbat_min": min(v) if v else None, "vbat_mean": sum(v) / len(v) if v else None,
                    "age_max_s": age, "states": n, "estimates": len(ts),
                    "t_first_estimate": min(ts) if ts else None, "t_last_estimate": max(ts) if ts else None}
    return out


def _finish_drone_stats(raw: dict) -> dict:
    out = {}
    for did, s in raw.items():
        s = dict(s)
        n, t0, t1 = s.get("estimates") or 0, _num(s.get("t_first_estimate")), _num(s.get("t_last_estimate"))
        ok = n > 1 and t0 is not None and t1 is not None and t1 > t0
        s["estimate_rate_hz"] = (n - 1) / (t1 - t0) if ok else None
        out[did] = s
    return out


def _analyse(data: LogData, light: bool = False) -> dict:
    mission = (data.payloads("/mission") or [{}])[0]
    summ = (data.payloads("/summary") or [None])[-1]
    thr = {**DEFAULT_THRESHOLDS, **{k: v for k, v in (mission.get("thresholds") or {}).items()
                                    if _num(v) is not None}}
    phases = sorted(({"t": _num(p.get("t")), "phase": p.get("phase"), "detail": p.get("detail")}
                     for p in data.payloads("/phase")), key=lambda p: p["t"] or 0.0)
    for a, b in zip(phases, phases[1:] + [None], strict=False):
        end = b["t"] if b else (data.t(data.last_ns) if data.last_ns is not None else None)
        a["duration_s"] = end - a["t"] if end is not None and a["t"] is not None else None
    events = sorted(data.payloads("/safety/event"), key=lambda e: _num(e.get("t")) or 0.0)
    metrics = _metric_stats(data.payloads("/metrics"), thr)
    t_last = data.t(data.last_ns) if data.last_ns is not None and data.start_ns is not None else None
    duration = _num(summ.get("duration_s")) if summ else None
    if duration is None:
        duration = t_last
    drones = [str(d.get("id")) for d in mission.get("drones") or [] if isinstance(d, dict)]
    out: dict[str, Any] = {
        "path": str(data.path),
        "mission": mission.get("name"), "controller": mission.get("controller"), "mode": mission.get("mode"),
        "llc": mission.get("llc"), "seed": mission.get("seed"), "rate_hz": mission.get("rate_hz"),
        "drones": drones, "thresholds": thr,
        "start_unix_ns": data.start_ns,
        "start_time": datetime.fromtimestamp(data.start_ns / 1e9).isoformat(timespec="seconds")
        if data.start_ns else None,
        "duration_s": duration,
        "outcome": summ.get("outcome") if summ else "unfinished",
        "reason": (summ.get("reason") if summ else data.note) or "",
        "log_complete": bool(summ.get("complete")) if summ else False,
        "dropped": summ.get("dropped", {}) if summ else {},
        "recorder_errors": summ.get("errors", []) if summ else [],
        "finished": data.finished, "recovered": data.recovered, "note": data.note,
        "recovered_up_to_s": t_last if data.recovered else None,
        "phases": phases, "events": events, "metrics": metrics,
    }
    if not light:
        raw = (summ or {}).get("drone_stats") if data.finished else None
        if not isinstance(raw, dict):
            raw = _drone_stats_from_messages(data.payloads("/drone/state"), data.payloads("/estimate"))
        out["drone_stats"] = _finish_drone_stats(raw)
        out["timing"] = _timing(data.payloads("/loop/timing"))
    return out


load = _guard(_load)


@_guard
def summarize(path: str | Path) -> dict:
    """Everything ``cfflock replay FILE`` shows, as plain JSON-able data."""
    data = _load(path, LIGHT_TOPICS)
    summ = (data.payloads("/summary") or [{}])[-1]
    if not (data.finished and isinstance(summ.get("drone_stats"), dict)):
        data = _load(path, LIGHT_TOPICS + HEAVY_TOPICS)  # no recorder aggregates: scan the states
    return _analyse(data)


@dataclass
class RunInfo:
    """One row of ``cfflock replay DIR``."""

    path: str
    start_time: str | None = None
    mission: str | None = None
    controller: str | None = None
    drones: int = 0
    duration_s: float | None = None
    outcome: str = "unreadable"
    reason: str = ""
    worst: dict[str, dict] = field(default_factory=dict)  # metric -> {value, threshold, violated}
    complete: bool = False
    recovered: bool = False
    error: str | None = None

    def as_dict(self) -> dict:
        return asdict(self)


def list_runs(directory: str | Path) -> list[RunInfo]:
    """One RunInfo per ``*.mcap`` / ``*.mcap.part`` in ``directory`` (unreadable files included)."""
    d = Path(directory)
    if not d.is_dir():
        raise ReplayError(f"{d}: not a directory")
    files = sorted(p for p in d.iterdir() if p.is_file() and (p.name.endswith(".mcap")
                                                              or p.name.endswith(".mcap.part")))
    runs = []
    for p in files:
        try:
            s = _light_summary(p)
        except ReplayError as e:
            runs.append(RunInfo(path=str(p), error=str(e)))
            continue
        worst = {k: {"value": m["worst"], "threshold": m["threshold"], "violated": bool(m["violations"])}
                 for k, m in s["metrics"].items()}
        runs.append(RunInfo(path=str(p), start_time=s["start_time"], mission=s["mission"],
                            controller=s["controller"], drones=len(s["drones"]), duration_s=s["duration_s"],
                            outcome=s["outcome"], reason=s["reason"], worst=worst,
                            complete=s["log_complete"], recovered=s["recovered"]))
    return runs


@_guard
def _light_summary(path: Path) -> dict:
    return _analyse(_load(path, LIGHT_TOPICS), light=True)


@_guard
def repair(path: str | Path, out: str | Path) -> dict:
    """Write an indexed, finished copy of everything readable in ``path`` to ``out``."""
    src, dst = Path(path), Path(out)
    _check_magic(src)
    if dst.resolve() == src.resolve():
        raise ReplayError(f"{dst}: repair output must differ from the input")
    n = 0
    err = ""
    schema_map: dict[int, int] = {0: 0}
    chan_map: dict[int, int] = {}
    last = None
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library="cfflock-repair")
        try:
            for rec in StreamReader(f, validate_crcs=True, record_size_limit=_RECORD_LIMIT).records:
                if isinstance(rec, Schema):
                    if rec.id not in schema_map:
                        schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    if rec.id not in chan_map and rec.schema_id in schema_map:
                        chan_map[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                              schema_map[rec.schema_id], dict(rec.metadata))
                elif isinstance(rec, Message):
                    cid = chan_map.get(rec.channel_id)
                    if cid is not None:
                        w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                        n += 1
                        last = rec.log_time if last is None else max(last, rec.log_time)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
        except Exception as e:
            err = type(e).__name__
        w.finish()
    return {"messages": n, "stopped_at": err or None, "last_log_time_ns": last, "out": str(dst)}


# --------------------------------------------------------------------------------------------
# playback frames


FRAME_TOPICS = ("/mission", "/phase", "/drone/state", "/metrics", "/safety/event")


def _stream(path: Path, topics: tuple[str, ...]) -> Iterator[tuple[str, int, dict]]:
    """Messages in log-time order for a finished file; file order (≈ time order) after a crash."""
    yielded = 0
    try:
        with open(path, "rb") as f:
            r = SeekingReader(f, validate_crcs=True, record_size_limit=_RECORD_LIMIT)
            if r.get_summary() is None:
                raise ValueError("no summary")
            for _s, ch, m in r.iter_messages(topics=list(topics), log_time_order=True):
                d = _decode(m.data)
                if d is not None:
                    yielded += 1
                    yield ch.topic, m.log_time, d
        return
    except Exception:
        if yielded:
            return  # partial: stop where the damage is
    data = _load(path, topics)
    merged = sorted(((tp, lt, p) for tp, lst in data.messages.items() for lt, p in lst), key=lambda x: x[1])
    yield from merged


@_guard
def frames(path: str | Path) -> Iterator[dict]:
    """Dashboard frames, one per logged tick: {t, phase, mission, drones, metrics, thresholds, events}."""
    path = Path(path)
    data = _load(path, ("/mission",))
    return _frames(path, data)


def _frames(path: Path, head: LogData) -> Iterator[dict]:
    mission = (head.payloads("/mission") or [{}])[0]
    thr = {**DEFAULT_THRESHOLDS, **(mission.get("thresholds") or {})}
    start = head.start_ns or 0
    order = [str(d.get("id")) for d in mission.get("drones") or [] if isinstance(d, dict)]
    drones: dict[str, dict] = {}
    metrics: dict = {}
    events: list[dict] = []
    phase = "preflight"
    cur = None
    dirty = False

    def frame(lt: int) -> dict:
        ids = order + sorted(k for k in drones if k not in order)
        return {"t": (lt - start) / 1e9, "phase": phase, "mission": mission,
                "drones": [drones[k] for k in ids if k in drones], "metrics": dict(metrics),
                "thresholds": thr, "events": list(events[-20:])}

    try:
        for topic, lt, p in _stream(path, FRAME_TOPICS):
            if cur is not None and lt != cur and dirty:
                yield frame(cur)
                dirty = False
            cur = lt
            if topic == "/drone/state":
                drones[str(p.get("drone"))] = p
                dirty = True
            elif topic == "/metrics":
                metrics = p
                dirty = True
            elif topic == "/phase":
                phase = str(p.get("phase"))
            elif topic == "/safety/event":
                events.append(p)
    except ReplayError:
        pass
    except Exception:  # damaged content mid-stream: end playback there
        pass
    if cur is not None and dirty:
        yield frame(cur)


# --------------------------------------------------------------------------------------------
# rendering


def _f(v: Any, fmt: str = ".2f") -> str:
    return "–" if v is None else format(v, fmt)


def render_run_table(runs: list[RunInfo]):
    """rich Table of runs (``cfflock replay DIR``)."""
    from rich.table import Table

    tab = Table(title="cfflock runs")
    for c in ("start", "mission", "ctrl", "drones", "duration", "outcome", "dist_min", "clear_obj",
              "comp_max", "log"):
        tab.add_column(c)
    for r in runs:
        if r.error:
            tab.add_row(r.start_time or "?", Path(r.path).name, "", "", "", "[red]unreadable[/]",
                        "", "", "", r.error[:60])
            continue
        cells = []
        for k in ("dist_min", "clear_obj", "comp_max"):
            w = r.worst.get(k, {})
            s = _f(w.get("value"))
            cells.append(f"[red]{s}[/]" if w.get("violated") else s)
        outcome = r.outcome + (f" ({r.reason})" if r.reason and r.outcome != "completed" else "")
        log = "complete" if r.complete else ("recovered" if r.recovered else "incomplete")
        tab.add_row(r.start_time or "?", r.mission or "?", r.controller or "?", str(r.drones),
                    _f(r.duration_s, ".1f") + " s", outcome, *cells, log)
    return tab


def render_summary(s: dict):
    """rich renderable for one run summary (``cfflock replay FILE``)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    parts: list[Any] = []
    nd = len(s.get("drones") or [])
    head = (f"{s.get('mission')}  {s.get('controller')}/{s.get('mode')}  {nd} drones  "
            f"start {s.get('start_time')}  duration {_f(s.get('duration_s'), '.1f')} s\n"
            f"outcome: {s.get('outcome')}" + (f" — {s['reason']}" if s.get("reason") else "")
            + f"   log {'complete' if s.get('log_complete') else 'INCOMPLETE'}")
    parts.append(Text(head))
    if s.get("recovered"):
        parts.append(Text(s.get("note") or "recovered", style="yellow"))
    if s.get("dropped"):
        parts.append(Text(f"dropped by recorder: {s['dropped']}", style="yellow"))
    ph = Table(title="phases")
    for c in ("t [s]", "phase", "duration [s]", "detail"):
        ph.add_column(c)
    for p in s.get("phases", []):
        ph.add_row(_f(p.get("t")), str(p.get("phase")), _f(p.get("duration_s")), str(p.get("detail") or ""))
    parts.append(ph)
    ev = Table(title=f"safety events ({len(s.get('events', []))})")
    for c in ("t [s]", "drone", "kind", "action", "reason"):
        ev.add_column(c)
    for e in s.get("events", [])[:50]:
        ev.add_row(_f(_num(e.get("t"))), str(e.get("drone") or "–"), str(e.get("kind")), str(e.get("action")),
                   str(e.get("reason")))
    parts.append(ev)
    mt = Table(title="metrics (evaluation window)")
    for c in ("metric", "min", "max", "threshold", "violations"):
        mt.add_column(c)
    for k, m in s.get("metrics", {}).items():
        iv = ", ".join(f"{a:.2f}–{b:.2f}" for a, b in m["violations"][:6]) + (" …" if len(m["violations"]) > 6
                                                                              else "")
        mt.add_row(k, _f(m["min"], ".3f"), _f(m["max"], ".3f"),
                   ("< " if m["violated_when"] == "below" else "> ") + _f(m["threshold"], ".3f"),
                   f"[red]{iv}[/]" if iv else "none")
    parts.append(mt)
    dt = Table(title="drones")
    for c in ("drone", "vbat min", "vbat mean", "est. rate [Hz]", "max age [s]"):
        dt.add_column(c)
    for did, d in (s.get("drone_stats") or {}).items():
        dt.add_row(did, _f(d.get("vbat_min")), _f(d.get("vbat_mean")), _f(d.get("estimate_rate_hz"), ".1f"),
                   _f(d.get("age_max_s"), ".3f"))
    parts.append(dt)
    tm = s.get("timing") or {}
    ms = 1e3
    parts.append(Text(
        f"loop: {tm.get('ticks')} ticks, {tm.get('missed')} missed, {tm.get('late')} late, lateness p50 "
        f"{_f((tm.get('lateness_p50_s') or 0) * ms)} ms, p99 {_f((tm.get('lateness_p99_s') or 0) * ms)} ms"))
    return Group(*parts)


def _simple_frame(frame: dict):
    from rich.table import Table

    tab = Table(title=f"t = {frame['t']:.2f} s   phase {frame['phase']}")
    for c in ("drone", "x", "y", "z", "state", "link", "vbat"):
        tab.add_column(c)
    for d in frame["drones"]:
        p = d.get("pos") or [None] * 3
        tab.add_row(str(d.get("drone")), *(_f(_num(v)) for v in p[:3]), str(d.get("state")),
                    str(d.get("link")), _f(_num(d.get("vbat"))))
    m = frame.get("metrics") or {}
    tab.caption = "  ".join(f"{k} {_f(_num(m.get(k)), '.3f')}" for k in METRIC_RULES)
    return tab


def _jsonable(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    return o


def replay_command(args) -> int:
    """``cfflock replay``: args has target, json, plot, watch, speed, repair. Returns the exit code."""
    from rich.console import Console

    con = Console()
    try:
        target = Path(args.target)
        if target.is_dir():
            runs = list_runs(target)
            if getattr(args, "json", False):
                print(json.dumps(_jsonable([r.as_dict() for r in runs]), indent=1))
            else:
                con.print(render_run_table(runs))
            return 0
        if getattr(args, "repair", None):
            res = repair(target, args.repair)
            msg = f"repaired: {res['messages']} messages written to {res['out']}"
            if res["stopped_at"]:
                msg += f" (source ends in damage: {res['stopped_at']})"
            con.print(msg)
            return 0
        s = summarize(target)
        if s.get("recovered"):
            print(s["note"], file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps(_jsonable(s), indent=1))
        elif not getattr(args, "watch", False):
            con.print(render_summary(s))
        if getattr(args, "plot", None):
            from cfflock.log.plots import plot
            plot(target, args.plot)
            con.print(f"plot written to {args.plot}")
        if getattr(args, "watch", False):
            _watch(target, float(getattr(args, "speed", 1.0) or 1.0), con)
        return 0
    except ReplayError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _watch(path: Path, speed: float, con) -> None:
    from rich.live import Live

    try:
        from cfflock.dashboard import render_frame  # written elsewhere; optional here
    except Exception:
        render_frame = _simple_frame
    t0_wall = time.monotonic()
    t0 = None
    with Live(console=con, refresh_per_second=20, transient=False) as live:
        for fr in frames(path):
            if t0 is None:
                t0 = fr["t"]
            delay = (fr["t"] - t0) / max(speed, 1e-6) - (time.monotonic() - t0_wall)
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:
                continue  # behind: skip rendering this frame
            try:
                live.update(render_frame(fr))
            except Exception:
                live.update(_simple_frame(fr))


__all__ = ["ReplayError", "RunInfo", "LogData", "load", "list_runs", "summarize", "repair", "frames",
           "render_run_table", "render_summary", "replay_command"]
