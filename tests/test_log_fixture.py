"""Old logs still replay: a log written by the format-1.0 code (tests/data/README.md) read by today's reader
must give the numbers the 1.0 reader gave. A failure here means a format or reader change broke old logs."""

from __future__ import annotations

import json
import math
import shutil
from datetime import datetime

import pytest
from conftest import ROOT, run_cli

from cfflock.log.playback import frames
from cfflock.log.summary import list_runs, summarize

DATA = ROOT / "tests" / "data"
LOG = DATA / "log-v1.0.mcap"
EXPECTED = json.loads((DATA / "log-v1.0.expected.json").read_text())
CUT = 150_000  # bytes kept for the unfinished-log case (the expected file was made with the same cut)


def _plain(o):
    """What replay --json prints, as Python data: non-finite floats become null, tuples lists."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    return o


def _strip(s: dict) -> dict:
    """What the 1.0 reader returned too: ``damage`` (what a damaged or unfinished log lacks) came later and is
    checked on its own."""
    return {k: v for k, v in s.items() if k not in ("path", "start_time", "damage")}


def test_summary_of_a_v1_log_is_unchanged():
    assert LOG.stat().st_size == 229_742  # the file tests/data/README.md describes
    s = summarize(LOG)
    assert _strip(_plain(s)) == EXPECTED["summarize"]
    assert "damage" not in s  # an intact log's report has no damage block at all
    assert s["start_time"] == datetime.fromtimestamp(s["start_unix_ns"] / 1e9).isoformat(timespec="seconds")
    # a few numbers spelled out, so a reader of this test sees what the log holds
    assert s["mission"] == "mini3" and s["drones"] == ["cf01", "cf02", "cf03"] and s["finished"]
    assert s["outcome"] == "aborted" and s["reason"] == "emergency stop: cf02" and s["log_complete"]
    assert s["duration_s"] == 15.6 and s["timing"]["ticks"] == 313
    assert [p["phase"] for p in s["phases"]] == ["takeoff", "flock", "land"]
    assert [(e["t"], e["kind"]) for e in s["events"]] == [(6.0, "link"), (7.15, "link_back")]
    assert s["metrics"]["dist_min"]["samples"] == 160 and s["metrics"]["dist_min"]["violations"] == []
    assert s["metrics"]["clear_obj"]["min"] == pytest.approx(0.6578441059294211, abs=0)
    cf02 = s["drone_stats"]["cf02"]
    assert (cf02["states"], cf02["estimates"], cf02["age_max_s"]) == (313, 289, 1.0788)


def test_unfinished_v1_log_recovers_the_same_numbers(tmp_path):
    part = tmp_path / "cut.mcap.part"
    part.write_bytes(LOG.read_bytes()[:CUT])
    s = summarize(part)
    assert _strip(_plain(s)) == EXPECTED["summarize_first_150000_bytes"]
    assert s["recovered"] and s["note"] == "unfinished log, recovered up to t = 10.97 s"
    d = s["damage"]  # the cut is inside the message indexes after chunk 1: its 7590 bytes are all that is lost
    assert d["unfinished"] and d["skipped_bytes"] == 150_000 - 142_410 and d["missing_messages"] == {}
    assert d["missing_s"] == [[10.972964, None]] and d["doubts"] == []
    assert d["problems"] == ["no footer: the log ends at byte 150000, the last 7590 bytes a cut-off or damaged "
                             "record (message index record length 10086 runs past the end)"]
    assert s["drone_stats"]["cf01"]["states"] == 220  # recomputed from the messages (no /summary)


def test_run_table_and_frames_of_a_v1_log(tmp_path):
    shutil.copy(LOG, tmp_path / LOG.name)
    runs = [_strip(r.as_dict()) for r in list_runs(tmp_path)]
    assert all("damage" not in r for r in runs)
    assert _plain(runs) == EXPECTED["list_runs"]
    fr = list(frames(LOG))
    assert len(fr) == EXPECTED["frames"] == 313
    assert _plain(fr[100]) == EXPECTED["frame_100"]


def test_replay_json_of_a_v1_log_through_the_cli():
    p = run_cli("replay", str(LOG), "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["path"] == str(LOG) and _strip(out) == EXPECTED["summarize"] and "damage" not in out
