"""Read cfflock MCAP logs: decoded messages of chosen topics from a finished, unfinished or damaged file.

Why it is built this way:
* Finished files are read through their summary and chunk indexes, topic-filtered, and chunks are walked
  record by record without building mcap record objects: a 10-minute log is summarised without decoding
  every per-drone message.
* Unfinished (``*.mcap.part``, no footer) or damaged files fall back to a linear scan up to the last
  complete record: "unfinished log, recovered up to t = ... s".
* Every public function raises only :class:`cfflock.errors.LogError` (one line, for the CLI to print and
  exit 2) or returns a partial result: :func:`guard` converts anything the mcap library or a damaged
  payload throws at the boundary. The modules above (summary, repair, playback, plots) use it too.
"""

from __future__ import annotations

import functools
import json
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import lz4.frame
import zstandard
from mcap.reader import SeekingReader

from cfflock.errors import LogError
from cfflock.log.schema import LOG_VERSION, SUPPORTED_MAJOR

MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 256 * 2**20  # garbage lengths -> error instead of a huge allocation

F = TypeVar("F", bound=Callable[..., Any])


def guard(fn: F) -> F:
    """Let ``fn`` raise only LogError, one line naming its first argument (the log's path)."""
    @functools.wraps(fn)
    def wrapper(*a, **kw):
        try:
            return fn(*a, **kw)
        except LogError:
            raise
        except MemoryError as e:
            raise LogError(f"{_p(a)}: log too damaged to read (out of memory)") from e
        except Exception as e:
            raise LogError(f"{_p(a)}: cannot read log: {type(e).__name__}: {e}".splitlines()[0]) from e
    return wrapper  # type: ignore[return-value]


def _p(a: tuple) -> str:
    return str(a[0]) if a else "log"


# --------------------------------------------------------------------------------------------
# a whole log at once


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


def check_magic(path: Path) -> None:
    """Refuse what is not an MCAP file at all, before any reader gets to allocate for it."""
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if not path.is_file():
        raise LogError(f"{path}: not a file")
    with open(path, "rb") as f:
        head = f.read(8)
    if head != MAGIC:
        raise LogError(f"{path}: not an MCAP file" + (" (empty)" if not head else ""))


def decode(data: bytes) -> dict | None:
    """One message's JSON object, or None when damaged (the caller counts it as corrupt)."""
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
                    d = decode(buf[pos + 31:end])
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
    if len(data) != rlen or usize > RECORD_LIMIT:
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
        r = SeekingReader(f, validate_crcs=True, record_size_limit=RECORD_LIMIT)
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
            if op != _OP_CHUNK or ln > RECORD_LIMIT:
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
            if ln > RECORD_LIMIT:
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
            raise LogError(f"{path}: unknown log version {v!r}") from e
        if major > SUPPORTED_MAJOR:
            raise LogError(f"{path}: log version {v} is newer than this cfflock reads "
                           f"({LOG_VERSION}); upgrade cfflock")
    if not versions and not msgs.get("/mission") and not any(msgs.values()):
        raise LogError(f"{path}: no cfflock data in this MCAP file")


@guard
def load(path: str | Path, topics: tuple[str, ...] | list[str] | None = None) -> LogData:
    """Read ``topics`` (all if None; ``/mission`` and ``/summary`` always) from a finished or unfinished log."""
    path = Path(path)
    check_magic(path)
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
# in time order, for playback


def stream(path: Path, topics: tuple[str, ...]) -> Iterator[tuple[str, int, dict]]:
    """Messages in log-time order for a finished file; file order (≈ time order) after a crash."""
    yielded = 0
    try:
        with open(path, "rb") as f:
            r = SeekingReader(f, validate_crcs=True, record_size_limit=RECORD_LIMIT)
            if r.get_summary() is None:
                raise ValueError("no summary")
            for _s, ch, m in r.iter_messages(topics=list(topics), log_time_order=True):
                d = decode(m.data)
                if d is not None:
                    yielded += 1
                    yield ch.topic, m.log_time, d
        return
    except Exception:
        if yielded:
            return  # partial: stop where the damage is
    data = load(path, topics)
    merged = sorted(((tp, lt, p) for tp, lst in data.messages.items() for lt, p in lst), key=lambda x: x[1])
    yield from merged

# --------------------------------------------------------------------------------------------
# until the merge: cfflock/cli.py and two tests of other owners import these names from here


ReplayError = LogError
_MOVED = {"replay_command": "command", "summarize": "summary", "list_runs": "summary", "RunInfo": "summary",
          "repair": "repair", "frames": "playback", "render_run_table": "render", "render_summary": "render"}


def __getattr__(name: str) -> Any:
    """The names that moved out of this module, imported on first use (an import at the top would be a cycle:
    those modules import this one). Remove with ``_MOVED`` once no caller imports them from here."""
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(f"cfflock.log.{_MOVED[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["MAGIC", "RECORD_LIMIT", "LogData", "guard", "check_magic", "decode", "load", "stream", "LogError"]
