"""Replay: summaries of real logs, recovery of unfinished logs (incl. a SIGKILLed recorder), repair,
fuzzing with truncations and bit flips, run tables, plots, the replay command. Every log is a real MCAP file
written by the real Recorder and read back by the real reader."""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from conftest import ROOT, cli_env, run_cli
from mcap.reader import make_reader

from cfflock.errors import LogError, UsageError
from cfflock.lab.synthetic import synthetic_run
from cfflock.log import schema, writer
from cfflock.log.command import replay_command
from cfflock.log.playback import frames
from cfflock.log.reader import load
from cfflock.log.render import render_run_table
from cfflock.log.repair import repair
from cfflock.log.summary import analyse, list_runs, summarize
from cfflock.log.writer import Recorder

START = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    big = synthetic_run(Recorder(d, "nine", start_unix_ns=START), duration_s=4.0, n=9, rate_hz=20.0)
    # a small multi-chunk log for fuzzing: 3 drones, small chunks
    small = synthetic_run(Recorder(d, "small", start_unix_ns=START + 10**9, chunk_size=4096), duration_s=2.0,
                          n=3, rate_hz=20.0, scene_hz=5.0)
    return d, big, small


def test_summarize_numbers(logs):
    _, big, _ = logs
    s = summarize(big["path"])
    assert s["mission"] == "nine" and s["controller"] == "spc" and len(s["drones"]) == 9
    assert s["outcome"] == "completed" and s["log_complete"] and not s["recovered"] and s["finished"]
    assert s["duration_s"] == pytest.approx(3.95)
    assert [p["phase"] for p in s["phases"]] == ["preflight", "takeoff", "flock", "land", "landed"]
    assert [p["t"] for p in s["phases"]] == pytest.approx([0.0, 0.4, 1.0, 3.4, 3.95])
    assert [e["t"] for e in s["events"]] == pytest.approx([2.0, 2.45])
    dm, co, cm = s["metrics"]["dist_min"], s["metrics"]["clear_obj"], s["metrics"]["comp_max"]
    assert dm["min"] == 0.15 and dm["threshold"] == 0.20
    assert dm["violations"] == [pytest.approx([1.8, 2.15])]  # 0.45T..0.55T, last sample before 2.2
    assert co["violations"] == [pytest.approx([2.4, 2.55])] and co["min"] == 0.25
    assert cm["violations"] == [] and cm["max"] < 4.0
    assert dm["samples"] == 48  # only in_window samples (1.0 <= t < 3.4)
    cf9 = s["drone_stats"]["cf9"]
    assert cf9["vbat_min"] == round(4.1 - 0.05 * 3.95 / 4 - 0.08, 3)  # as written: 3 decimals
    assert cf9["estimate_rate_hz"] == pytest.approx(20.0) and cf9["age_max_s"] == pytest.approx(0.012)
    tm = s["timing"]
    assert tm["ticks"] == 80 and tm["late"] == 2 and tm["missed"] == 0
    assert tm["lateness_p50_s"] == pytest.approx(0.0002) and tm["lateness_p99_s"] > 0.001
    json.dumps(s, allow_nan=False)


def test_unfinished_log_is_recovered_and_stats_match(logs, tmp_path):
    _, _, small = logs
    data = small["path"].read_bytes()
    part = tmp_path / "cut.mcap.part"
    part.write_bytes(data[: int(len(data) * 0.3)])  # the data is about the first half (the summary section
    s = summarize(part)  # repeats the schemas)
    assert s["recovered"] and not s["finished"] and s["outcome"] == "unfinished" and not s["log_complete"]
    assert "unfinished log, recovered up to t = " in s["note"]
    assert 0.3 < s["recovered_up_to_s"] < 1.95
    assert s["drone_stats"]["cf1"]["states"] > 0  # recomputed from the messages (no /summary)
    full = summarize(small["path"])
    assert full["drone_stats"]["cf1"]["states"] == 40
    redo = analyse(load(small["path"], None))  # same numbers from the raw messages
    assert redo["drone_stats"]["cf1"]["vbat_min"] == pytest.approx(full["drone_stats"]["cf1"]["vbat_min"])


def test_repair_gives_indexed_file(logs, tmp_path):
    _, _, small = logs
    data = small["path"].read_bytes()
    part = tmp_path / "cut.mcap.part"
    part.write_bytes(data[: int(len(data) * 0.7)])
    out = tmp_path / "fixed.mcap"
    res = repair(part, out)
    assert res["messages"] > 0
    with open(out, "rb") as f:
        r = make_reader(f)
        summ = r.get_summary()
        assert summ is not None and summ.chunk_indexes
        assert summ.statistics.message_count == res["messages"] == sum(1 for _ in r.iter_messages())
    s = summarize(out)
    assert s["finished"] and not s["recovered"]
    assert s["recovered_up_to_s"] is None and s["mission"] == "small"
    assert s["damage"]["problems"][0].startswith("repaired copy of a damaged log: no footer")
    part.write_bytes(data[: int(len(data) * 0.4)])  # cut in the data: the run itself is unfinished
    repair(part, out)
    s = summarize(out)  # the copy is whole, but its run is not: it says so, as its source did
    assert s["outcome"] == "unfinished" and s["damage"]["unfinished"] and s["damage"]["missing_s"][0][1] is None


def test_frames_for_playback(logs):
    _, big, _ = logs
    fr = list(frames(big["path"]))
    assert len(fr) == 80
    f = fr[40]
    assert f["t"] == pytest.approx(2.0) and f["phase"] == "flock" and len(f["drones"]) == 9
    assert [d["drone"] for d in f["drones"]] == [f"cf{i}" for i in range(1, 10)]
    assert f["metrics"]["t"] == pytest.approx(2.0) and f["thresholds"]["dist_thr"] == 0.2
    assert len(f["events"]) == 1 and f["mission"]["name"] == "nine"


def test_bad_inputs_give_one_line_errors(tmp_path, monkeypatch):
    cases = {"text.mcap": b"hello world, not mcap\n", "empty.mcap": b"", "magic.mcap": b"\x89MCAP0\r\n"}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(LogError) as ei:
            summarize(tmp_path / name)
        assert "\n" not in str(ei.value)
    with pytest.raises(LogError, match="no such file") as ei:
        summarize(tmp_path / "missing.mcap")
    assert isinstance(ei.value, UsageError)  # the CLI's one-line error, exit 2
    monkeypatch.setattr(writer, "LOG_VERSION", "3.0")  # what a future cfflock writes
    monkeypatch.setattr(schema, "LOG_VERSION", "3.0")
    fut = synthetic_run(Recorder(tmp_path / "future", "future", start_unix_ns=START), duration_s=0.5)
    with pytest.raises(LogError, match="newer"):
        summarize(fut["path"])


def _exercise(path: Path) -> None:
    """Every reader entry point: LogError or a result, nothing else."""
    for fn in (summarize, lambda p: list(frames(p)),
               lambda p: repair(p, p.with_name("rep.mcap"))):
        try:
            fn(path)
        except LogError as e:
            assert str(e) and "\n" not in str(e)


def test_one_flipped_bit_is_reported_or_harmless(logs, tmp_path):
    """Any single flipped bit: an error, a report that says it is damaged, or the intact report exactly (a bit
    that changes no decoded byte: the writer's name in the header, a zstd bit the decoder ignores). Never a
    report that differs silently, e.g. a start time shifted by the last digit of the metadata."""
    _, _, small = logs
    data = small["path"].read_bytes()
    want = {k: v for k, v in summarize(small["path"]).items() if k != "path"}
    rng = random.Random(99)
    target = tmp_path / "bit.mcap"
    outcomes = {"error": 0, "damage": 0, "same": 0}
    positions = [rng.randrange(len(data)) for _ in range(400)] + list(range(38, 181))  # + every metadata byte
    for i in positions:
        target.write_bytes(_flip(data, i, rng.randrange(8)))
        try:
            s = summarize(target)
        except LogError:
            outcomes["error"] += 1
            continue
        if "damage" in s:
            outcomes["damage"] += 1
            assert s["start_unix_ns"] == START + 10**9, i  # never a shifted run
            continue
        assert {k: v for k, v in s.items() if k != "path"} == want, f"byte {i}: a silently different report"
        outcomes["same"] += 1
    assert outcomes["damage"] > 0.9 * len(positions) and outcomes["same"] < 0.05 * len(positions), outcomes


def test_fuzz_truncations_and_bit_flips(logs, tmp_path):
    _, _, small = logs
    data = small["path"].read_bytes()
    rng = random.Random(1234)
    target = tmp_path / "fuzz.mcap"
    offsets = sorted({0, 1, 7, 8, 9, 20, 50, len(data) - 1, len(data) - 8, len(data) - 30}
                     | {rng.randrange(len(data)) for _ in range(40)})
    for off in offsets:
        target.write_bytes(data[:off])
        _exercise(target)
    for _ in range(80):
        b = bytearray(data)
        for _ in range(rng.choice([1, 1, 2, 8])):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        target.write_bytes(bytes(b))
        _exercise(target)
    for _ in range(10):  # garbage spliced into the middle
        i = rng.randrange(8, len(data))
        target.write_bytes(data[:i] + os.urandom(64) + data[i:])
        _exercise(target)


def test_list_runs_mixed_directory(logs, tmp_path):
    _, big, small = logs
    (tmp_path / big["path"].name).write_bytes(big["path"].read_bytes())
    cut = small["path"].read_bytes()
    (tmp_path / "20231114-221321_small.mcap.part").write_bytes(cut[: len(cut) // 2])
    (tmp_path / "garbage.mcap").write_bytes(os.urandom(500))
    (tmp_path / "notes.txt").write_text("ignored")
    runs = list_runs(tmp_path)
    assert len(runs) == 3
    by = {Path(r.path).name: r for r in runs}
    fin = by[big["path"].name]
    assert fin.outcome == "completed" and fin.complete and fin.drones == 9 and fin.controller == "spc"
    assert fin.worst["dist_min"] == {"value": 0.15, "threshold": 0.2, "violated": True}
    assert fin.worst["comp_max"]["violated"] is False
    unf = by["20231114-221321_small.mcap.part"]
    assert unf.outcome == "unfinished" and unf.recovered and not unf.complete and unf.error is None
    assert by["garbage.mcap"].error and "not an MCAP file" in by["garbage.mcap"].error
    from rich.console import Console

    Console(file=open(os.devnull, "w"), width=150).print(render_run_table(runs))


def test_plot_writes_png(logs, tmp_path):
    from cfflock.log.plots import plot

    _, big, _ = logs
    out = plot(big["path"], tmp_path / "run.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


def _ns(**kw):
    base = dict(target=None, json=False, plot=None, watch=False, speed=1.0, repair=None)
    base.update(kw)
    return argparse.Namespace(**base)


def test_replay_command(logs, tmp_path, capsys):
    d, big, _ = logs
    assert replay_command(_ns(target=str(big["path"]), json=True)) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["metrics"]["dist_min"]["violations"] == [pytest.approx([1.8, 2.15])]
    assert replay_command(_ns(target=str(d), json=True)) == 0
    assert len(json.loads(capsys.readouterr().out)) == 2
    assert replay_command(_ns(target=str(big["path"]))) == 0
    assert "dist_min" in capsys.readouterr().out
    (tmp_path / "bad.mcap").write_bytes(b"junk")
    from cfflock.cli import main

    assert main(["replay", str(tmp_path / "bad.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cfflock: error: ") and "not an MCAP file" in err and len(err.splitlines()) == 1
    assert replay_command(_ns(target=str(big["path"]), watch=True, speed=50.0)) == 0


KILL_CHILD = textwrap.dedent("""
    import sys, time
    from cfflock.log.writer import Recorder
    rec = Recorder(sys.argv[1], "killme")  # flush_interval_s 0.5, 1 MiB chunks: only the flush gets data out
    n = int(sys.argv[2])
    print(rec.path, flush=True)
    for k in range(n):
        rec.log("/metrics", k * 0.002, {"t": k * 0.002, "dist_min": 0.5, "comp_max": 1.0, "clear_obj": 1.0,
                                        "in_window": True, "n_members": 9})
    print("logged", flush=True)
    k = n
    while True:  # still recording when the kill comes
        rec.log("/loop/timing", k * 0.002, {"t": k * 0.002, "tick": k, "duration_s": 0.001, "lateness_s": 0.0,
                                            "missed_total": 0, "late_total": 0})
        k += 1
        time.sleep(0.002)
""")


def _metrics_on_disk(path: Path) -> int:
    try:
        return len(load(path, ("/metrics",)).payloads("/metrics"))
    except LogError:  # nothing but the header yet
        return 0


@pytest.mark.slow
def test_sigkill_keeps_everything_flushed(tmp_path):
    """A SIGKILLed recorder leaves a .part holding everything up to its last flush: 1000 messages (~120 kB,
    far from a full 1 MiB chunk, so only the periodic flush can have written them) all recovered, none lost.
    How long the loss window is in seconds is a figure of benchmarks/recorder.py."""
    n = 1000
    p = subprocess.Popen([sys.executable, "-c", KILL_CHILD, str(tmp_path), str(n)], stdout=subprocess.PIPE,
                         text=True, cwd=ROOT, env=cli_env())
    try:
        path = Path(p.stdout.readline().strip())
        assert p.stdout.readline().strip() == "logged"
        deadline = time.monotonic() + 60  # the flush comes 0.5 s after; the deadline only ends a hang
        while _metrics_on_disk(path) < n and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert path.name.endswith(".mcap.part") and path.exists()
    data = load(path, ("/metrics", "/loop/timing"))
    assert data.recovered and "unfinished log, recovered up to t = " in data.note
    assert [m["t"] for m in data.payloads("/metrics")] == [k * 0.002 for k in range(n)]
    up_to = data.t(data.last_ns)
    assert up_to >= (n - 1) * 0.002
    s = summarize(path)
    assert s["outcome"] == "unfinished" and s["recovered_up_to_s"] == pytest.approx(up_to, abs=1e-9)


# --------------------------------------------------------------------------------------------------------
# damaged logs (issue 13): skip what is bad, read the rest, say what is missing, never exit 0


def _index(path: Path):
    """The intact file's chunk and metadata index, from the mcap package (not from the reader under test)."""
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    return sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset), s.metadata_indexes


def _flip(data: bytes, i: int, bit: int = 2) -> bytes:
    b = bytearray(data)
    b[i] ^= 1 << bit
    return bytes(b)


def _write(tmp_path: Path, name: str, data: bytes) -> Path:
    (tmp_path / name).write_bytes(data)
    return tmp_path / name


def _metric_times(path: Path) -> list[float]:
    return [m["t"] for m in load(path, ("/metrics",)).payloads("/metrics")]


def test_flipped_byte_in_a_middle_chunk_costs_that_chunk_only(logs, tmp_path, capsys):
    _, _, small = logs
    data = small["path"].read_bytes()
    chunks, _ = _index(small["path"])
    ci = chunks[len(chunks) // 2]  # a middle chunk (t = 1.0-1.0 s or so); its data fails the CRC
    t0, t1 = ((ci.message_start_time - START - 10**9) / 1e9, (ci.message_end_time - START - 10**9) / 1e9)
    bad = _write(tmp_path, "chunk.mcap", _flip(data, ci.chunk_start_offset + ci.chunk_length - 40))
    intact = _metric_times(small["path"])
    for path in (bad, _write(tmp_path, "chunk-cut.mcap.part", bad.read_bytes()[:-200])):  # indexed, linear
        s = summarize(path)
        got = _metric_times(path)
        assert set(got) >= {t for t in intact if not t0 <= t <= t1}  # every chunk after the bad one is read
        assert got[-1] == pytest.approx(1.95) and [p["phase"] for p in s["phases"]][-1] == "landed"
        d = s["damage"]
        assert len(got) + d["missing_messages"]["/metrics"] == 40 and d["missing_messages"]["/metrics"] >= 1
        assert any("CRC mismatch" in p or "damaged" in p for p in d["problems"])
        (a, b), = d["missing_s"]
        assert a <= t0 and b >= t1 and not [t for t in got if a < t < b]  # the span: the chunk's, or wider
        assert s["outcome"] == "completed" and s["recovered"]
        assert replay_command(_ns(target=str(path), json=True)) == 3
        assert json.loads(capsys.readouterr().out)["damage"] == d
    # linear (no index): bounded by the last message before and the first after, which here share the lost
    # chunk's first and last tick (a tick's messages straddle chunk boundaries)
    assert (a, b) == pytest.approx((t0, t1))


def test_damaged_chunk_0_is_not_an_empty_run_with_exit_0(logs, tmp_path, capsys):
    _, _, small = logs
    chunks, _ = _index(small["path"])
    ci = chunks[0]  # the schemas, /mission and the first /phase and /log messages
    bad = _write(tmp_path, "c0.mcap", _flip(small["path"].read_bytes(), ci.chunk_start_offset + 200))
    s = summarize(bad)
    assert s["mission"] == "small" and s["drones"] == ["cf1", "cf2", "cf3"]  # from the metadata and the states
    d = s["damage"]
    assert d["problems"] == [f"chunk 0 (bytes 180-{180 + ci.chunk_length}): CRC mismatch; skipped"]
    assert d["missing_s"] == [[0.0, 0.0]]
    assert d["missing_messages"] == {"/mission": 1, "/phase": 1, "/log": 1}
    assert [p["phase"] for p in s["phases"]] == ["takeoff", "flock", "land", "landed"]
    assert s["metrics"]["dist_min"]["samples"] == 24 and s["timing"]["ticks"] == 40
    assert replay_command(_ns(target=str(bad))) == 3
    out = capsys.readouterr().out
    assert "log DAMAGED" in out and "no data after t = 0.00 s until t = 0.00 s" in out


def test_flipped_metadata_keeps_the_run_and_never_shifts_it(logs, tmp_path, capsys):
    _, _, small = logs
    data = small["path"].read_bytes()
    _, (mi,) = _index(small["path"])
    want = summarize(small["path"])
    digit = data.index(b"start_unix_ns", mi.offset) + len("start_unix_ns") + 4 + 5  # a digit of the start time
    cases = {"name-length": mi.offset + 9 + 1, "start-digit": digit,
             "version": data.index(b"1.0", mi.offset)}  # "1.0" -> "3.0": a log version this reader refuses
    for name, i in cases.items():
        path = _write(tmp_path, f"{name}.mcap", _flip(data, i, 1))
        s = summarize(path)
        assert s["damage"]["problems"] or s["damage"]["doubts"], name
        # the same run, the same times: nothing shifted, nothing lost
        for k in ("mission", "drones", "start_unix_ns", "duration_s", "phases", "events", "metrics", "outcome"):
            assert s[k] == want[k], (name, k)
        assert replay_command(_ns(target=str(path))) == 3
    assert "start time taken from the messages" in " ".join(summarize(tmp_path / "start-digit.mcap")
                                                            ["damage"]["doubts"])
    capsys.readouterr()


def test_repair_reads_through_a_damaged_header_and_never_says_0_messages(logs, tmp_path, capsys):
    _, _, small = logs
    data = small["path"].read_bytes()
    n = sum(1 for _ in make_reader(open(small["path"], "rb")).iter_messages())
    absurd = data[:9] + (2**63).to_bytes(8, "little") + data[17:]  # header length 2^63
    for name, src in (("flip", _flip(data, 9 + 3)), ("absurd", absurd)):
        path = _write(tmp_path, f"{name}.mcap", src)
        out = tmp_path / f"{name}-fixed.mcap"
        assert replay_command(_ns(target=str(path), repair=str(out))) == 3
        assert f"repaired: {n} messages" in capsys.readouterr().out
        with open(out, "rb") as f:
            assert make_reader(f).get_summary().statistics.message_count == n
        fixed = summarize(out)  # the copy is whole, and says it was made from a damaged log
        assert fixed["finished"] and fixed["damage"]["problems"][0].startswith("repaired copy of a damaged log")
        assert replay_command(_ns(target=str(out))) == 3
        capsys.readouterr()
    nothing = _write(tmp_path, "nothing.mcap", data[:8] + bytes(range(256)) * 8)
    from cfflock.cli import main

    assert main(["replay", str(nothing), "--repair", str(tmp_path / "none.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing readable" in err[0] and not (tmp_path / "none.mcap").exists()


def test_intact_and_unfinished_exit_codes(logs, tmp_path, capsys):
    d, big, small = logs
    assert replay_command(_ns(target=str(small["path"]))) == 0
    assert replay_command(_ns(target=str(d))) == 0
    capsys.readouterr()
    cut = _write(tmp_path, "cut.mcap.part", small["path"].read_bytes()[:30_000])
    assert replay_command(_ns(target=str(cut), json=True)) == 3
    out = json.loads(capsys.readouterr().out)
    assert out["damage"]["unfinished"] and out["damage"]["missing_s"][0][1] is None
    (tmp_path / big["path"].name).write_bytes(big["path"].read_bytes())
    assert replay_command(_ns(target=str(tmp_path))) == 3  # a directory holding an unfinished log
    capsys.readouterr()


def _lines_at_80(*args: str) -> list[str]:
    p = run_cli("replay", *args, env=cli_env(COLUMNS="80"))
    assert "Traceback" not in p.stderr and "…" not in p.stdout, p.stdout
    lines = p.stdout.splitlines()
    assert lines and max(len(x) for x in lines) <= 80, "\n".join(x for x in lines if len(x) > 80)
    return lines


def test_every_table_fits_80_columns_with_whole_file_names(logs, tmp_path):
    _, big, small = logs
    names = [big["path"].name, "20231114-221321_small_2.mcap.part", "garbage.mcap",
             "20240101-000000_a-mission-with-a-really-long-name.mcap"]
    (tmp_path / names[0]).write_bytes(big["path"].read_bytes())
    (tmp_path / names[1]).write_bytes(small["path"].read_bytes()[:20_000])
    (tmp_path / names[2]).write_bytes(b"junk")
    (tmp_path / names[3]).write_bytes(small["path"].read_bytes())
    lines = _lines_at_80(str(tmp_path))
    cells = "".join(x.split("│")[1].strip() for x in lines if x.count("│") > 2)  # the file column, unfolded
    for n in names:
        assert n in cells
    text = "\n".join(lines)
    assert "unfinished" in text and "unreadable" in text and "dist_min" in text
    _lines_at_80(str(big["path"]))


def test_one_flight_in_both_formats_gives_the_same_replay(tmp_path):
    """The same simulated flight recorded at once in format 2.0 (the run's own recorder) and in 1.0 (the old
    per-drone payloads, tests/legacy_v1.py, into a second recorder): `cfflock replay` reports the same per-drone
    figures, metrics and loop timing from both, finished and cut short (recomputed from the messages)."""
    from legacy_v1 import V1Sink

    from cfflock.flight.session import RunOptions, run_mission
    from cfflock.mission import load_mission

    m = load_mission(ROOT / "tests" / "data" / "log-v1.0.yaml", seed=1)
    old = Recorder(tmp_path / "v1", m.name, defer_start=True, queue_max=10**6)
    res = run_mission(m, RunOptions(mode="sim", log_dir=str(tmp_path / "v2"), observers=[V1Sink(old, m)],
                                    faults=None))
    v1 = old.close({"outcome": res.outcome})
    s1, s2 = summarize(v1), summarize(res.log_path)
    assert "/drone/state" in load(v1, ("/drone/state",)).messages
    assert "/drone/state" not in load(res.log_path, ("/drone/state",)).messages
    assert s2["drone_stats"] == s1["drone_stats"] and len(s2["drone_stats"]) == 3
    assert all(d["states"] == res.ticks and d["estimates"] > 0 for d in s2["drone_stats"].values())
    for key in ("metrics", "timing"):
        assert s2[key] == s1[key], key
    for path in (Path(v1), Path(res.log_path)):  # every chunk, no summary section: recomputed from the messages
        data = path.read_bytes()
        part = path.with_suffix(".mcap.part")
        part.write_bytes(data[:_data_end(data)])
        cut = summarize(part)
        assert cut["recovered"] and cut["damage"]["unfinished"] and cut["drone_stats"] == s1["drone_stats"]


def _data_end(data: bytes) -> int:
    """The offset of the DataEnd record (opcode 0x0F): what a recorder killed after its last chunk leaves."""
    import struct

    pos = 8
    while True:
        op, ln = struct.unpack_from("<BQ", data, pos)
        if op == 0x0F:
            return pos
        pos += 9 + ln


# ------------------------------------------------------------------------------------------ --watch follows (issue 26)
@pytest.mark.slow
def test_watch_follows_a_log_while_it_grows_and_ends_with_the_flight(tmp_path):
    """`replay --watch` on a `.mcap.part` being written played what existed and exited 3. It follows the file
    like `tail -f` and ends when the recorder renames it (the flight ended); the frames cover the whole flight."""
    from test_flight import _short_mission

    from cfflock.log.playback import follow

    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "cfflock.cli", "fly", str(_short_mission(tmp_path)), "--mock",
                             "--no-dashboard", "--log-dir", str(logs)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, env=cli_env())
    try:
        deadline = time.monotonic() + 60
        while not list(logs.glob("*.mcap.part")) and time.monotonic() < deadline:
            time.sleep(0.05)
        (part,) = list(logs.glob("*.mcap.part"))
        batches = list(follow(part, poll_s=0.2, idle_s=30.0))
        assert proc.wait(timeout=60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not part.exists() and part.with_name(part.name.removesuffix(".part")).exists()
    assert len(batches) >= 3  # it saw the file grow, not one read of what existed
    t = [fr["t"] for b in batches for fr in b]
    assert t == sorted(t) and len(set(t)) == len(t)  # each tick once, in order
    assert t[-1] > 3.0 and batches[-1][-1]["phase"] in ("land", "landed")  # to the flight's end


def test_watch_of_a_part_whose_recorder_stopped_ends_when_it_stops_growing(logs, tmp_path):
    from cfflock.log.playback import follow

    _, _, small = logs
    part = tmp_path / "stopped.mcap.part"
    part.write_bytes(small["path"].read_bytes()[:60_000])  # a recorder killed mid-flight: never grows again
    t0 = time.monotonic()
    batches = list(follow(part, poll_s=0.1, idle_s=0.5))
    assert len(batches) == 1 and batches[0] and 0.5 <= time.monotonic() - t0 < 10.0


def test_the_plot_marks_what_a_reader_needs(tmp_path):
    """Issue 26: the metric window and the target moves marked, a height view, a legend for the phases, no
    clearance strip without obstacles, and no compactness drawn as 0 where there is no flock."""
    import json as _json

    import numpy as np

    from cfflock.cli import main
    from cfflock.lab.phases import hover9_timeline
    from cfflock.log.plots import figure

    tl = hover9_timeline(14.0, 9.0)  # targets at 4 s and 9 s, metrics 6-14 s
    assert main(["sim", str(ROOT / "missions" / "hover9.yaml"), "--log-dir", str(tmp_path), "--json",
                 "--set", f"timeline={_json.dumps(tl)}"]) == 0
    fig = figure(next(tmp_path.glob("*.mcap")))
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["min distance [m]", "compactness [m]", "height [m]", "y [m]"]  # no obstacles: no clearance
    legend = [tx.get_text() for tx in fig.axes[0].get_legend().get_texts()]
    assert {"takeoff", "flock", "land", "metric window", "target move", "threshold"} <= set(legend)
    vlines = sorted({round(float(ln.get_xdata()[0]), 2) for ln in fig.axes[1].get_lines()
                     if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]})
    assert [4.0, 9.0] == [v for v in vlines if v in (4.0, 9.0)]  # the two target moves
    assert any(abs(v - 6.0) < 0.06 for v in vlines) and any(abs(v - 14.0) < 0.06 for v in vlines)  # the window
    (series,) = [ln for ln in fig.axes[1].get_lines() if len(ln.get_xdata()) > 2]
    t, comp = (np.asarray(a, float) for a in series.get_data())
    assert np.isnan(comp[t < 3.9]).all() and np.isfinite(comp[(t > 5) & (t < 13)]).all()
    heights = [ln for ln in fig.axes[2].get_lines() if len(ln.get_xdata()) > 2]
    assert len(heights) == 9 and all(np.nanmax(ln.get_ydata()) > 0.9 for ln in heights)
