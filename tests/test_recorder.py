"""Recorder: real MCAP files read back with the real reader; crash, slow-disk and full-disk behaviour."""

from __future__ import annotations

import collections
import errno
import io
import json
import re
import threading
import time
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from cfflock.lab.synthetic import synthetic_run
from cfflock.log.writer import Recorder

START = 1_700_000_000_000_000_000


def _read_all(path: Path):
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        msgs = [(s, c, m) for s, c, m in r.iter_messages()]
    return summary, msgs


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    rec = Recorder(d, "synthetic flock", start_unix_ns=START)
    info = synthetic_run(rec, duration_s=4.0, n=9, rate_hz=20.0)
    return rec, info


def test_file_name_rename_and_counts(run):
    rec, info = run
    path = info["path"]
    assert path == rec.path and path.suffix == ".mcap" and path.exists()
    assert not Path(str(path) + ".part").exists() and not list(path.parent.glob("*.part"))
    assert re.fullmatch(r"\d{8}-\d{6}_synthetic-flock\.mcap", path.name)
    assert rec.complete and rec.dropped == {} and rec.errors == []
    summary, msgs = _read_all(path)
    by_topic = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    want = dict(info["counts"], **{"/summary": 1})
    assert by_topic == want
    assert by_topic["/fleet"] == 80 and by_topic["/estimates"] == 80 and by_topic["/scene"] == 40
    assert not set(by_topic) & {"/drone/state", "/estimate", "/truth", "/setpoint/raw", "/setpoint/sent"}
    assert sum(by_topic.values()) == len(msgs)


def test_log_times_and_payloads(run):
    _, info = run
    summary, msgs = _read_all(info["path"])
    metrics = [(m.log_time, json.loads(m.data)) for _, c, m in msgs if c.topic == "/metrics"]
    assert len(metrics) == 80
    for lt, p in metrics:
        assert lt == START + round(p["t"] * 1e9)
    assert metrics[0][1]["clear_obj"] is None  # inf -> null
    assert summary.statistics.message_start_time == START
    for _, _, m in msgs:  # never NaN / Infinity tokens
        assert b"NaN" not in m.data and b"Infinity" not in m.data
    mission = [json.loads(m.data) for _, c, m in msgs if c.topic == "/mission"][0]
    assert mission["cfflock_log_version"] == "2.0" and len(mission["drones"]) == 9
    fleet = [json.loads(m.data) for _, c, m in msgs if c.topic == "/fleet"]
    assert len(fleet[0]["est"]["z"]) == 9 and fleet[0]["sent"]["x"][0] is None  # one column per field, null = NaN
    summ = [json.loads(m.data) for _, c, m in msgs if c.topic == "/summary"][0]
    assert summ["outcome"] == "completed" and summ["complete"] is True and summ["dropped"] == {}
    assert summ["drone_stats"]["cf1"]["states"] == 80 and summ["drone_stats"]["cf9"]["estimates"] == 80
    assert summ["drone_stats"]["cf9"]["vbat_min"] == round(4.1 - 0.05 * 3.95 / 4.0 - 0.08, 3)  # as written: 3 decimals


def test_every_message_validates_against_its_embedded_schema(run):
    _, info = run
    summary, msgs = _read_all(info["path"])
    validators = {}
    names = set()
    for schema, channel, m in msgs:
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        doc = json.loads(schema.data)
        assert doc["type"] == "object" and doc["title"] == schema.name
        if schema.id not in validators:
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            validators[schema.id] = cls(doc)
        validators[schema.id].validate(json.loads(m.data))
        names.add((channel.topic, schema.name))
    assert ("/scene", "foxglove.SceneUpdate") in names and ("/tf", "foxglove.FrameTransforms") in names
    assert ("/log", "foxglove.Log") in names and ("/fleet", "cfflock.Fleet") in names
    assert ("/estimates", "cfflock.Estimates") in names


def test_short_log_payload_is_completed_to_foxglove_log(tmp_path):
    rec = Recorder(tmp_path, "m", start_unix_ns=START)
    rec.log("/log", 1.5, {"level": 3, "message": "cf1: land"})
    p = rec.close({"outcome": "completed"})
    _, msgs = _read_all(p)
    schema, _, m = next(x for x in msgs if x[1].topic == "/log")
    d = json.loads(m.data)
    jsonschema.validate(d, json.loads(schema.data))
    assert d["timestamp"] == {"sec": 1_700_000_001, "nsec": 500_000_000} and d["level"] == 3


def test_names_are_collision_safe(tmp_path):
    a = Recorder(tmp_path, "same", start_unix_ns=START)
    b = Recorder(tmp_path, "same", start_unix_ns=START)
    assert a.path != b.path
    pa, pb = a.close({}), b.close({})
    assert pa.exists() and pb.exists() and pa != pb
    c = Recorder(tmp_path, "same", start_unix_ns=START)
    assert c.close({}) not in (pa, pb)


def test_exception_in_context_manager_gives_finished_aborted_file(tmp_path):
    with pytest.raises(RuntimeError):
        with Recorder(tmp_path, "boom", start_unix_ns=START) as rec:
            for k in range(50):
                rec.log("/metrics", k * 0.02, {"t": k * 0.02, "dist_min": 1.0, "comp_max": 1.0,
                                               "clear_obj": 1.0, "in_window": True, "n_members": 3})
            raise RuntimeError("controller exploded")
    assert rec.path.suffix == ".mcap"
    _, msgs = _read_all(rec.path)
    summ = json.loads(next(m.data for _, c, m in msgs if c.topic == "/summary"))
    assert summ["outcome"] == "aborted" and "controller exploded" in summ["reason"]
    assert sum(c.topic == "/metrics" for _, c, _ in msgs) == 50


class StuckFile(io.BytesIO):
    """A disk that stalls: while `gate` is closed every write blocks (and says so on `stuck`)."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.gate.set()
        self.stuck = threading.Event()

    def write(self, b):
        if not self.gate.is_set():
            self.stuck.set()
            self.gate.wait()
        return super().write(b)

    def close(self):  # keep the bytes readable after Recorder.close()
        pass


class FullDisk(io.BytesIO):
    """A disk that fills up after `limit` bytes (ENOSPC)."""

    def __init__(self, limit: int):
        super().__init__()
        self.limit = limit

    def write(self, b):
        if self.tell() + len(b) > self.limit:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(b)


def _hammer(rec: Recorder, n: int) -> None:
    for k in range(n):
        rec.log("/drone/state", k * 0.001, {"t": k * 0.001, "drone": "cf1", "index": 0,
                                            "pos": [0.0, 0.0, 1.0], "truth": None, "setpoint": None,
                                            "speed": 0.0, "vbat": 4.0,
                                            "state": "flock", "link": "up", "age_s": 0.0, "member": True})
        assert rec.queued <= rec.queue_max  # memory stays bounded


def _wait_for(cond, what: str) -> None:
    """Wait for the writer thread to reach a state; the deadline only turns a hang into a failure."""
    deadline = time.monotonic() + 60
    while not cond():
        assert time.monotonic() < deadline, f"the writer thread never got to: {what}"
        time.sleep(0.01)


def test_stuck_disk_never_blocks_and_counts_drops(tmp_path):
    files: list[StuckFile] = []

    def opener(path):
        files.append(StuckFile())
        return files[-1]

    rec = Recorder(tmp_path, "slow", start_unix_ns=START, queue_max=500, opener=opener, flush_interval_s=0.05)
    disk = files[0]
    disk.gate.clear()  # from now on the disk hangs until the test lets it go
    release = threading.Timer(60, disk.gate.set)  # never a hang, even if log() did block
    release.start()
    rec.log("/phase", 0.0, {"t": 0.0, "phase": "preflight", "detail": ""})
    assert disk.stuck.wait(60), "the writer thread never wrote"
    _hammer(rec, 20_000)  # the writer is stuck in a write: everything past the queue must be dropped
    assert not disk.gate.is_set(), "log() waited for the stuck disk"
    assert rec.queued == 500 and rec.dropped == {"/drone/state": 20_000 - 500} and not rec.complete
    disk.gate.set()
    release.cancel()
    rec.close({"outcome": "completed"})
    with io.BytesIO(disk.getvalue()) as f:
        r = make_reader(f)
        summ = json.loads(next(m.data for _, c, m in r.iter_messages(topics="/summary")))
        n = r.get_summary().statistics.channel_message_counts
    assert summ["complete"] is False and summ["dropped"] == {"/drone/state": 19_500}
    assert sum(n.values()) == 1 + 500 + 1  # /phase, the queued states, /summary: the rest is counted


def test_full_disk_counts_errors_and_keeps_part(tmp_path):
    rec = Recorder(tmp_path, "full", start_unix_ns=START, opener=lambda p: FullDisk(20_000), chunk_size=4096,
                   flush_interval_s=0.05)
    _hammer(rec, 5000)
    _wait_for(lambda: rec.errors, "the disk-full error")
    _hammer(rec, 5000)  # after the error: log() still takes messages, and every one is counted as dropped
    path = rec.close({"outcome": "completed"})
    assert path.name.endswith(".mcap.part")  # never finished -> stays .part
    assert rec.errors and "No space left" in rec.errors[0]
    dropped = rec.dropped["/drone/state"]
    assert 5000 <= dropped and rec.messages_written + dropped == 10_000 and not rec.complete
    assert rec.disk_full and rec.problem.startswith("disk full")  # said as what it is, not "records dropped"


def _block_rename(monkeypatch) -> None:
    """Make publishing the finished .part fail (a directory the user may write into but not rename in, a
    file system that refuses): chmod does not stop root, so the rename itself is made to fail."""
    import errno

    from cfflock.log import writer

    def refuse(part: Path, final: Path) -> Path:
        raise PermissionError(errno.EACCES, "Permission denied", str(final))

    monkeypatch.setattr(writer, "_publish", refuse)


def test_a_finished_log_is_never_overwritten_by_a_recorder_of_the_same_name(tmp_path):
    """Two recorders in the same second: the first renames its .part away, the second claims the same .part
    name; when the second finishes, the first's log must still be there, and the second gets the next name."""
    rec = Recorder(tmp_path, "same", start_unix_ns=START)
    taken = rec.path.with_name(rec.path.name.removesuffix(".part"))
    taken.write_bytes(b"the other recorder's finished log")
    path = rec.close({"outcome": "completed"})
    assert taken.read_bytes() == b"the other recorder's finished log"
    assert path.name == taken.name.replace(".mcap", "_2.mcap") and path.exists() and not rec._part.exists()
    _read_all(path)  # a whole MCAP file under the next name


def test_failed_rename_keeps_a_complete_part_and_is_not_dropped_records(tmp_path, caplog, monkeypatch):
    from cfflock.log.summary import summarize

    rec = Recorder(tmp_path, "blocked", start_unix_ns=START)
    _block_rename(monkeypatch)
    for k in range(50):
        rec.log("/metrics", k * 0.02, {"t": k * 0.02, "dist_min": 1.0, "comp_max": 1.0, "clear_obj": 1.0,
                                       "in_window": True, "n_members": 3})
    with caplog.at_level("WARNING", logger="cfflock.log"):
        path = rec.close({"outcome": "completed"})
    assert path == rec.path and path.name.endswith(".mcap.part") and path.exists()
    assert rec.complete and rec.errors == [] and rec.dropped == {}  # nothing was lost, so nothing says so
    assert str(path) in rec.kept_as_part and "Permission denied" in rec.kept_as_part
    assert rec.kept_as_part in caplog.text  # where and why, at once
    summary, msgs = _read_all(path)  # a finished, indexed file under the .part name
    assert summary.statistics.message_count == len(msgs) == 51  # the 50 metrics and /summary
    s = summarize(path)
    assert s["finished"] and not s["recovered"] and s["log_complete"] and "damage" not in s
    assert "under its .part name" in s["note"]


def test_failed_rename_mid_flight_keeps_exit_and_result_truthful(tmp_path, monkeypatch):
    from cfflock.flight.session import RunOptions, run_mission
    from cfflock.mission import load_mission

    logs = tmp_path / "logs"
    blocked: list[Path] = []

    def on_frame(frame: dict) -> None:  # mid-flight: the log directory stops taking renames
        if not blocked:
            blocked.append(next(logs.glob("*.mcap.part")))
            _block_rename(monkeypatch)

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "hover9.yaml")
    res = run_mission(m, RunOptions(mode="sim", log_dir=str(logs), on_frame=on_frame))
    assert blocked and res.log_path.endswith(".mcap.part") and Path(res.log_path).exists()
    assert res.log_complete is True  # the CLI's "incomplete: records dropped" and exit 3 hang on this
    assert res.outcome == "completed"
    assert res.log_note and res.log_path in res.log_note and "renaming it to" in res.log_note  # the user is told
    assert res.to_json()["log_note"] == res.log_note


# ------------------------------------------------------------------------------------------ true timestamps
def _metadata_start(path: Path) -> int:
    with open(path, "rb") as f:
        (meta,) = [m for m in make_reader(f).iter_metadata() if m.name == "cfflock"]
    return int(meta.metadata["start_unix_ns"])


def test_deferred_start_stamps_before_with_the_wall_clock_and_after_with_start_plus_t(tmp_path):
    rec = Recorder(tmp_path, "later", defer_start=True)
    rec.log("/mission", 0.0, {"name": "later", "drones": []})
    rec.log("/log", 0.0, {"level": 2, "message": "preflight: go"})
    time.sleep(0.05)  # the preflight
    t_start = time.time_ns()
    rec.start(t_start)
    rec.start(t_start + 10**9)  # once only
    rec.log("/metrics", 0.5, {"t": 0.5, "dist_min": 1.0, "comp_max": 1.0, "clear_obj": 1.0, "in_window": True,
                              "n_members": 3})
    path = rec.close({"outcome": "completed", "duration_s": 0.5})
    _, msgs = _read_all(path)
    lt = {c.topic: m.log_time for _, c, m in msgs}
    assert _metadata_start(path) == rec.start_unix_ns == t_start
    assert rec.created_unix_ns <= lt["/mission"] <= lt["/log"] < t_start - 40_000_000  # stamped when logged
    assert lt["/metrics"] == t_start + 500_000_000 and lt["/summary"] == t_start + 500_000_000
    log = json.loads(next(m.data for _, c, m in msgs if c.topic == "/log"))
    assert log["timestamp"]["sec"] * 10**9 + log["timestamp"]["nsec"] == lt["/log"]


def test_a_run_that_never_started_starts_at_its_creation(tmp_path):
    rec = Recorder(tmp_path, "nogo", defer_start=True)
    rec.log("/safety/event", 0.0, {"t": 0.0, "drone": None, "kind": "preflight", "action": "no_go", "reason": "x"})
    path = rec.close({"outcome": "aborted"})
    _, msgs = _read_all(path)
    assert _metadata_start(path) == rec.created_unix_ns <= min(m.log_time for _, _, m in msgs)


def test_sim_log_time_is_start_plus_simulated_time(tmp_path):
    from cfflock.flight.session import RunOptions, run_mission
    from cfflock.mission import load_mission

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "hover9.yaml")
    res = run_mission(m, RunOptions(mode="sim", log_dir=str(tmp_path)))
    path = Path(res.log_path)
    start = _metadata_start(path)
    _, msgs = _read_all(path)
    fleet = [(m.log_time, json.loads(m.data)["t"]) for _, c, m in msgs if c.topic == "/fleet"]
    assert len(fleet) == res.ticks and fleet[-1][1] > 60.0  # a minute of mission in about a second of wall time
    assert all(lt == start + round(t * 1e9) for lt, t in fleet)  # simulated time, exactly
    validators, seen = {}, collections.Counter()
    for schema, channel, msg in msgs:  # a real flight's log is valid against its embedded schemas too
        seen[channel.topic] += 1
        if seen[channel.topic] > 50:  # the first 50 of each topic: take-off and flocking (all: seconds more)
            continue
        if schema.id not in validators:
            validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        validators[schema.id].validate(json.loads(msg.data))
    assert {"/mission", "/fleet", "/estimates", "/scene", "/tf", "/metrics", "/phase", "/log"} <= set(seen)
    mission = json.loads(next(m.data for _, c, m in msgs if c.topic == "/mission"))
    assert (mission["controller"], mission["controller_source"]) == ("spc", "builtin")  # issue 16: named, with
    assert mission["controller_params"]["eps"] > 0 and "controller_preset" in mission  # its preset and params


@pytest.mark.slow
def test_real_time_log_starts_after_preflight(tmp_path):
    """Mission time 0 is when the run starts, after the go/no-go and the estimate listening: the first tick's
    record is stamped after the preflight report came, not a preflight's length early (issue 14)."""
    from cfflock.flight.session import RunOptions, run_mission
    from cfflock.mission import load_mission

    text = (Path(__file__).resolve().parents[1] / "missions" / "hover9.yaml").read_text()
    head, tail = text.split("timeline:")[0], "geofence:" + text.split("geofence:")[1]
    p = tmp_path / "quick.yaml"
    p.write_text(head + "timeline:\n  - {t: 0.0, action: takeoff, height: 0.5, duration: 0.5}\n"
                 "  - {t: 0.6, action: land, duration: 0.5}\n\n" + tail)
    seen: list[int] = []
    res = run_mission(load_mission(p), RunOptions(mode="mock", log_dir=str(tmp_path / "logs"),
                                                  on_preflight=lambda report: seen.append(time.time_ns())))
    path = Path(res.log_path)
    start = _metadata_start(path)
    _, msgs = _read_all(path)
    first_fleet = min(m.log_time for _, c, m in msgs if c.topic == "/fleet")
    mission_lt = next(m.log_time for _, c, m in msgs if c.topic == "/mission")
    assert mission_lt < seen[0] < start <= first_fleet  # the listening after the report: >= 0.5 s
    assert start - seen[0] >= 400_000_000


def _tick_records(n: int, ticks: int, dt: float = 0.05):
    """TickRecords of a flock of n drones (the loop's arrays, moving a little each tick)."""
    import numpy as np

    from cfflock.flight.observers import TickRecord
    from cfflock.radio.base import EstimateBatch, LinkState
    from cfflock.vocab import FLOCK, Phase

    rng = np.random.default_rng(n)
    pos = rng.uniform(-10, 10, (n, 3)) + [0, 0, 12]
    idx = np.arange(n)
    for k in range(ticks):
        t = k * dt
        pos = pos + rng.normal(0, 0.01, (n, 3))
        batch = EstimateBatch(idx, np.full(n, t), np.full(n, t), pos, np.full(n, 3.9), np.full(n, 3))
        yield TickRecord(tick=k + 1, t=t, t_start=0.0, lag=0.0, duration=1e-3, missed=0, late=0, phase=Phase.FLOCK,
                         target=np.zeros(3), states=tuple([FLOCK] * n), links=[LinkState.UP] * n,
                         members=np.ones(n, bool), est=pos, est_t=np.full(n, t), vbat=np.full(n, 3.9),
                         speed=np.zeros(n), raw=pos + 0.1, sent=pos + 0.1, truth=None,
                         metrics={"t": t, "dist_min": 0.5, "comp_max": 2.0, "clear_obj": float("inf"),
                                  "in_window": True, "n_members": n}, estimates=batch, events=[], step_s=None)


@pytest.mark.parametrize("n,hz,tf", [(9, 10.0, True), (300, 2500 / 300, False), (1000, 2.5, False)])
def test_recorder_sink_per_tick_topics_and_the_scene_rate_of_a_big_flock(n, hz, tf):
    """Every tick one /fleet and one /estimates for the whole flock, whatever its size; the scene at 10 Hz up to 250
    drones, then 2500 drone updates a second (1000 drones: 2.5 Hz; on a tick, so up to a tick later); per-drone
    /tf frames only up to 50 drones."""
    from collections import Counter

    from cfflock.flight.observers import RecorderSink, scene_hz
    from cfflock.mission import load_mission

    class Out:
        start_unix_ns = START

        def __init__(self):
            self.topics: Counter = Counter()
            self.fleet = None

        def log(self, topic, t, payload, data=None):
            self.topics[topic] += 1
            if topic == "/fleet":
                self.fleet = json.loads(data)

        def start(self, ns=None):
            pass

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "swarm.yaml", drones=n)
    out = Out()
    sink = RecorderSink(out, m)
    for r in _tick_records(n, 40):  # 2 s at 20 Hz
        sink.on_tick(r)
    assert out.topics["/fleet"] == out.topics["/estimates"] == out.topics["/metrics"] == 40
    assert scene_hz(n) == pytest.approx(hz)
    assert 2.0 * hz / (1 + 0.05 * hz) <= out.topics["/scene"] <= 2.0 * hz + 1  # 2 s, each interval up to a tick late
    assert out.topics["/tf"] == (out.topics["/scene"] if tf else 0)
    assert len(out.fleet["est"]["z"]) == n and out.fleet["ids"][-1] == m.drones[-1].id


def test_the_quick_writer_writes_the_writers_bytes(monkeypatch):
    """log.mcapwriter.QuickWriter's add_message and chunk closing do by hand what mcap's Writer does: the same
    file, byte for byte (mcap's Writer given the same zstd level), over several channels, times out of order and
    many chunk boundaries; the real reader reads every message back."""
    import random

    import mcap.writer
    import zstandard
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from cfflock.log.mcapwriter import ZSTD_LEVEL, QuickWriter

    rng = random.Random(5)
    msgs = [(rng.randrange(2), rng.randrange(10**18, 10**18 + 10**12), rng.randbytes(rng.randrange(0, 900)), k)
            for k in range(3000)]
    out = []
    for cls in (Writer, QuickWriter):
        buf = io.BytesIO()
        w = cls(buf, chunk_size=4096, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        sid = w.register_schema("s", "jsonschema", b"{}")
        chans = [w.register_channel(f"/c{i}", "json", sid) for i in range(2)]
        with monkeypatch.context() as m:  # mcap's Writer calls zstandard.compress(data): the default level, 3
            m.setattr(mcap.writer.zstandard, "compress", zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress)
            for c, lt, data, seq in msgs:
                w.add_message(chans[c], lt, data, lt + 1, seq)
            w.finish()
        out.append(buf.getvalue())
    back = [(m.log_time, m.data) for _, _, m in make_reader(io.BytesIO(out[1])).iter_messages(log_time_order=False)]
    assert back == [(lt, data) for _, lt, data, _ in msgs]
    assert len(out[0]) > 100_000 and out[0] == out[1]
