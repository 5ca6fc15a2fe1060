"""Flight recorder: every run to one MCAP file, written off the control loop's hot path.

Why it looks like this:
* ``log()`` only appends to a bounded deque (no lock, no I/O, no JSON), so a slow or full disk can
  never stall the loop; when the deque is full the message is dropped and counted per topic.
* One writer thread owns the (not thread-safe) ``mcap`` Writer, wakes every WAKE_S (50 ms) to write what was
  queued (encoding what is not encoded yet: the RecorderSink hands over its per-tick payloads as bytes), and
  calls ``writer.flush()`` + ``os.fsync()`` every ``flush_interval_s`` (0.25 s) so a SIGKILL loses at most about
  that much (the Python writer otherwise keeps up to 1 MiB in memory and the header in an 8 KiB buffer).
* Log time = the wall-clock time of the event: ``start_unix_ns`` + mission time. A flight's recorder is
  created before preflight with ``defer_start=True`` and started by ``start()`` when the run starts (after
  preflight); what is logged before that is stamped with the wall clock at ``log()``. In simulation the
  mission time is simulated, so log time = start + simulated time.
* The file is ``*.mcap.part`` until ``finish()`` succeeded, then renamed to ``*.mcap``: an unfinished
  log is obvious from its name, and ``cfflock.log.reader`` recovers it by a linear scan. A rename that fails
  (the directory made read-only mid-flight, the name taken) loses nothing: the log is finished and complete
  under its ``.part`` name, so it is not an error and not "records dropped"; ``kept_as_part`` says where and
  why, and a warning on the ``cfflock.log`` logger says it at once.
* What is written (topics, schemas, the version, JSON with ``null`` for non-finite floats, the per-drone
  figures of ``/summary``) is defined in ``cfflock.log.schema``, which the reader shares.

Memory: the deque is bounded (``queue_max`` messages); the mcap Writer keeps one ChunkIndex and the
message indexes of the open chunk, i.e. ~100-150 bytes per closed chunk (one per flush, so about
2 MB per hour at 4 flushes/s) — slow, bounded by run length, and noted here on purpose.
"""

from __future__ import annotations

import collections
import errno
import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType

from cfflock import __version__
from cfflock.log.fleet import FleetStats, fleet_ids
from cfflock.log.mcapwriter import QuickWriter
from cfflock.log.schema import (
    ALL_SCHEMAS,
    LOG_VERSION,
    TOPIC_SCHEMAS,
    DroneStats,
    complete_payload,
    encode_json,
    log_time,
)

_log = logging.getLogger("cfflock.log")


def _safe_name(mission: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", mission).strip("-.") or "run"
    return s[:64]


#: the writer thread drains the queue in bursts this far apart: each wake-up takes the GIL from the loop, and
#: in a simulation (messages all the time) waking whenever there is work cost a third of the recording
#: (benchmarks/recorder.py). A flush is at most this late: the SIGKILL loss stays under 0.25 + 0.05 s.
WAKE_S = 0.05
_FLEET_TOPICS = frozenset(("/mission", "/fleet", "/estimates"))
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


def _publish(part: Path, final: Path) -> Path:
    """Rename `part` to `final`, or to the next free name, never over an existing file: another recorder that
    claimed the same .part name after this one's was renamed away would otherwise overwrite a finished log.
    A hard link fails if the name exists (atomic on the local file systems a ground station writes to)."""
    stem = final.name[: -len(".mcap")]
    for k in range(1, 10_000):
        name = final if k == 1 else final.with_name(f"{stem}_{k}.mcap")
        try:
            os.link(part, name)
        except FileExistsError:
            continue
        except OSError:  # no hard links here (some network or FAT file systems): the best without them
            if name.exists():
                continue
            os.replace(part, name)
            return name
        os.unlink(part)
        return name
    raise FileExistsError(f"no free log name for {final.name} in {final.parent}")


class Recorder:
    """MCAP flight recorder; see module docstring. Not reusable after ``close()``."""

    def __init__(self, directory: str | Path, mission_name: str, start_unix_ns: int | None = None,
                 flush_interval_s: float = 0.25, queue_max: int = 20_000,
                 opener: Callable[[Path], IO[bytes]] | None = None, chunk_size: int = 1024 * 1024,
                 close_timeout_s: float = 30.0, defer_start: bool = False) -> None:
        """``opener(path) -> binary stream`` is injectable (tests simulate slow/full disks). ``start_unix_ns``
        (default: now) is mission time 0; ``defer_start`` leaves it to :meth:`start`."""
        self.created_unix_ns = time.time_ns()
        self.start_unix_ns: int | None = None
        self.mission_name = mission_name
        self.flush_interval_s = float(flush_interval_s)
        self.queue_max = int(queue_max)
        self.close_timeout_s = float(close_timeout_s)
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        stamp_ns = start_unix_ns if start_unix_ns is not None else self.created_unix_ns
        stamp = datetime.fromtimestamp(stamp_ns / 1e9).strftime("%Y%m%d-%H%M%S")
        self._final, self._part = _claim_path(directory, f"{stamp}_{_safe_name(mission_name)}")
        self.path: Path = self._part
        self._q: collections.deque = collections.deque()
        self._dropped_loop: dict[str, int] = {}
        self._dropped_writer: dict[str, int] = {}
        self.errors: list[str] = []
        self.disk_full = False  # an ENOSPC: said as "disk full", not "records dropped"
        self.kept_as_part: str | None = None  # finished and complete, but the rename to .mcap failed: why
        self.messages_written = 0
        self._closing = False
        self._closed = False
        self._summary: dict = {}
        self._broken = False
        self._meta_written = False
        self._stats: dict[str, DroneStats] = {}  # drone id -> figures for /summary (1.x per-drone topics)
        self._fleet_stats: FleetStats | None = None  # the same from /fleet and /estimates, set up by /mission
        self._stream = opener(self._part) if opener else open(self._part, "wb")  # noqa: SIM115
        self._writer = QuickWriter(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"cfflock/{__version__}")
        if not defer_start:
            self.start(start_unix_ns)
            self._write_metadata()
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._sync()
        self._thread = threading.Thread(target=self._run, name="cfflock-recorder", daemon=True)
        self._thread.start()

    def start(self, start_unix_ns: int | None = None) -> None:
        """Mission time 0 is now (or ``start_unix_ns``): call it when the run starts, after preflight. Once."""
        if self.start_unix_ns is None:
            self.start_unix_ns = int(time.time_ns() if start_unix_ns is None else start_unix_ns)

    # ---- hot path ---------------------------------------------------------------------------
    def log(self, topic: str, t: float, payload: dict | None, data: bytes | None = None) -> None:
        """Enqueue one message at mission time ``t``; never blocks. Do not mutate ``payload`` afterwards.
        ``data``: the payload already encoded (the RecorderSink encodes its per-tick payloads at once, so they die
        young and cost the garbage collector nothing), written as it is; the payload then only feeds the
        per-drone figures. Before :meth:`start` the message is stamped with the wall clock now."""
        if self._closing or len(self._q) >= self.queue_max:
            self._dropped_loop[topic] = self._dropped_loop.get(topic, 0) + 1
            return
        if topic in _FLEET_TOPICS:
            self._fleet(topic, payload)
        self._q.append((topic, t, payload if data is None else None, data,
                        None if self.start_unix_ns is not None else time.time_ns()))

    def _fleet(self, topic: str, payload: dict) -> None:
        """The /summary figures of /fleet and /estimates, kept here (only columns are kept: list appends)."""
        if topic == "/mission":
            self._fleet_stats = FleetStats([str(d.get("id")) for d in payload.get("drones") or []
                                            if isinstance(d, dict)])
            return
        if self._fleet_stats is None:  # no /mission first (a test, a tool): the message's own names
            self._fleet_stats = FleetStats(fleet_ids(payload))
        self._fleet_stats.add(topic, payload)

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
    def problem(self) -> str | None:
        """Why the log is incomplete, in the words a user acts on (None: it is complete)."""
        if self.disk_full:
            return "disk full: the log stops where the disk filled up"
        if self.errors:
            return f"writing failed ({self.errors[0]})"
        if any(self.dropped.values()):
            return f"records dropped ({sum(self.dropped.values())}: the disk did not keep up)"
        return None

    @property
    def queued(self) -> int:
        return len(self._q)

    # ---- close ------------------------------------------------------------------------------
    def close(self, summary: dict | None = None) -> Path:
        """Drain, write /summary, finish (index + footer), fsync, rename .part -> .mcap."""
        if self._closed:
            return self.path
        self._summary = dict(summary or {})
        self.start(self.created_unix_ns)  # a run that never started (a no-go preflight): from the creation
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
        self.disk_full = self.disk_full or getattr(e, "errno", None) == errno.ENOSPC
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

    def _write_metadata(self) -> None:
        self._writer.add_metadata("cfflock", {
            "cfflock_log_version": LOG_VERSION, "cfflock_version": __version__,
            "mission": self.mission_name, "start_unix_ns": str(self.start_unix_ns)})
        self._meta_written = True

    def _write(self, topic: str, t: float, payload: dict | None, data: bytes | None = None,
               abs_ns: int | None = None) -> None:
        lt = abs_ns if abs_ns is not None else log_time(self.start_unix_ns, t)
        if data is None:
            payload = complete_payload(topic, lt, payload)
            data = encode_json(payload)
        if payload is not None:
            DroneStats.add(self._stats, topic, payload)  # the per-drone topics of a 1.x writer (tests)
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._writer.add_message(self._channel(topic), lt, data, lt, seq)
        self.messages_written += 1

    def _drain(self) -> None:
        q = self._q
        while q:
            topic, t, payload, data, abs_ns = q.popleft()
            if abs_ns is None and not self._meta_written and not self._broken:
                try:
                    self._write_metadata()  # the start is known from here on
                except OSError as e:
                    self._fail("write", e)
            if self._broken:
                self._dropped_writer[topic] = self._dropped_writer.get(topic, 0) + 1
                continue
            try:
                self._write(topic, t, payload, data, abs_ns)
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
            time.sleep(min(WAKE_S, self.flush_interval_s / 4))  # always: bursts, few GIL hand-overs
        self._finish()

    def _finish(self) -> None:
        s = self._summary
        s.setdefault("outcome", "completed")
        s.setdefault("reason", "")
        t_end = s.get("duration_s")
        s["drone_stats"] = {did: st.as_summary() for did, st in self._stats.items()}
        if self._fleet_stats is not None:
            s["drone_stats"].update(self._fleet_stats.as_summary())
        finished = False
        if not self._broken:
            try:
                if not self._meta_written:
                    self._write_metadata()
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
                self.path = self._final = _publish(self._part, self._final)
            except OSError as e:  # every record is in the file: report the name, not a loss
                self.kept_as_part = (f"the log is finished and complete but kept as {self._part}: renaming it to "
                                     f"{self._final.name} failed ({type(e).__name__}: {e.strerror or e})")
                _log.warning("cfflock: %s", self.kept_as_part)


__all__ = ["Recorder"]
