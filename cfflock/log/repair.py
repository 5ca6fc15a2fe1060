"""``cfflock replay FILE --repair OUT``: an indexed, finished copy of everything readable in a log.

An unfinished ``.part`` has no index, so Foxglove opens it slowly or partly; a damaged log may stop other
readers at the first bad record. The copy walks the source like the reader does (:class:`~cfflock.log.salvage.
Walk`: over damaged records, skipping only what fails its CRC) and re-writes every readable schema, channel,
message and metadata record with a fresh summary and indexes. Ids are remapped; message bytes, times and
sequence numbers are kept as they were.

A copy of a damaged log must not replay as an intact one: it carries a ``cfflock_repair`` Metadata record with
the source's problems, missing spans and lost messages, and the reader reports them for the copy too.
Nothing readable at all is a LogError, and no output file is left behind.
"""

from __future__ import annotations

import json
from pathlib import Path

from mcap.writer import CompressionType, Writer

from cfflock.errors import LogError
from cfflock.log.reader import REPAIR_METADATA, check_magic, guard, load
from cfflock.log.records import MSG_HEAD
from cfflock.log.salvage import Walk
from cfflock.log.schema import LOG_VERSION


@guard
def repair(path: str | Path, out: str | Path) -> dict:
    """Write an indexed, finished copy of everything readable in ``path`` to ``out``; returns what was copied
    and what the source lacked (``problems``, ``doubts``, ``missing_s``, ``missing_messages``)."""
    src, dst = Path(path), Path(out)
    check_magic(src)
    if dst.exists() and dst.resolve() == src.resolve():
        raise LogError(f"{dst}: repair output must differ from the input")
    data = load(src, ())  # the reader's verdict on the source: its damage account and trusted start time
    walk = Walk(src)
    n = 0
    last = None
    schema_map: dict[int, int] = {0: 0}
    chan_map: dict[int, int] = {}
    pending: list[tuple] = []
    tmp = dst.with_name(dst.name + ".repairing")
    try:
        with open(tmp, "wb") as g:
            w = Writer(g, compression=CompressionType.ZSTD)
            w.start(profile="", library="cfflock-repair")

            def channel(cid: int) -> int | None:
                if cid in chan_map:
                    return chan_map[cid]
                ch = walk.channels.get(cid)
                if ch is None:
                    return None
                sid, topic, enc, meta = ch
                if sid not in schema_map:
                    if sid not in walk.schemas:
                        return None
                    schema_map[sid] = w.register_schema(*walk.schemas[sid])
                chan_map[cid] = w.register_channel(topic, enc, schema_map[sid], dict(meta))
                return chan_map[cid]

            for raw, run in walk.runs():
                for cid, seq, lt, pt, s, e in run:
                    new = channel(cid)
                    if new is None:
                        pending.append((cid, seq, lt, pt, raw[s + MSG_HEAD:e]))
                        continue
                    w.add_message(new, lt, raw[s + MSG_HEAD:e], pt, seq)
                    n += 1
                    last = lt if last is None else max(last, lt)
            for cid, seq, lt, pt, payload in pending:  # channels defined after their messages (summary section)
                new = channel(cid)
                if new is not None:
                    w.add_message(new, lt, payload, pt, seq)
                    n += 1
                    last = lt if last is None else max(last, lt)
            for name, meta in _metadata(walk, data).items():
                w.add_metadata(name, meta)
            report = _account(data)
            if report["problems"] or report["doubts"]:
                w.add_metadata(REPAIR_METADATA, {
                    "source": src.name, "problems": json.dumps(report["problems"] + report["doubts"]),
                    "missing_ns": json.dumps(report["missing_ns"]),
                    "missing_messages": json.dumps(report["missing_messages"]),
                    "unfinished": json.dumps(bool(data.damage and data.damage.unfinished))})
            w.finish()
        if n == 0:
            why = (data.damage.problems[0] if data.damage and data.damage.problems else "no messages")
            raise LogError(f"{src}: nothing recoverable, no copy written ({why})")
        tmp.replace(dst)
    finally:
        tmp.unlink(missing_ok=True)
    return {"messages": n, "stopped_at": None, "last_log_time_ns": last, "out": str(dst),
            "damaged": bool(report["problems"] or report["doubts"]), **report}


def _metadata(walk: Walk, data) -> dict[str, dict[str, str]]:
    """The source's metadata records; the ``cfflock`` one rebuilt from ``/mission`` and the trusted start time
    when the reader doubted it (so the copy states the values the report used)."""
    out = {k: dict(v) for k, v in walk.metadata.items() if k != REPAIR_METADATA}
    mission = (data.payloads("/mission") or [{}])[0]
    if data.damage is not None and data.damage.doubts and (mission or data.start_ns is not None):
        out["cfflock"] = {"cfflock_log_version": str(mission.get("cfflock_log_version") or LOG_VERSION),
                          "cfflock_version": str(mission.get("cfflock_version") or ""),
                          "mission": str(mission.get("name") or ""), "start_unix_ns": str(data.start_ns or 0)}
    return out


def _account(data) -> dict:
    """The source's damage as the repaired copy records it (the copy has no damage of its own); a repaired
    copy's earlier account is part of it already."""
    d = data.damage
    if d is None:
        return {"problems": [], "doubts": [], "missing_ns": [], "missing_messages": {}}
    return {"problems": [p.removeprefix("repaired copy of a damaged log: ") for p in d.problems],
            "doubts": list(d.doubts), "missing_ns": [list(g) for g in d.missing_ns],
            "missing_messages": dict(d.missing_messages)}


__all__ = ["repair"]
