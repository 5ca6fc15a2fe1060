"""Dashboard frames from a log, one per logged tick: what ``cfflock replay FILE --watch`` plays back.

A frame is the dashboard's input, ``{t, phase, mission, drones, metrics, thresholds, events}``, rebuilt from
``/fleet`` (format 2; ``/drone/state`` of 1.x), ``/metrics``, ``/phase`` and ``/safety/event`` in log-time
order. Damage mid-file ends the playback there instead of raising: a crashed run is worth watching up to the
crash.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

from cfflock.errors import LogError
from cfflock.log.fleet import drone_rows
from cfflock.log.reader import LogData, guard, load, stream
from cfflock.log.schema import REPORT_THRESHOLDS
from cfflock.vocab import Phase

FRAME_TOPICS = ("/mission", "/phase", "/fleet", "/drone/state", "/metrics", "/safety/event")


@guard
def frames(path: str | Path) -> Iterator[dict]:
    """Dashboard frames, one per logged tick: {t, phase, mission, drones, metrics, thresholds, events}."""
    data = load(path, ("/mission",))
    return _frames(Path(path), data)


def _frames(path: Path, head: LogData) -> Iterator[dict]:
    mission = (head.payloads("/mission") or [{}])[0]
    thr = {**REPORT_THRESHOLDS, **(mission.get("thresholds") or {})}
    start = head.start_ns or 0
    order = [str(d.get("id")) for d in mission.get("drones") or [] if isinstance(d, dict)]
    drones: dict[str, dict] = {}
    metrics: dict = {}
    events: list[dict] = []
    phase = Phase.PREFLIGHT.value
    cur = None
    dirty = False

    def frame(lt: int) -> dict:
        ids = order + sorted(k for k in drones if k not in order)
        return {"t": (lt - start) / 1e9, "phase": phase, "mission": mission,
                "drones": [drones[k] for k in ids if k in drones], "metrics": dict(metrics),
                "thresholds": thr, "events": list(events[-20:])}

    try:
        for topic, lt, p in stream(path, FRAME_TOPICS):
            if cur is not None and lt != cur and dirty:
                yield frame(cur)
                dirty = False
            cur = lt
            if topic == "/fleet":
                for row in drone_rows(p, order):
                    drones[row["drone"]] = row
                dirty = True
            elif topic == "/drone/state":
                drones[str(p.get("drone"))] = p
                dirty = True
            elif topic == "/metrics":
                metrics = p
                dirty = True
            elif topic == "/phase":
                phase = str(p.get("phase"))
            elif topic == "/safety/event":
                events.append(p)
    except Exception:  # damaged content mid-stream (LogError included): end playback there
        pass
    if cur is not None and dirty:
        yield frame(cur)


def follow(path: str | Path, poll_s: float = 0.5, idle_s: float = 10.0) -> Iterator[list[dict]]:
    """`frames` of a log still being written (a `.mcap.part`), like `tail -f`, in batches: what exists now,
    then the ticks the recorder wrote since the last look. Ends when the flight does (the recorder renames the
    file to `.mcap`: its last frames are read from there) or when the file has not grown for `idle_s` (the
    recorder stopped)."""
    path = Path(path)
    final = path.with_name(path.name.removesuffix(".part")) if path.name.endswith(".part") else None
    last_t, size, grown = float("-inf"), -1, time.monotonic()
    while True:
        now_path = path if path.exists() else final if final is not None and final.exists() else None
        if now_path is None:
            return
        st = now_path.stat().st_size
        if st != size or now_path != path:
            size, grown = st, time.monotonic()
            try:
                batch = [fr for fr in frames(now_path) if fr["t"] > last_t]
            except LogError:  # the header only, so far (the recorder writes once preflight is go)
                batch = []
            if batch:
                last_t = batch[-1]["t"]
                yield batch
        if now_path != path or final is None or time.monotonic() - grown > idle_s:
            return  # finished (renamed), a finished file from the start, or the recorder went quiet
        time.sleep(poll_s)


__all__ = ["FRAME_TOPICS", "follow", "frames"]
