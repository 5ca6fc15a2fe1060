"""mcap's Writer, quicker where a flight's recorder spends its time: adding a message and closing a chunk.

Both use the Writer's private state of mcap 1.x (`_Writer__...`); without it (another mcap) they are the Writer's
own methods. What is written is the Writer's format; tests/test_recorder.py holds the files byte for byte to
mcap's Writer (with the same zstd level).
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

import zstandard
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode 0x05, record length, channel, sequence, log and publish time

#: zstd level of the chunks. mcap's Writer uses zstandard's default, 3; on a flight's JSON level 1 is faster
#: and no larger (a 100-drone swarm log: 0.23 s against 0.43 s for 73 MB, ratio 6.2 against 5.9;
#: docs/logging.md), and the compression is most of the writer thread's time.
ZSTD_LEVEL = 1


class QuickWriter(Writer):
    """mcap.writer.Writer with a one-`struct.pack` ``add_message`` (a Message is ~5 µs of Python in the Writer)
    and chunks compressed at ZSTD_LEVEL with one compressor per writer (a compressor is not thread-safe, and each
    recorder writes from its own thread)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0):
        cb = getattr(self, "_Writer__chunk_builder", None)
        st = getattr(self, "_Writer__statistics", None)
        if cb is None or st is None or not hasattr(cb, "record_writer"):
            return super().add_message(channel_id, log_time, data, publish_time, sequence)
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        buf = cb.record_writer._buffer
        idx = cb.message_indices.get(channel_id)
        if idx is None:
            idx = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        pos = buf.tell()
        idx.records.append((log_time, pos))
        cb.num_messages += 1
        buf.write(_MESSAGE.pack(0x05, 22 + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if pos + 31 + len(data) > self._Writer__chunk_size:
            self._Writer__maybe_finalize_chunk()

    def _Writer__finalize_chunk(self) -> None:
        """The Writer's ``__finalize_chunk`` (its calls land here) with the chunk compressed by ``_zstd``."""
        cb = getattr(self, "_Writer__chunk_builder", None)
        if cb is None or getattr(self, "_Writer__compression", None) != CompressionType.ZSTD:
            return Writer._Writer__finalize_chunk(self)  # type: ignore[attr-defined]
        if cb.num_messages == 0:
            return None
        self._Writer__statistics.chunk_count += 1
        chunk_data = cb.end()
        compressed = self._zstd.compress(chunk_data)
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=cb.message_start_time,
                      message_end_time=cb.message_end_time,
                      uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,
                      uncompressed_size=len(chunk_data))
        flush, stream, rb = self._Writer__flush, self._Writer__stream, self._Writer__record_builder
        flush()
        chunk_start_offset = stream.tell()
        chunk.write(rb)
        index = ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                           chunk_start_offset=chunk_start_offset, chunk_length=rb.count, message_index_offsets={},
                           message_index_length=0, compression=chunk.compression, compressed_size=len(compressed),
                           uncompressed_size=chunk.uncompressed_size)
        flush()
        message_index_start_offset = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for cid, idx in cb.message_indices.items():
                index.message_index_offsets[cid] = message_index_start_offset + rb.count
                idx.write(rb)
        index.message_index_length = rb.count
        flush()
        self._Writer__chunk_indices.append(index)
        cb.reset()
        return None
