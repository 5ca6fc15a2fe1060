"""Read cfflock MCAP logs: decoded messages of chosen topics from a finished, unfinished or damaged file, and an
account of anything that was skipped, repaired or doubted.

Why it is built this way:
* The file is walked by :class:`cfflock.log.salvage.Walk`: through the CRC-checked index when it can be trusted,
  else record by record, scanning over damage to the next valid record. A bad chunk costs that chunk, never the
  chunks after it; what is missing is reported as time spans and per-topic message counts.
* Chunks are walked record by record without building mcap record objects, and only wanted messages are
  JSON-decoded: a 10-minute log is summarised without decoding every per-drone message.
* Values outside any CRC are cross-checked before they are believed: the ``cfflock`` Metadata record (start
  time, log version, mission) against the ``/mission`` message and the messages' own times (each message's
  ``t`` is its log time minus the start). A disagreement is a *doubt*: the messages' value is used and the
  report says so. A silently shifted report is what this prevents.
* Every public function raises only :class:`cfflock.errors.LogError` (one line, for the CLI to print and exit 2)
  or returns a partial result: :func:`guard` converts anything a damaged payload throws at the boundary.
"""

from __future__ import annotations

import functools
import heapq
import json
import statistics
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from cfflock.errors import LogError
from cfflock.log.records import MAGIC, MSG_HEAD, RECORD_LIMIT
from cfflock.log.salvage import Walk
from cfflock.log.schema import ALL_SCHEMAS, LOG_VERSION, SUPPORTED_MAJOR, TOPIC_SCHEMAS

F = TypeVar("F", bound=Callable[..., Any])
REPAIR_METADATA = "cfflock_repair"  # what a repaired copy remembers of its source's damage
START_TOLERANCE_NS = 1_000_000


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


@dataclass
class Damage:
    """What was wrong with a log and what its report lacks; absent (None) for an intact log."""

    problems: list[str] = field(default_factory=list)  # the file: damaged records, skipped bytes, no footer
    doubts: list[str] = field(default_factory=list)  # values not believed, and what was used instead
    missing_ns: list[list[int | None]] = field(default_factory=list)  # log-time spans without data
    missing_messages: dict[str, int] = field(default_factory=dict)  # topic -> messages known to be lost
    skipped_bytes: int = 0
    unfinished: bool = False  # no footer: the recorder never finished (a .part), or the file was cut

    @property
    def only_unfinished(self) -> bool:
        """A plain unfinished log: cut off at the end, nothing else wrong."""
        return self.unfinished and len(self.problems) == 1 and not self.doubts and not self.missing_messages


@dataclass
class LogData:
    """Decoded messages of the requested topics plus how the file was read."""

    path: Path
    messages: dict[str, list[tuple[int, dict]]]
    metadata: dict[str, dict[str, str]]
    finished: bool  # footer read and summary usable
    recovered: bool  # unfinished or damaged: possibly partial, see ``damage``
    note: str  # human-readable reading note ("" when all fine)
    corrupt: int  # messages whose JSON could not be decoded (skipped)
    start_ns: int | None
    last_ns: int | None
    damage: Damage | None = None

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
        if len(head) == 8 and sum(a != b for a, b in zip(head, MAGIC, strict=True)) == 1:
            return  # one damaged byte in the magic: the rest may well be readable (the damage is reported)
        raise LogError(f"{path}: not an MCAP file" + (" (empty)" if not head else ""))


def decode(data: bytes) -> dict | None:
    """One message's JSON object, or None when damaged (the caller counts it as corrupt)."""
    try:
        d = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    return d if isinstance(d, dict) else None


# --------------------------------------------------------------------------------------------
# trusting what no CRC protects


WITNESSES = ("/phase", "/metrics", "/loop/timing", "/fleet", "/drone/state", "/truth")  # topics whose payload ``t`` is
# their log time minus the start: the start time's check, decoded (the first 20 each) whatever was asked for


def _derived_start(witness: dict[str, list[tuple[int, Any]]]) -> tuple[int, int] | None:
    """The start time the messages imply and how far it can be off: the median of log time minus ``t`` over
    the first few of each witness topic, exact when they all agree (simulated time), else give or take 1 ms
    (the loop writes a wall-clock ``t`` rounded to 0.1 ms, so single values scatter by up to 50 µs)."""
    votes = [lt - round(t * 1e9) for lst in witness.values() for lt, t in lst
             if isinstance(t, (int, float)) and not isinstance(t, bool) and abs(t) < 1e7]
    if not votes:
        return None
    return statistics.median_low(votes), 0 if min(votes) == max(votes) else START_TOLERANCE_NS


def _start_ns(meta: dict, msgs: dict, witness: dict, doubts: list[str]) -> int | None:
    """The metadata's start time unless the messages disagree beyond their rounding: a shift below 1 ms in a
    wall-clock log changes no figure of the report and cannot be told from rounding."""
    derived = _derived_start(witness)
    raw = (meta.get("cfflock") or {}).get("start_unix_ns")
    try:
        start = int(raw) if raw is not None else None
    except ValueError:
        start = None
        doubts.append(f"metadata start_unix_ns {raw[:30]!r} is not a number; start time taken from the messages")
    if start is not None and derived is not None and abs(start - derived[0]) > derived[1]:
        doubts.append(f"metadata start_unix_ns {start} disagrees with the messages' times ({derived[0]}); "
                      "start time taken from the messages")
        start = None
    if start is None and derived is not None:
        start = derived[0]
    if start is None:
        for lst in msgs.values():
            if lst:
                return min(lt for lt, _ in lst)
    return start


def _check_metadata(path: Path, walk: Walk, msgs: dict, doubts: list[str]) -> None:
    """Cross-check the ``cfflock`` Metadata record with ``/mission``; refuse a newer log version."""
    meta = walk.metadata.get("cfflock")
    mission = (msgs.get("/mission") or [(0, {})])[0][1]
    ours = (walk.library or "").startswith("cfflock")
    if meta is None and (ours or mission):
        doubts.append("no readable cfflock metadata record; run read from its channels and /mission")
    meta = meta or {}
    expected = {"cfflock_log_version", "cfflock_version", "mission", "start_unix_ns"}
    if meta and set(meta) != expected and ours:
        doubts.append(f"metadata keys {sorted(set(meta) ^ expected)} unexpected or missing")
    for key, mkey in (("mission", "name"), ("cfflock_version", "cfflock_version"),
                      ("cfflock_log_version", "cfflock_log_version")):
        if key in meta and mission.get(mkey) is not None and meta[key] != mission[mkey]:
            doubts.append(f"metadata {key} {meta[key][:40]!r} disagrees with /mission ({mission[mkey]!r}); "
                          "using /mission's")
            if key == "cfflock_log_version":
                meta = {k: v for k, v in meta.items() if k != key}
    versions = [v for v in (meta.get("cfflock_log_version"), mission.get("cfflock_log_version")) if v is not None]
    for v in versions:
        try:
            major = int(str(v).split(".")[0])
        except ValueError:
            if mission.get("cfflock_log_version") == v or not walk.problems:
                raise LogError(f"{path}: unknown log version {v!r}") from None
            doubts.append(f"log version {v[:20]!r} unreadable (damaged metadata); read as {LOG_VERSION}")
            continue
        if major > SUPPORTED_MAJOR:
            raise LogError(f"{path}: log version {v} is newer than this cfflock reads ({LOG_VERSION}); "
                           "upgrade cfflock")


def _resolve_unknown(walk: Walk, pending: dict, tset: set | None, msgs: dict, doubts: list[str]) -> int:
    """Messages whose Channel record was lost: a channel known only from the (unverified) summary section, or a
    topic recognised by its fields (the cfflock schemas; a topic that already has a channel is out). Returns the
    number that stay unknown (counted as corrupt)."""
    taken = {ch[1] for cid, ch in walk.channels.items() if cid not in pending}
    left = 0
    for cid, items in sorted(pending.items()):
        ch = walk.channels.get(cid)
        topic = ch[1] if ch is not None else None
        first = next((d for d in (decode(b) for _, b in items[:3]) if d is not None), None)
        if topic is None and first is not None:
            keys = set(first)
            fits = [t for t, s in TOPIC_SCHEMAS.items() if t not in taken and keys in (
                set(ALL_SCHEMAS[s].get("properties", ())), set(ALL_SCHEMAS[s].get("required", ())))]
            if len(fits) == 1:
                topic = fits[0]
                doubts.append(f"channel {cid}'s definition is lost; its {len(items)} messages read as {topic} "
                              "by their fields")
        if topic is None:
            left += len(items)
            continue
        taken.add(topic)
        if tset is None or topic in tset:
            for lt, b in items:
                d = decode(b)
                if d is None:
                    left += 1
                else:
                    msgs.setdefault(topic, []).append((lt, d))
    if walk.fallback_channels:
        doubts.append(f"channels {sorted(walk.fallback_channels)} defined only in the damaged index; "
                      "topics taken from there")
    return left


def _damage(walk: Walk, meta: dict, doubts: list[str], corrupt: int) -> Damage | None:
    lost = {(walk.channels[c][1] if c in walk.channels else f"channel {c}"): n for c, n in walk.lost.items()}
    skipped = [f"{corrupt} messages skipped: not a JSON object, or of no known channel"] if corrupt else []
    d = Damage(walk.problems + skipped, doubts, [list(g) for g in walk.gaps], lost, walk.skipped_bytes,
               walk.unfinished)
    prior = meta.get(REPAIR_METADATA)
    if prior:  # a repaired copy: its source's damage is this file's too
        try:
            d.problems = [f"repaired copy of a damaged log: {p}" for p in json.loads(prior["problems"])] + d.problems
            d.missing_ns = json.loads(prior["missing_ns"]) + d.missing_ns
            for k, n in json.loads(prior["missing_messages"]).items():
                d.missing_messages[k] = d.missing_messages.get(k, 0) + int(n)
            d.unfinished = d.unfinished or json.loads(prior.get("unfinished", "false")) is True  # its recording
        except (KeyError, ValueError, TypeError, AttributeError):
            d.doubts.append(f"the {REPAIR_METADATA} metadata record is unreadable")
    if not (d.problems or d.doubts or d.missing_ns or d.missing_messages or d.unfinished):
        return None
    return d


@guard
def load(path: str | Path, topics: tuple[str, ...] | list[str] | None = None) -> LogData:
    """Read ``topics`` (all if None; ``/mission`` and ``/summary`` always) from a finished or unfinished log."""
    path = Path(path)
    check_magic(path)
    tset = set(topics) | {"/mission", "/summary"} if topics is not None else None
    walk = Walk(path)
    chans = walk.channels
    msgs: dict[str, list] = {}
    pending: dict[int, list] = {}
    witness: dict[str, list] = {t: [] for t in WITNESSES}
    corrupt = 0
    for raw, run in walk.runs():
        for cid, _seq, lt, _pt, s, e in run:
            ch = chans.get(cid)
            if ch is None or cid in walk.fallback_channels:
                pending.setdefault(cid, []).append((lt, raw[s + MSG_HEAD:e]))
                continue
            topic = ch[1]
            w = witness.get(topic)
            if w is not None and len(w) < 20:
                w.append((lt, (decode(raw[s + MSG_HEAD:e]) or {}).get("t")))
            if tset is None or topic in tset:
                d = decode(raw[s + MSG_HEAD:e])
                if d is None:
                    corrupt += 1
                else:
                    msgs.setdefault(topic, []).append((lt, d))
    doubts: list[str] = []
    if pending:
        corrupt += _resolve_unknown(walk, pending, tset, msgs, doubts)
    for lst in msgs.values():
        lst.sort(key=lambda x: x[0])
    meta = walk.metadata
    if not any(c[0] for c in walk.counts.values()) and (walk.problems or "cfflock" not in meta):
        if walk.problems:  # not one message: a .part killed before its first flush, or damage everywhere
            raise LogError(f"{path}: nothing readable in this log ({walk.problems[0]})")
        raise LogError(f"{path}: no cfflock data in this MCAP file")
    if not any(msgs.values()) and "cfflock" not in meta:
        raise LogError(f"{path}: no cfflock data in this MCAP file")
    _check_metadata(path, walk, msgs, doubts)
    for topic, lst in witness.items():  # messages whose channel had to be recovered
        if not lst:
            lst.extend((lt, p.get("t")) for lt, p in msgs.get(topic, [])[:20])
    start = _start_ns(meta, msgs, witness, doubts)
    damage = _damage(walk, meta, doubts, corrupt)
    finished = walk.indexed
    recovered = not finished or bool(walk.problems or doubts or corrupt)  # (a repaired copy: finished, intact)
    data = LogData(path, msgs, meta, finished, recovered, "", corrupt, start, walk.last, damage)
    if damage is not None:
        if damage.only_unfinished:
            data.note = "unfinished log"
        else:
            first = (damage.problems or damage.doubts)[0]
            more = len(damage.problems) + len(damage.doubts) - 1
            data.note = f"damaged log: {first}" + (f" (+{more} more)" if more > 0 else "")
    elif path.name.endswith(".part"):
        data.note = "finished and complete, but under its .part name (the recorder could not rename it)"
    if recovered:
        up_to = data.t(walk.last) if walk.last is not None and start is not None else 0.0
        data.note = f"{data.note}, recovered up to t = {up_to:.2f} s"
    return data


# --------------------------------------------------------------------------------------------
# in time order, for playback


def stream(path: Path, topics: tuple[str, ...]) -> Iterator[tuple[str, int, dict]]:
    """Messages of ``topics`` in log-time order, chunk by chunk (a heap holds what the next chunk may still
    precede; the writer's chunks start in time order), over damage like :func:`load`."""
    check_magic(Path(path))
    walk = Walk(path)
    want = set(topics)
    heap: list[tuple[int, int, str, dict]] = []
    n = 0
    for raw, run in walk.runs():
        if not run:
            continue
        lo = min(m[2] for m in run)
        while heap and heap[0][0] < lo:
            lt, _, topic, d = heapq.heappop(heap)
            yield topic, lt, d
        for cid, _seq, lt, _pt, s, e in run:
            ch = walk.channels.get(cid)
            if ch is not None and ch[1] in want:
                d = decode(raw[s + MSG_HEAD:e])
                if d is not None:
                    heapq.heappush(heap, (lt, n, ch[1], d))
                    n += 1
    while heap:
        lt, _, topic, d = heapq.heappop(heap)
        yield topic, lt, d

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


__all__ = ["MAGIC", "RECORD_LIMIT", "REPAIR_METADATA", "Damage", "LogData", "guard", "check_magic", "decode",
           "load", "stream", "LogError"]
