"""One pass over a log file that may be finished, unfinished or damaged: every readable chunk, and an account
of what was wrong and what is missing. ``reader`` (decoded messages) and ``repair`` (an indexed copy) both
walk files through :class:`Walk`, so they agree on what is readable.

How a file is read, and why:
* **Indexed**, when the footer and the summary section pass the summary CRC: the chunk indexes say where every
  chunk is and how long it is, so a chunk whose data fails its CRC is skipped and the next one read, a chunk
  whose record head is damaged is read with the index's lengths (the data CRC still has the last word), and
  damage between records is stepped over to the next offset the index names. The missing time span of a
  skipped chunk is its index entry's; the messages lost per channel are the Statistics counts minus those read.
* **Linear**, when there is no trustworthy summary (an unfinished ``.part``, a cut or damaged file): records
  in file order. A record that does not parse strictly (``records.record_at``) starts a scan for the next
  offset where one does: damage costs the bytes it covers, not the rest of the file. A missing span is
  bounded by the neighbouring chunks' message times; whether an unreadable region held messages at all is
  decided by the per-channel sequence numbers (the writer numbers each topic's messages 0, 1, 2, ...).
* Everything else that does not fit is reported, not silently used: message indexes that disagree with their
  chunk, a metadata record that disagrees with its index, a chunk repeated byte for byte (read once), bytes
  after the end, a data-section CRC mismatch.
"""

from __future__ import annotations

import bisect
import mmap
import re
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

from cfflock.log import records as R

_CANDIDATE = re.compile(rb"[\x02-\x0f]")  # opcodes a scan over damage may land on (not the header's 0x01)
Run = tuple[bytes, list[tuple]]  # decompressed records (or one top-level message record) and its messages


class Walk:
    """Iterate :meth:`runs` once; afterwards the attributes describe the file and its damage."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.schemas: dict[int, tuple[str, str, bytes]] = {}  # id -> (name, encoding, data)
        self.channels: dict[int, tuple[int, str, str, dict]] = {}  # id -> (schema id, topic, encoding, metadata)
        self.fallback_channels: set[int] = set()  # known only from an unverified summary section
        self.metadata: dict[str, dict[str, str]] = {}
        self.library: str | None = None  # the writer named in the header
        self.indexed = False  # read through a verified summary section
        self.stats: R.Statistics | None = None  # verified Statistics record
        self.last: int | None = None  # the latest log time read
        self.counts: dict[int, list[int]] = {}  # channel id -> [messages read, highest sequence]
        # the damage
        self.problems: list[str] = []
        self.gaps: list[list[int | None]] = []  # [from, to] log-time ns with data missing; None = not known
        self.lost: dict[int, int] = {}  # channel id -> messages known to be missing
        self.skipped_bytes = 0
        self.unfinished = False  # ends without footer: a .part, or cut off
        self._seen_chunks: dict[tuple, int] = {}
        # linear: ["ok", {cid: [first seq, last seq]}, lo, hi], ["lost", was a chunk, {cid: orphaned index
        # entries}], ["end"] (cut off), in file order
        self._entries: list[list] = []
        self._expect: dict[int, bytes] | None = None  # the message indexes the last chunk read should have
        self._expect_at = 0

    # ------------------------------------------------------------------------------------------ driving
    def runs(self) -> Iterator[Run]:
        """Every readable chunk's records and messages, in file order."""
        with open(self.path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            if mm[:8] != R.MAGIC:
                self.problem("file magic damaged")
            try:
                summary = R.read_summary(mm)
            except R.Damaged as e:
                self.problem(f"index (summary section) unusable: {e}; read by linear scan")
                summary = None
            yield from (self._indexed(mm, summary) if summary is not None else self._linear(mm))
        self._account_lost()

    def problem(self, text: str) -> None:
        self.problems.append(text)

    def _skip(self, a: int, b: int, why: str) -> None:
        self.skipped_bytes += b - a
        self.problem(f"bytes {a}-{b} unreadable ({why}); skipped")

    def _take(self, schemas: list, channels: list, msgs: list[tuple], fallback: bool = False) -> dict:
        """Record the definitions and messages of one readable run; returns {cid: (first seq, last seq)}."""
        for sid, name, enc, data in schemas:
            self.schemas.setdefault(sid, (name, enc, data))
        for cid, sid, topic, enc, meta in channels:
            if cid not in self.channels:
                self.channels[cid] = (sid, topic, enc, meta)
                if fallback:
                    self.fallback_channels.add(cid)
            elif not fallback and cid in self.fallback_channels:
                self.channels[cid] = (sid, topic, enc, meta)
                self.fallback_channels.discard(cid)
        seqs: dict[int, list[int]] = {}
        counts = self.counts
        for cid, seq, lt, _pt, _s, _e in msgs:
            c = counts.get(cid)
            if c is None:
                c = counts[cid] = [0, -1]
            c[0] += 1
            if seq > c[1]:
                c[1] = seq
            s = seqs.get(cid)
            if s is None:
                seqs[cid] = [seq, seq]
            else:
                s[1] = seq
            if self.last is None or lt > self.last:
                self.last = lt
        return seqs

    # ------------------------------------------------------------------------------------------ indexed
    def _indexed(self, mm: mmap.mmap, s: R.Summary) -> Iterator[Run]:
        self.indexed = True
        self.stats = s.stats
        self.schemas.update(s.schemas)
        self.channels.update(s.channels)
        data_end = s.start - 13  # the DataEnd record right before the summary
        chunks = {ci.offset: (k, ci) for k, ci in enumerate(sorted(s.chunks, key=lambda c: c.offset))}
        anchors = sorted(set(chunks) | set(s.metadata) | {data_end}
                         | {o for ci in s.chunks for o in ci.index_offsets.values()})
        pos = 8
        meta_seen: set[int] = set()
        while pos < s.start:
            nxt = anchors[bisect.bisect_right(anchors, pos)] if pos < anchors[-1] else s.start
            if pos in chunks:
                k, ci = chunks.pop(pos)
                run = self._indexed_chunk(mm, k, ci, s.start)
                if run is not None:
                    yield run
                pos = max(nxt, ci.offset + ci.length)  # (an index without CRC could name a length of 0)
                continue
            try:
                op, end, body = R.record_at(mm, pos, nxt)
                self._data_record(mm, pos, op, body, s, data_end, meta_seen)
            except R.Damaged as e:
                self._skip(pos, nxt, str(e))
                pos = nxt
                continue
            pos = end
        for k, ci in chunks.values():  # named inside another chunk's bytes: an index not to be believed
            self._lose(f"chunk {k} at byte {ci.offset} overlaps another chunk; not read", ci.start, ci.end)
        for off, (_ln, name) in s.metadata.items():
            if off not in meta_seen:
                self.problem(f"metadata record {name!r} at byte {off} unreadable")

    def _data_record(self, mm, pos: int, op: int, body, s: R.Summary, data_end: int, meta_seen: set) -> None:
        """A record of the data section outside any indexed chunk: check it against the index."""
        if pos == 8 and op != R.HEADER:
            raise R.Damaged("no header record")
        if op == R.HEADER:
            self.library = body[1]
        elif op == R.METADATA:
            ln, name = s.metadata.get(pos, (None, None))
            size = R.HDR.unpack_from(mm, pos)[1] + 9
            if (ln, name) != (size, body[0]):
                raise R.Damaged(f"metadata record {body[0][:40]!r} disagrees with its index")
            meta_seen.add(pos)
            self.metadata[body[0]] = body[1]
        elif op == R.DATA_END:
            if pos != data_end:
                raise R.Damaged("data end record out of place")
            if body[0] and zlib.crc32(mm[:pos]) != body[0]:
                self.problem("data section CRC mismatch")
        elif op == R.CHUNK:
            raise R.Damaged("a chunk the index does not name")
        elif op not in (R.MESSAGE_INDEX, R.ATTACHMENT):
            raise R.Damaged(f"a {R.KIND[op]} record in the data section")

    def _indexed_chunk(self, mm: mmap.mmap, k: int, ci: R.ChunkIndex, limit: int) -> Run | None:
        off, end = ci.offset, ci.offset + ci.length
        where = f"chunk {k} (bytes {off}-{end})"
        if end > limit or ci.length < 9 + 40 + ci.csize or ci.usize > R.RECORD_LIMIT:
            self._lose(f"{where}: its index entry points outside the data", ci.start, ci.end)
            return None
        fixed = []
        op, ln = R.HDR.unpack_from(mm, off)
        if op != R.CHUNK or 9 + ln != ci.length:
            fixed.append("record head")
        try:
            head = R.parse_chunk(mm, off + 9, end)
        except R.Damaged:
            head = None
        want = (ci.start, ci.end, ci.usize, ci.compression, ci.csize)
        if head is None or (head.start, head.end, head.usize, head.compression,
                            head.data.stop - head.data.start) != want:
            crc = struct.unpack_from("<I", mm, off + 9 + 24)[0]
            head = R.ChunkHead(ci.start, ci.end, ci.usize, crc, ci.compression, slice(end - ci.csize, end))
            fixed.append("chunk fields")
        try:
            if fixed and not head.crc:
                raise R.Damaged("no CRC left to check the data")
            raw = R.decompress(mm, head)
            schemas, channels, msgs = R.walk_chunk(raw)
        except R.Damaged as e:
            self._lose(f"{where}: {e}; skipped", ci.start, ci.end)
            return None
        if fixed:
            self.problem(f"{where}: {' and '.join(fixed)} damaged; read with the index's lengths (data CRC ok)")
        self._check_message_index(mm, where, ci, msgs, limit)
        self._take(schemas, channels, msgs)
        return raw, msgs

    def _check_message_index(self, mm, where: str, ci: R.ChunkIndex, msgs: list[tuple], limit: int) -> None:
        """The MessageIndex records after a chunk must list exactly its messages (nothing reads them here, but
        Foxglove does)."""
        want: dict[int, list[int]] = {}
        for cid, _seq, lt, _pt, start, _e in msgs:
            want.setdefault(cid, []).extend((lt, start))
        bad = set(want) ^ set(ci.index_offsets)
        for cid, moff in ci.index_offsets.items():
            try:
                op, _, (c2, pairs) = R.record_at(mm, moff, limit)
                if op != R.MESSAGE_INDEX or c2 != cid:
                    raise R.Damaged("not this channel's index")
                if pairs != struct.pack(f"<{len(want.get(cid, ()))}Q", *want.get(cid, ())):
                    bad.add(cid)
            except R.Damaged:
                bad.add(cid)
        if bad:
            self.problem(f"{where}: message index of channel {sorted(bad)} damaged (not needed to read the log)")

    def _lose(self, text: str, t0: int | None, t1: int | None) -> None:
        self.problem(text)
        self.gaps.append([t0, t1])

    # ------------------------------------------------------------------------------------------ linear
    def _linear(self, mm: mmap.mmap) -> Iterator[Run]:
        size = len(mm)
        pos = 8
        in_summary = toplevel_msgs = footer = False
        while pos < size:
            try:
                op, end, body = R.record_at(mm, pos, size)
                if pos == 8 and op != R.HEADER:
                    raise R.Damaged("no header record")
            except R.Damaged as e:
                q = self._resync(mm, pos + 1, size, toplevel_msgs)
                if q is None:
                    self._tail(pos, size, in_summary, e)
                    break
                self._skip(pos, q, str(e))
                if not in_summary:
                    self._entries.append(["lost", False, {}])
                pos = q
                continue
            if op == R.CHUNK:
                run = self._linear_chunk(mm, pos, end, body)
                if run is not None:
                    yield run
            elif op == R.MESSAGE_INDEX and not in_summary:
                self._linear_message_index(pos, body)
            elif op == R.MESSAGE:
                toplevel_msgs = True
                raw = bytes(mm[pos:end])
                msgs = [(body[0], body[1], body[2], body[3], 0, len(raw))]
                self._entries.append(["ok", self._take([], [], msgs), body[2], body[2]])
                yield raw, msgs
            elif op in (R.SCHEMA, R.CHANNEL):
                self._take([body] if op == R.SCHEMA else [], [body] if op == R.CHANNEL else [], [], in_summary)
            elif op == R.METADATA:
                self.metadata[body[0]] = body[1]
            elif op == R.HEADER:
                self.library = body[1]
            elif op == R.DATA_END:
                self._check_expected()
                in_summary = True
            elif op == R.FOOTER:
                footer = True
                if mm[end:] != R.MAGIC:
                    extra = size - end
                    self.problem(f"closing magic after the footer at byte {end} " + (
                        "missing" if extra == 0 else "cut short" if extra < 8 else "damaged" if extra == 8 else
                        f"followed by {extra - 8} more bytes" if mm[end:end + 8] == R.MAGIC else
                        f"missing: {extra} other bytes instead"))
                break
            pos = end
        else:
            self._tail(size, size, in_summary, None)
        self.unfinished = not footer and not in_summary

    def _linear_chunk(self, mm: mmap.mmap, pos: int, end: int, head: R.ChunkHead) -> Run | None:
        key = (head.start, head.end, head.usize, head.crc, end - pos)
        prev = self._seen_chunks.get(key)
        if prev is not None and mm[prev:prev + end - pos] == mm[pos:end]:
            self.problem(f"chunk at bytes {pos}-{end} repeats the chunk at byte {prev}; read once")
            return None
        self._check_expected()
        try:
            raw = R.decompress(mm, head)
            schemas, channels, msgs = R.walk_chunk(raw)
        except R.Damaged as e:
            self.problem(f"chunk at bytes {pos}-{end}: {e}; skipped")
            self._entries.append(["lost", True, {}])
            return None
        self._seen_chunks[key] = pos
        seqs = self._take(schemas, channels, msgs)
        lts = [m[2] for m in msgs]
        self._entries.append(["ok", seqs, min(lts, default=None), max(lts, default=None)])
        want: dict[int, list[int]] = {}
        for cid, _seq, lt, _pt, start, _e in msgs:
            want.setdefault(cid, []).extend((lt, start))
        self._expect = {cid: struct.pack(f"<{len(v)}Q", *v) for cid, v in want.items()}
        self._expect_at = pos
        return raw, msgs

    def _linear_message_index(self, pos: int, body: tuple[int, bytes]) -> None:
        """After a readable chunk a MessageIndex must match it; after a lost one it is what is left of it: its
        entries count the messages lost (the index is not CRC-protected, so it only counts, never dates)."""
        cid, pairs = body
        last = self._entries[-1] if self._entries else None
        if last is not None and last[0] == "lost":
            last[2][cid] = last[2].get(cid, 0) + len(pairs) // 16
        elif self._expect is not None:
            if self._expect.pop(cid, None) != pairs:
                self.problem(f"message index at byte {pos} (channel {cid}) does not match the chunk at byte "
                             f"{self._expect_at} (not needed to read the log)")

    def _check_expected(self) -> None:
        if self._expect:
            self.problem(f"message index of channel {sorted(self._expect)} after the chunk at byte "
                         f"{self._expect_at} missing (not needed to read the log)")
        self._expect = None

    def _resync(self, mm: mmap.mmap, start: int, size: int, messages: bool) -> int | None:
        """The next offset from ``start`` where a whole record parses strictly (None: none before the end).
        A top-level Message only counts in a file that had such (an unchunked writer): its body has no
        structure to check."""
        for m in _CANDIDATE.finditer(mm, start):
            q = m.start()
            try:
                op, _, _ = R.record_at(mm, q, size)
            except R.Damaged:
                continue
            if op != R.MESSAGE or messages:
                return q
        return None

    def _tail(self, pos: int, size: int, in_summary: bool, e: Exception | None) -> None:
        """Nothing readable from ``pos`` to the end: the cut-off end of an unfinished log (or damage there)."""
        self.skipped_bytes += size - pos
        if in_summary:
            self.problem(f"no footer: the index after byte {pos} is cut off or damaged"
                         + (f" ({e})" if e else "") + "; the data section was read to its end")
        else:
            self.problem(f"no footer: the log ends at byte {size}" + (
                f", the last {size - pos} bytes a cut-off or damaged record ({e})" if size > pos else ""))
            self._entries.append(["end"])

    # ------------------------------------------------------------------------------------------ the account
    def _account_lost(self) -> None:
        """What is missing: messages per channel, and log-time spans (linear: between readable neighbours)."""
        if self.indexed:
            if self.stats is not None:
                for cid, n in self.stats.channel_counts.items():
                    if n > self.counts.get(cid, [0])[0]:
                        self.lost[cid] = n - self.counts.get(cid, [0])[0]
            return
        orphans: dict[int, int] = {}
        for e in self._entries:
            if e[0] == "lost":
                for cid, n in e[2].items():
                    orphans[cid] = orphans.get(cid, 0) + n
        for cid in set(self.counts) | set(orphans):
            n, top = self.counts.get(cid, [0, -1])
            k = max(top + 1 - n, orphans.get(cid, 0))
            if k > 0:
                self.lost[cid] = k
        last_seq: dict[int, int] = {}
        hi: int | None = None
        pending: list[list] = []
        for e in [*self._entries, ["ok", None, None, None]]:
            if e[0] != "ok":
                pending.append(e)
                continue
            _, seqs, lo, top = e
            if pending:
                held = any(p[0] == "lost" and (p[1] or p[2]) for p in pending)  # a chunk, or its index
                if seqs is None:  # the lost region runs to the end of the file
                    if held or any(p[0] == "end" for p in pending):
                        self.gaps.append([hi, None])
                elif held or any(f > last_seq.get(cid, -1) + 1 for cid, (f, _) in seqs.items()):
                    self.gaps.append([hi, lo])
                pending = []
            if seqs:
                for cid, (_, last) in seqs.items():
                    last_seq[cid] = max(last, last_seq.get(cid, -1))
                if top is not None and (hi is None or top > hi):
                    hi = top


__all__ = ["Walk", "Run"]
