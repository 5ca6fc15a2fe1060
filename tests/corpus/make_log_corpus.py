"""Generate the damaged-log corpus (issue 13): one real recorded run, damaged systematically.

    python tests/corpus/make_log_corpus.py     # rewrites tests/corpus/logs/

Never edit the generated files by hand: tests/test_log_corpus.py regenerates them and fails if they differ.

The base log is a real Recorder run of ``cfflock.lab.synthetic.synthetic_run`` in log format 2 (3 drones, 2 s at
10 Hz, no scene; 2 kB chunks, and no timed flush, so the chunk boundaries and every byte are the same on
each run; the cfflock version written into it is pinned so a version bump does not change the corpus). It is
``base.mcap``. Every other file is that log with one kind of damage, made from the byte layout read here with
a few lines of struct (not with the reader under test): truncations at many offsets, flipped bits in the
magic, the header, the metadata, chunk 0, a middle chunk, the last chunk, a message index, the data end, the
summary section and the footer, absurd lengths, zeroed regions, a doubled chunk, spliced and appended garbage.

The corpus of format 1.0 (before the columnar ``/fleet``) is kept in part, frozen, in tests/data/log-v1.0-corpus.

``index.json`` says what each file must give, decided here from the damage, not from what the reader does:
``unreadable`` (exit 2, one line), ``whole`` (every message of the base log recovered, the damage reported,
exit 3) or ``partial`` (messages lost, what is missing reported, exit 3).
"""

from __future__ import annotations

import json
import random
import shutil
import struct
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "logs"
START = 1_700_000_000_000_000_000
VERSION = "0.0.0+corpus"  # written as cfflock_version into the base log
# a Chunk body: start, end, uncompressed size (u64), CRC (u32), compression (u32 length + "zstd"), records length
# (u64), then the compressed records
CHUNK_DATA = 8 + 8 + 8 + 4 + 4 + 4 + 8


def base_log() -> bytes:
    """The base log's bytes: a real recording, deterministic."""
    import cfflock.lab.synthetic as synthetic
    import cfflock.log.writer as writer

    saved = writer.__version__, synthetic.__version__
    writer.__version__ = synthetic.__version__ = VERSION
    try:
        with tempfile.TemporaryDirectory() as td:
            rec = writer.Recorder(td, "corpus", start_unix_ns=START, chunk_size=2048, flush_interval_s=1e9)
            path = synthetic.synthetic_run(rec, duration_s=2.0, n=3, rate_hz=10.0, scene_hz=0.0)["path"]
            return Path(path).read_bytes()
    finally:
        writer.__version__, synthetic.__version__ = saved


def layout(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, body length) of every top-level record, magic to footer."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, ln = struct.unpack_from("<BQ", data, pos)
        out.append((pos, op, ln))
        pos += 9 + ln
        if op == 0x02:
            break
    return out


def flip(data: bytes, i: int, bit: int = 2) -> bytes:
    b = bytearray(data)
    b[i] ^= 1 << bit
    return bytes(b)


def put(data: bytes, i: int, raw: bytes) -> bytes:
    return data[:i] + raw + data[i + len(raw):]


def cases(data: bytes) -> dict[str, tuple[bytes, str]]:
    """{file name: (bytes, expectation)}; expectation unreadable / whole / partial (see the module docstring)."""
    recs = layout(data)
    at = {op: [(o, ln) for o, o2, ln in recs if o2 == op] for op in {r[1] for r in recs}}
    header, = at[0x01]
    meta, = at[0x0C]
    chunks = at[0x06]
    c0, mid, last = chunks[0], chunks[len(chunks) // 2], chunks[-1]
    mindex = [o for o, op, _ in recs if op == 0x07 and o > mid[0]][0]
    data_end, = at[0x0F]
    summary = data_end[0] + 13
    footer, = at[0x02]
    size = len(data)
    data_end_at = last[0] + 9 + last[1]  # a cut from here on leaves every chunk whole
    rng = random.Random(13)
    out: dict[str, tuple[bytes, str]] = {"base.mcap": (data, "intact")}

    def add(name: str, b: bytes, expect: str) -> None:
        assert name not in out and b != data, name
        out[name] = (b, expect)

    # truncations: a crash (or a copy cut short) at many offsets
    for off, expect in [(0, "unreadable"), (4, "unreadable"), (8, "unreadable"), (20, "unreadable"),
                        (header[0] + 9 + header[1], "unreadable"), (meta[0] + 60, "unreadable"),
                        (c0[0], "unreadable"), (c0[0] + 400, "unreadable"), (c0[0] + 9 + c0[1], "partial"),
                        *[(int(size * f), "partial" if size * f < data_end_at else "whole")
                          for f in (0.1, 0.25, 0.4, 0.5, 0.6, 0.75, 0.85)],
                        (mid[0] + 100, "partial"), (last[0] + 9 + last[1], "whole"), (summary, "whole"),
                        (summary + 400, "whole"), (footer[0], "whole"), (size - 8, "whole"), (size - 1, "whole")]:
        add(f"cut-{off:06d}.mcap", data[:off], expect)
    # one flipped bit, record kind by record kind
    meta_value = data.index(b"start_unix_ns", meta[0]) + len(b"start_unix_ns") + 4
    flips: list[tuple[str, int, int, str]] = [  # (name, byte, bit, expectation)
        ("magic-0", 0, 0, "whole"),
        ("magic-5", 5, 3, "whole"),
        ("header-opcode", 8, 1, "whole"),
        ("header-length", 12, 0, "whole"),
        ("header-profile-length", 17, 4, "whole"),
        ("metadata-opcode", meta[0], 5, "whole"),
        ("metadata-length", meta[0] + 1, 3, "whole"),
        ("metadata-name-length", meta[0] + 9, 2, "whole"),
        ("metadata-name", meta[0] + 15, 0, "whole"),  # "cfflock" -> "cfglock"
        ("metadata-key", data.index(b"cfflock_log_version", meta[0]) + 2, 1, "whole"),
        ("metadata-version", data.index(b"2.0", meta[0]), 0, "whole"),  # "2.0" -> "3.0": newer than the reader
        ("metadata-start-digit", meta_value + 4, 0, "whole"),  # start time +1e14 ns
        ("metadata-start-high-digit", meta_value + 1, 1, "whole"),
        ("metadata-map-length", meta[0] + 9 + 4 + 7, 2, "whole"),
        ("chunk0-opcode", c0[0], 2, "whole"),
        ("chunk0-length", c0[0] + 2, 1, "whole"),
        ("chunk0-compression", c0[0] + 9 + 33, 0, "whole"),  # "zstd" -> "zctd"
        ("chunk0-data", c0[0] + c0[1] // 2, 4, "partial"),
        ("chunk0-crc", c0[0] + 9 + 24, 6, "partial"),
        ("chunk0-start-time", c0[0] + 9 + 4, 3, "whole"),
        ("mid-chunk-data", mid[0] + mid[1] // 2, 4, "partial"),
        ("mid-chunk-length", mid[0] + 1, 7, "whole"),
        ("mid-chunk-records-length", mid[0] + 9 + 37, 2, "whole"),
        ("mid-chunk-end-time", mid[0] + 9 + 8 + 3, 0, "whole"),
        ("mid-chunk-zstd-frame-size", mid[0] + 9 + CHUNK_DATA + 4, 7, "partial"),  # claims 7e18 bytes
        ("last-chunk-data", last[0] + last[1] - 20, 5, "partial"),  # the chunk holding /summary
        ("message-index-channel", mindex + 9, 3, "whole"),
        ("message-index-entry", mindex + 9 + 6 + 3, 4, "whole"),
        ("data-end-crc", data_end[0] + 9, 0, "whole"),
        ("summary-schema", summary + 40, 1, "whole"),
        ("summary-middle", (summary + footer[0]) // 2, 6, "whole"),
        ("summary-last-byte", footer[0] - 1, 0, "whole"),
        ("footer-summary-start", footer[0] + 9 + 1, 0, "whole"),
        ("footer-crc", footer[0] + 9 + 16, 3, "whole"),
        ("closing-magic", size - 3, 2, "whole"),
    ]
    for name, i, bit, expect in flips:
        add(f"flip-{name}.mcap", flip(data, i, bit), expect)
    # absurd lengths
    for name, i, n, expect in [("header", 9, 2**63, "whole"), ("metadata", meta[0] + 1, 2**40, "whole"),
                               ("chunk0", c0[0] + 1, 2**63, "whole"), ("mid-chunk", mid[0] + 1, 2**62, "whole"),
                               ("mid-chunk-records", mid[0] + 9 + 36, 2**63 - 1, "whole"),
                               ("message-index", mindex + 1, 2**63, "whole"), ("footer", footer[0] + 1, 2**64 - 1,
                                                                               "whole")]:
        add(f"length-{name}.mcap", put(data, i, struct.pack("<Q", n)), expect)
    # zeroed regions
    for name, i, n, expect in [("header-and-metadata", 8, 200, "whole"), ("chunk0", c0[0] + 300, 256, "partial"),
                               ("mid-chunks", mid[0] - 100, 1500, "partial"), ("summary", summary + 100, 400, "whole"),
                               ("tail", size - 100, 100, "whole"), ("message-indexes", mindex, 64, "whole")]:
        add(f"zero-{name}.mcap", put(data, i, bytes(n)), expect)
    # doubled chunks, garbage
    for name, (o, ln) in (("chunk0", c0), ("mid-chunk", mid)):
        add(f"double-{name}.mcap", data[:o + 9 + ln] + data[o:o + 9 + ln] + data[o + 9 + ln:], "whole")
    add("garbage-appended.mcap", data + rng.randbytes(300), "whole")
    add("garbage-second-copy-appended.mcap", data + data[:5000], "whole")
    add("garbage-spliced-between-chunks.mcap", data[:mid[0]] + rng.randbytes(64) + data[mid[0]:], "whole")
    add("garbage-spliced-into-chunk.mcap", data[:mid[0] + 200] + rng.randbytes(64) + data[mid[0] + 200:], "partial")
    for k in range(3):  # a few bits anywhere in the data section: messages are lost if one hits a chunk's data
        b = bytearray(data)
        hits = [rng.randrange(c0[0], data_end[0]) for _ in range(8)]
        for i in hits:
            b[i] ^= 1 << rng.randrange(8)
        lost = any(o + 9 + CHUNK_DATA <= i < o + 9 + ln for i in hits for o, ln in chunks)
        add(f"random-flips-{k}.mcap", bytes(b), "partial" if lost else "whole")
    return out


def write(out: Path = OUT) -> dict[str, str]:
    """Write the corpus and its index.json; returns {file: expectation}."""
    corpus = cases(base_log())
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    index = {}
    for name, (raw, expect) in corpus.items():
        (out / name).write_bytes(raw)
        index[name] = expect
    (out / "index.json").write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    # committed on purpose: the root .gitignore ignores *.mcap
    (out / ".gitignore").write_text("# the damaged-log corpus is committed on purpose (the root .gitignore ignores "
                                    "*.mcap)\n!*.mcap\n")
    return index


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
    idx = write(target)
    total = sum(p.stat().st_size for p in target.iterdir())
    print(f"wrote {len(idx)} logs ({total / 1e6:.2f} MB) under {target}")
