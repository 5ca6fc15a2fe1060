"""cfflock.log.schema, the format both sides share: one DroneStats for the writer's /summary and the reader's
recomputation, the JSON conventions, the metric rules from cfflock.vocab; and the rooms of cfflock/log
importing only those below them."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from cfflock import vocab
from cfflock.lab.synthetic import synthetic_run
from cfflock.log.fleet import FleetStats, drone_stats, estimates_payload, fleet_payload
from cfflock.log.reader import load
from cfflock.log.schema import (
    ALL_SCHEMAS,
    REPORT_RULES,
    REPORT_THRESHOLDS,
    TOPIC_SCHEMAS,
    DroneStats,
    encode_json,
    finite_json,
    num,
)
from cfflock.log.writer import Recorder

START = 1_700_000_000_000_000_000
FIXTURE = ROOT / "tests" / "data" / "log-v1.0.mcap"


def _written_and_recomputed(path: Path) -> tuple[dict, dict]:
    data = load(path, None)
    written = data.payloads("/summary")[-1]["drone_stats"]
    ids = [d["id"] for d in data.payloads("/mission")[0]["drones"]]
    return written, drone_stats(data.payloads("/drone/state"), data.payloads("/estimate"), data.payloads("/fleet"),
                                data.payloads("/estimates"), ids)


@pytest.mark.parametrize("source", ["synthetic", "v1.0 fixture"])
def test_writer_summary_equals_the_readers_recomputation(source, tmp_path):
    """The figures the writer put in /summary are exactly what the reader computes from the messages (a log
    without /summary shows the same numbers as a finished one)."""
    if source == "synthetic":
        path = synthetic_run(Recorder(tmp_path, "stats", start_unix_ns=START), duration_s=2.0, n=4)["path"]
    else:
        path = FIXTURE  # written by the 1.0 writer's own per-drone code, before there was one class
    written, recomputed = _written_and_recomputed(path)
    assert written == recomputed and list(recomputed) == sorted(written)
    assert all(s["states"] > 0 and s["estimates"] > 0 for s in written.values())


def test_drone_stats_by_hand():
    stats: dict[str, DroneStats] = {}
    for p in ({"drone": "cf1", "vbat": 4.0, "age_s": 0.01}, {"drone": "cf1", "vbat": 3.5, "age_s": 0.3},
              {"drone": "cf1", "vbat": None, "age_s": None}, {"drone": "cf1", "vbat": True, "age_s": math.inf}):
        DroneStats.add(stats, "/drone/state", p)
    for t in (1.0, 3.0, 2.0, math.nan, "x"):
        DroneStats.add(stats, "/estimate", {"drone": "cf1", "t_recv": t})
    DroneStats.add(stats, "/estimate", {"t_recv": 1.0})  # no drone: skipped
    DroneStats.add(stats, "/metrics", {"drone": "cf1", "t": 1.0})  # other topics: ignored
    s = stats["cf1"].as_summary()
    assert list(stats) == ["cf1"]
    assert s == {"vbat_min": 3.5, "vbat_mean": 3.75, "age_max_s": 0.3, "states": 4, "estimates": 3,
                 "t_first_estimate": 1.0, "t_last_estimate": 3.0}
    assert DroneStats.report(s)["estimate_rate_hz"] == 1.0  # (3 - 1) estimates over 2 s
    empty = DroneStats().as_summary()
    assert empty["vbat_min"] is None and empty["vbat_mean"] is None
    assert DroneStats.report(empty)["estimate_rate_hz"] is None


def test_fleet_stats_are_drone_stats_of_the_same_values():
    """The columnar figures equal the per-drone 1.x ones bit for bit (the battery mean included: the same additions
    in the same order), over gaps (null), inf, batches of any size and the numpy or decoded-JSON form."""
    rng = np.random.default_rng(3)
    ids = ["a", "b", "c", "d"]
    per_drone: dict[str, DroneStats] = {}
    fleet, ests = [], []
    for k in range(300):
        vbat = np.round(rng.uniform(3.0, 4.2, 4), 3)
        age = np.round(rng.exponential(0.05, 4), 4)
        vbat[k % 4] = np.nan if k % 7 == 0 else vbat[k % 4]
        age[(k + 1) % 4] = np.inf if k % 11 == 0 else age[(k + 1) % 4]
        p = fleet_payload(k * 0.05, ids, np.zeros((4, 3)), None, np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4),
                          vbat, age, ["flock"] * 4, ["up"] * 4, np.ones(4, bool))
        fleet.append(p)
        idx = rng.choice(4, size=rng.integers(0, 6))
        t = np.round(k * 0.05 + rng.uniform(0, 0.05, len(idx)), 4)
        ests.append(estimates_payload(k * 0.05, idx, t, t, np.zeros((len(idx), 3)), np.full(len(idx), 4.0),
                                      np.zeros(len(idx))))
        for i, did in enumerate(ids):
            DroneStats.add(per_drone, "/drone/state", {"drone": did, "vbat": float(p["vbat"][i]),
                                                      "age_s": float(p["age_s"][i])})
        for i, tr in zip(idx.tolist(), ests[-1]["t_recv"].tolist(), strict=True):
            DroneStats.add(per_drone, "/estimate", {"drone": ids[i], "t_recv": tr})
    want = {did: per_drone[did].as_summary() for did in ids}
    for batch in (1, 7, 128, 1000):
        fs = FleetStats(ids)
        fs.BATCH = batch
        for p, e in zip(fleet, ests, strict=True):
            fs.add("/fleet", p)
            fs.add("/estimates", e)
        assert fs.as_summary() == want
    decoded = [json.loads(encode_json(p)) for p in fleet], [json.loads(encode_json(e)) for e in ests]
    assert drone_stats([], [], *decoded, ids) == want
    assert want["a"]["vbat_mean"] is not None and want["b"]["age_max_s"] > 0


def test_json_conventions():
    assert [num(v) for v in (1, 2.5, True, None, "3", math.inf, math.nan)] == [1.0, 2.5, None, None, None, None,
                                                                                 None]
    payload = {"a": math.inf, "b": [1.0, math.nan], "c": np.array([1.0, np.inf]), "d": np.float64(2.0),
               "e": (1, 2), "f": Path("x")}
    assert json.loads(encode_json(payload)) == {"a": None, "b": [1.0, None], "c": [1.0, None], "d": 2.0,
                                                "e": [1, 2], "f": "x"}
    assert encode_json({"t": 0.5}) == b'{"t":0.5}'
    assert finite_json({1: (math.inf, np.int64(3))}) == {"1": [None, 3]}


def test_rules_and_schemas_come_from_one_place():
    assert [r.metric for r in REPORT_RULES] == ["dist_min", "clear_obj", "comp_max"]  # the report's order
    assert all(r is vocab.RULE_OF[r.metric] for r in REPORT_RULES)
    assert REPORT_THRESHOLDS == vocab.DEFAULT_THRESHOLDS
    assert list(REPORT_THRESHOLDS) == ["dist_thr", "clear_thr", "comp_thr"]
    assert set(TOPIC_SCHEMAS.values()) <= set(ALL_SCHEMAS)
    assert all(s["type"] == "object" for s in ALL_SCHEMAS.values())


# the rooms in layer order: each may import only rooms listed before it
ROOMS = ["foxglove", "schema", "fleet", "fastjson", "mcapwriter", "writer", "live", "records", "salvage", "reader",
         "summary", "repair", "playback", "render", "plots", "command"]


def _log_imports(path: Path) -> set[str]:
    """The cfflock.log rooms a module imports, function-level imports included."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cfflock.log."):
            out.add(node.module.split(".")[2])
        elif isinstance(node, ast.ImportFrom) and node.module == "cfflock.log":
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[2] for a in node.names if a.name.startswith("cfflock.log."))
    return out


def test_log_rooms_import_only_downwards_and_stay_small():
    pkg = ROOT / "cfflock" / "log"
    assert sorted(p.stem for p in pkg.glob("*.py") if p.stem != "__init__") == sorted(ROOMS)
    for i, room in enumerate(ROOMS):
        path = pkg / f"{room}.py"
        upward = _log_imports(path) - set(ROOMS[:i])
        assert not upward, f"cfflock/log/{room}.py imports {sorted(upward)} from above it"
        lines = len(path.read_text().splitlines())
        assert lines <= 400, f"cfflock/log/{room}.py has {lines} lines"


def test_the_compiled_encoder_gives_the_orjson_payload():
    """cfflock.log.fastjson writes /fleet and /estimates in one compiled pass: the bytes decode to exactly what
    encode_json(fleet_payload(...)) decodes to (rounded like np.round, non-finite as null, trailing zeros gone),
    and the payload it hands the recorder's figures holds the rounded battery and ages; a value too large to
    format exactly falls back to orjson."""
    from cfflock.log.fastjson import FleetEncoder
    from cfflock.radio.base import LinkState
    from cfflock.vocab import DroneState

    rng = np.random.default_rng(11)
    for n in (1, 9, 300):
        ids = [f"cf{i:03d}" for i in range(n)]
        enc = FleetEncoder(ids)
        for k in range(6):
            a = [rng.choice([1e-5, 1.0, 30.0, 1e6])[()] * rng.standard_normal((n, 3)) for _ in range(4)]
            a[0].flat[rng.integers(0, 3 * n)] = [np.nan, np.inf, -np.inf, 0.00005, -0.00005, 12.34565][k]
            sp, vb, age = rng.uniform(0, 3, n), np.round(rng.uniform(3, 4.2, n), 5), rng.exponential(0.1, n)
            age[0] = np.inf
            truth = None if k % 2 else a[3]
            states = tuple(rng.choice([DroneState.FLOCK, DroneState.HOVER], n))
            links = [LinkState.UP] * n
            member = rng.random(n) < 0.5
            t_now, est_t = 50.0 + k, 50.0 + k - age
            want = json.loads(encode_json(fleet_payload(0.1 * k + 1e-6, ids, a[0], truth, a[1], a[2], sp, vb,
                                                        t_now - est_t, states, links, member)))
            stats, data = enc.fleet(0.1 * k + 1e-6, a[0], truth, a[1], a[2], sp, vb, t_now, est_t, states, links,
                                    member)
            assert json.loads(data) == want
            assert stats["vbat"].tolist() == np.round(vb, 3).tolist() and stats["state"] == states
            assert json.loads(encode_json({"a": stats["age_s"]}))["a"] == want["age_s"]
            idx = rng.integers(0, n, n)
            e_want = json.loads(encode_json(estimates_payload(1.0, idx, a[0][:, 0] - 3.5, a[1][:, 0], a[2], vb,
                                                              idx)))
            e_stats, e_data = enc.estimates(1.0, idx, a[0][:, 0], 3.5, a[1][:, 0], a[2], vb, idx)
            assert json.loads(e_data) == e_want and e_stats["index"].tolist() == idx.tolist()
            assert json.loads(encode_json({"a": e_stats["t_recv"]}))["a"] == e_want["t_recv"]
    p, data = FleetEncoder(["a"]).fleet(0.0, np.array([[1e13, 0, 0]]), None, np.zeros((1, 3)), np.zeros((1, 3)),
                                        np.zeros(1), np.ones(1), 0.0, np.zeros(1), ("flock",), ["up"],
                                        np.ones(1, bool))
    assert json.loads(data)["est"]["x"] == [1e13] and "raw" in p  # beyond 2^53 / 10^4: orjson's bytes
    p, data = FleetEncoder(["a"]).fleet(0.0, np.zeros((1, 3), np.float32), None, np.zeros((1, 3)), np.zeros((1, 3)),
                                        np.zeros(1), np.ones(1), 0.0, np.zeros(1), ("flock",), ["up"],
                                        np.ones(1, bool))
    assert json.loads(data)["est"]["x"] == [0.0] and "raw" in p  # another dtype: the general way
