"""MCAP records at the byte level, parsed strictly: the ground the damage-tolerant reader stands on.

Why not the mcap package's own record classes: a damaged file must be told apart from an intact one byte by
byte. Every parser here consumes exactly the record body it is given (a string overrunning its record, a map
with a ragged length, trailing bytes are all errors), so a flipped length byte shows up as a parse error at
that record instead of a garbage record, and the same parsers double as the test "does a valid record start
at this offset?" when the reader scans forward over damage. Nothing here allocates more than the record at
hand: lengths are checked against the bytes present before anything is read.

Layouts follow the MCAP specification (all little-endian; strings and byte arrays u32-length-prefixed, the
chunk's records u64-prefixed); ``mcap-notes.md`` in the project reference has the writer's side.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

import lz4.frame
import zstandard

MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 256 * 2**20  # a length above this is damage, never an allocation

HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = range(9, 16)
KIND = {HEADER: "header", FOOTER: "footer", SCHEMA: "schema", CHANNEL: "channel", MESSAGE: "message",
        CHUNK: "chunk", MESSAGE_INDEX: "message index", CHUNK_INDEX: "chunk index", ATTACHMENT: "attachment",
        ATTACHMENT_INDEX: "attachment index", STATISTICS: "statistics", METADATA: "metadata",
        METADATA_INDEX: "metadata index", SUMMARY_OFFSET: "summary offset", DATA_END: "data end"}
COMPRESSIONS = ("", "zstd", "lz4")

HDR = struct.Struct("<BQ")  # opcode, body length
MSG = struct.Struct("<BQHIQQ")  # a whole message record head: opcode, length, channel, sequence, log, publish
MSG_HEAD = MSG.size  # 31: the payload starts here
FOOTER_BYTES = HDR.size + 20 + len(MAGIC)  # footer record plus the closing magic


class Damaged(ValueError):
    """A record that does not parse: the bytes at hand are not what the writer wrote."""


class Cur:
    """A read cursor over ``buf[pos:end]`` that refuses to read past ``end``."""

    __slots__ = ("b", "p", "end")

    def __init__(self, buf: Any, pos: int = 0, end: int | None = None) -> None:
        self.b, self.p, self.end = buf, pos, len(buf) if end is None else end

    def _take(self, n: int) -> int:
        p = self.p
        if n < 0 or p + n > self.end:
            raise Damaged("field overruns its record")
        self.p = p + n
        return p

    def u8(self) -> int:
        return self.b[self._take(1)]

    def u16(self) -> int:
        return struct.unpack_from("<H", self.b, self._take(2))[0]

    def u32(self) -> int:
        return struct.unpack_from("<I", self.b, self._take(4))[0]

    def u64(self) -> int:
        return struct.unpack_from("<Q", self.b, self._take(8))[0]

    def raw(self, n: int) -> bytes:
        p = self._take(n)
        return bytes(self.b[p:p + n])

    def str(self) -> str:
        try:
            return self.raw(self.u32()).decode()
        except UnicodeDecodeError as e:
            raise Damaged("string is not UTF-8") from e

    def blob(self) -> bytes:
        return self.raw(self.u32())

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        end = self._take(n) + n
        sub = Cur(self.b, end - n, end)
        out = {}
        while sub.p < end:
            k = sub.str()
            out[k] = sub.str()
        return out

    def done(self) -> None:
        if self.p != self.end:
            raise Damaged(f"{self.end - self.p} bytes left over in the record")


@dataclass(frozen=True)
class ChunkHead:
    """A Chunk record's fields; ``data`` is where its (compressed) records sit in the buffer parsed."""

    start: int
    end: int
    usize: int
    crc: int
    compression: str
    data: slice


@dataclass(frozen=True)
class ChunkIndex:
    start: int
    end: int
    offset: int
    length: int  # the whole Chunk record, opcode and length included
    index_offsets: dict[int, int]  # channel id -> file offset of its MessageIndex record
    index_length: int
    compression: str
    csize: int
    usize: int


@dataclass(frozen=True)
class Statistics:
    message_count: int
    start: int
    end: int
    channel_counts: dict[int, int]


def parse_chunk(buf: Any, pos: int, end: int) -> ChunkHead:
    """The fields of the Chunk record body ``buf[pos:end]``, structure checked (the data is not touched)."""
    c = Cur(buf, pos, end)
    t0, t1, usize, crc = c.u64(), c.u64(), c.u64(), c.u32()
    comp = c.str()
    if comp not in COMPRESSIONS:
        raise Damaged(f"unknown compression {comp[:16]!r}")
    n = c.u64()
    at = c._take(n)
    c.done()
    if usize > RECORD_LIMIT:
        raise Damaged("uncompressed size out of range")
    return ChunkHead(t0, t1, usize, crc, comp, slice(at, at + n))


def decompress(buf: Any, head: ChunkHead) -> bytes:
    """The chunk's records, decompressed and CRC-checked (a CRC of 0 means the writer computed none)."""
    data = buf[head.data]
    try:
        # a frame header may claim any size (a flipped bit: 2^62 bytes): it must agree before anything is allocated
        if head.compression == "zstd":
            if zstandard.frame_content_size(data) not in (head.usize, -1):
                raise Damaged("zstd frame size disagrees with the chunk")
            raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=head.usize)
        elif head.compression == "lz4":
            if lz4.frame.get_frame_info(data).get("content_size") not in (head.usize, 0, None):
                raise Damaged("lz4 frame size disagrees with the chunk")
            raw = lz4.frame.decompress(data)
        else:
            raw = bytes(data)
    except Damaged:
        raise
    except Exception as e:  # zstd/lz4 raise their own classes on damaged frames
        raise Damaged(f"{head.compression} data damaged ({type(e).__name__})") from e
    if len(raw) != head.usize:
        raise Damaged(f"decompressed to {len(raw)} bytes, not {head.usize}")
    if head.crc and zlib.crc32(raw) != head.crc:
        raise Damaged("CRC mismatch")
    return raw


def walk_chunk(raw: bytes) -> tuple[list[tuple], list[tuple], list[tuple]]:
    """Schemas, channels and messages of decompressed chunk records. A message is (channel, sequence, log_time,
    publish_time, start, end): the payload is ``raw[start + MSG_HEAD:end]``, ``start`` the offset a MessageIndex
    names."""
    schemas: list[tuple] = []
    channels: list[tuple] = []
    msgs: list[tuple] = []
    pos, n = 0, len(raw)
    unpack_hdr, unpack_msg = HDR.unpack_from, MSG.unpack_from
    while pos < n:
        if pos + 9 > n:
            raise Damaged("record head overruns the chunk")
        op, ln = unpack_hdr(raw, pos)
        end = pos + 9 + ln
        if end > n:
            raise Damaged("record overruns the chunk")
        if op == MESSAGE:
            if ln < MSG_HEAD - 9:
                raise Damaged("message record too short")
            _, _, cid, seq, lt, pt = unpack_msg(raw, pos)
            msgs.append((cid, seq, lt, pt, pos, end))
        elif op == CHANNEL:
            channels.append(parse_channel(raw, pos + 9, end))
        elif op == SCHEMA:
            schemas.append(parse_schema(raw, pos + 9, end))
        pos = end
    return schemas, channels, msgs


def parse_schema(buf: Any, pos: int, end: int) -> tuple[int, str, str, bytes]:
    c = Cur(buf, pos, end)
    out = (c.u16(), c.str(), c.str(), c.blob())
    c.done()
    return out


def parse_channel(buf: Any, pos: int, end: int) -> tuple[int, int, str, str, dict[str, str]]:
    """(channel id, schema id, topic, message encoding, metadata)."""
    c = Cur(buf, pos, end)
    cid, sid, topic, enc = c.u16(), c.u16(), c.str(), c.str()
    meta = c.str_map()
    c.done()
    return cid, sid, topic, enc, meta


def parse_message_index(buf: Any, pos: int, end: int) -> tuple[int, bytes]:
    """(channel id, the packed (log_time, offset) pairs)."""
    c = Cur(buf, pos, end)
    cid = c.u16()
    pairs = c.blob()
    c.done()
    if len(pairs) % 16:
        raise Damaged("message index entries are not 16-byte pairs")
    return cid, pairs


def parse_chunk_index(buf: Any, pos: int, end: int) -> ChunkIndex:
    c = Cur(buf, pos, end)
    t0, t1, off, length = c.u64(), c.u64(), c.u64(), c.u64()
    n = c.u32()
    if n % 10:
        raise Damaged("message index offsets are not 10-byte pairs")
    offsets = {}
    for _ in range(n // 10):
        k = c.u16()
        offsets[k] = c.u64()
    ilen = c.u64()
    comp = c.str()
    out = ChunkIndex(t0, t1, off, length, offsets, ilen, comp, c.u64(), c.u64())
    c.done()
    return out


def parse_statistics(buf: Any, pos: int, end: int) -> Statistics:
    c = Cur(buf, pos, end)
    count = c.u64()
    c.u16(), c.u32(), c.u32(), c.u32(), c.u32()  # schema, channel, attachment, metadata, chunk counts
    t0, t1 = c.u64(), c.u64()
    n = c.u32()
    if n % 10:
        raise Damaged("channel counts are not 10-byte pairs")
    counts = {}
    for _ in range(n // 10):
        k = c.u16()
        counts[k] = c.u64()
    c.done()
    return Statistics(count, t0, t1, counts)


def parse_metadata(buf: Any, pos: int, end: int) -> tuple[str, dict[str, str]]:
    c = Cur(buf, pos, end)
    out = (c.str(), c.str_map())
    c.done()
    return out


def parse_metadata_index(buf: Any, pos: int, end: int) -> tuple[int, int, str]:
    """(file offset, record length incl. opcode and length, name)."""
    c = Cur(buf, pos, end)
    out = (c.u64(), c.u64(), c.str())
    c.done()
    return out


def parse_footer(buf: Any, pos: int, end: int) -> tuple[int, int, int]:
    """(summary start, summary offset start, summary CRC)."""
    c = Cur(buf, pos, end)
    out = (c.u64(), c.u64(), c.u32())
    c.done()
    return out


def _fields(*kinds: str):
    """A strict parser for a record made of the given fields only (Cur methods, or blob8: u64-prefixed)."""
    def parse(buf: Any, pos: int, end: int) -> tuple:
        c = Cur(buf, pos, end)
        out = []
        for k in kinds:
            out.append(c.raw(c.u64()) if k == "blob8" else getattr(c, k)())
        c.done()
        return tuple(out)
    return parse


def _message(buf: Any, pos: int, end: int) -> tuple:
    if end - pos < MSG_HEAD - 9:
        raise Damaged("message record too short")
    return struct.unpack_from("<HIQQ", buf, pos)


#: every record kind's strict body parser (a record "is valid" when its parser accepts the body)
PARSERS = {
    HEADER: _fields("str", "str"), FOOTER: parse_footer, SCHEMA: parse_schema, CHANNEL: parse_channel,
    MESSAGE: _message, CHUNK: parse_chunk, MESSAGE_INDEX: parse_message_index, CHUNK_INDEX: parse_chunk_index,
    ATTACHMENT: _fields("u64", "u64", "str", "str", "blob8", "u32"),
    ATTACHMENT_INDEX: _fields("u64", "u64", "u64", "u64", "u64", "str", "str"),
    STATISTICS: parse_statistics, METADATA: parse_metadata, METADATA_INDEX: parse_metadata_index,
    SUMMARY_OFFSET: _fields("u8", "u64", "u64"), DATA_END: _fields("u32"),
}


def record_at(buf: Any, pos: int, limit: int) -> tuple[int, int, Any]:
    """(opcode, end offset, parsed body) of the record starting at ``pos`` and ending by ``limit``; raises
    Damaged (unknown opcode, a length past ``limit``, a body its parser refuses)."""
    if pos + 9 > limit:
        raise Damaged("record head cut off")
    op, ln = HDR.unpack_from(buf, pos)
    parse = PARSERS.get(op)
    if parse is None:
        raise Damaged(f"no record kind 0x{op:02x}")
    if ln > RECORD_LIMIT or pos + 9 + ln > limit:
        raise Damaged(f"{KIND[op]} record length {ln} runs past the end")
    return op, pos + 9 + ln, parse(buf, pos + 9, pos + 9 + ln)


@dataclass
class Summary:
    """The records of a verified summary section (``start``: its offset, right after the DataEnd record)."""

    start: int
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, dict]] = field(default_factory=dict)
    chunks: list[ChunkIndex] = field(default_factory=list)
    metadata: dict[int, tuple[int, str]] = field(default_factory=dict)  # offset -> (length, name)
    stats: Statistics | None = None


def read_summary(buf: Any) -> Summary | None:
    """The summary section of a whole file in ``buf``, if the footer and the summary CRC vouch for it. None: no
    closing magic (unfinished, cut, or bytes after the end; a linear read tells which) or a writer that wrote no
    summary. Raises Damaged when footer or summary are there but wrong."""
    size = len(buf)
    if size < 8 + FOOTER_BYTES or buf[size - 8:] != MAGIC:
        return None
    fpos = size - FOOTER_BYTES
    op, _, (start, _sos, crc) = record_at(buf, fpos, size - 8)
    if op != FOOTER:
        raise Damaged("no footer before the closing magic")
    if start == 0:
        return None
    if not 8 < start <= fpos:
        raise Damaged(f"footer points at byte {start}, outside the file")
    if crc and zlib.crc32(buf[start:fpos + 25]) != crc:  # the CRC covers the footer's opcode, length and offsets
        raise Damaged("summary CRC mismatch")
    s = Summary(start)
    pos = start
    while pos < fpos:
        op, end, body = record_at(buf, pos, fpos)
        if op == SCHEMA:
            s.schemas[body[0]] = body[1:]
        elif op == CHANNEL:
            s.channels[body[0]] = body[1:]
        elif op == CHUNK_INDEX:
            s.chunks.append(body)
        elif op == METADATA_INDEX:
            s.metadata[body[0]] = (body[1], body[2])
        elif op == STATISTICS:
            s.stats = body
        elif op not in (SUMMARY_OFFSET, ATTACHMENT_INDEX):
            raise Damaged(f"a {KIND[op]} record inside the summary")
        pos = end
    return s


__all__ = ["MAGIC", "RECORD_LIMIT", "KIND", "HDR", "MSG_HEAD", "FOOTER_BYTES", "Damaged", "ChunkHead",
           "ChunkIndex", "Statistics", "parse_chunk", "decompress", "walk_chunk", "parse_channel", "parse_schema",
           "parse_message_index", "parse_chunk_index", "parse_statistics", "parse_metadata", "parse_metadata_index",
           "parse_footer", "record_at", "PARSERS", "Summary", "read_summary"]
