"""``cfflock replay FILE --repair OUT``: an indexed, finished copy of everything readable in a log.

An unfinished ``.part`` has no index, so Foxglove opens it slowly or partly; the copy streams the records
in file order through mcap's own StreamReader up to the first damaged one and re-writes them with a fresh
summary and indexes. Schema and channel ids are remapped, message bytes and times are kept as they were.
"""

from __future__ import annotations

from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from cfflock.errors import LogError
from cfflock.log.reader import RECORD_LIMIT, check_magic, guard


@guard
def repair(path: str | Path, out: str | Path) -> dict:
    """Write an indexed, finished copy of everything readable in ``path`` to ``out``."""
    src, dst = Path(path), Path(out)
    check_magic(src)
    if dst.resolve() == src.resolve():
        raise LogError(f"{dst}: repair output must differ from the input")
    n = 0
    err = ""
    schema_map: dict[int, int] = {0: 0}
    chan_map: dict[int, int] = {}
    last = None
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library="cfflock-repair")
        try:
            for rec in StreamReader(f, validate_crcs=True, record_size_limit=RECORD_LIMIT).records:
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




__all__ = ["repair"]
