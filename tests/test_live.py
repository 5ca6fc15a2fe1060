"""`--live`: a real `cfflock sim --live` subprocess served over the Foxglove WebSocket protocol, read by a real
WebSocket client (websockets): server info, channel list, subscribe, and the /scene, /metrics and /fleet messages
decoded and checked against the mission. A second client subscribes and never reads: the flight still runs to its
end and writes a complete log (the loop never waits on a viewer).

foxglove-sdk (0.30.3) speaks the protocol under its current subprotocol name, ``foxglove.sdk.v1`` (the messages of
``foxglove.websocket.v1``, renamed); a client offering only the old name is refused with HTTP 400, which is what an
old viewer sees (docs/logging.md)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from conftest import ROOT, cli_env
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from cfflock.errors import UsageError
from cfflock.log.live import DEFAULT_ADDRESS, LIVE_TOPICS, parse_address

PROTOCOL = "foxglove.sdk.v1"
OLD_PROTOCOL = "foxglove.websocket.v1"


def _mission(tmp_path: Path) -> Path:
    """mini3 (3 drones, one obstacle, 20 Hz) in about 4 s: take-off, flock towards a target, land."""
    text = (ROOT / "tests" / "data" / "log-v1.0.yaml").read_text()
    head, tail = text.split("timeline:")[0], text.split("timeline:")[1]
    rest = tail[tail.index("\n\n"):] if "\n\n" in tail else ""
    p = tmp_path / "live3.yaml"
    p.write_text(head + "timeline:\n"
                 "  - {t: 0.0, action: takeoff, height: 1.0, duration: 1.0}\n"
                 "  - {t: 1.0, action: enable_controller}\n"
                 "  - {t: 1.0, action: set_target, target: [0.5, 0.0, 1.0]}\n"
                 "  - {t: 2.5, action: land, duration: 1.0}\n" + rest)
    return p


def _connect(url: str, deadline: float, protocols: tuple[str, ...] = (OLD_PROTOCOL, PROTOCOL)):
    """A client offering both names, as a current viewer does; the server picks its own."""
    while True:
        try:
            return connect(url, subprotocols=list(protocols), open_timeout=5, close_timeout=1, max_size=2**24)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def test_parse_address():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address(DEFAULT_ADDRESS) == ("127.0.0.1", 8765)
    for bad in ("host:", "x", "1.2.3.4:99999", ""):
        with pytest.raises(UsageError, match="expected \\[HOST:\\]PORT"):
            parse_address(bad)


def _watch(ws, stalled, url: str, deadline: float) -> tuple[dict, dict]:
    """Subscribe, read until the landing phase, return the decoded messages and the advertised channels."""
    assert ws.subprotocol == PROTOCOL
    with pytest.raises(InvalidStatus, match="400"):  # the old name alone: refused at the handshake
        _connect(url, deadline, (OLD_PROTOCOL,))
    info = json.loads(ws.recv(timeout=10))
    assert info["op"] == "serverInfo" and info["name"] == "cfflock mini3"
    channels: dict[str, dict] = {}
    while set(channels) < set(LIVE_TOPICS):
        msg = json.loads(ws.recv(timeout=10))
        if msg["op"] == "advertise":
            channels.update({c["topic"]: c for c in msg["channels"]})
    assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert channels["/fleet"]["schemaName"] == "cfflock.Fleet" and channels["/fleet"]["encoding"] == "json"
    want = ("/scene", "/metrics", "/fleet", "/phase")
    sub = {k: channels[t]["id"] for k, t in enumerate(want)}
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": k, "channelId": c} for k, c in sub.items()]}))
    json.loads(stalled.recv(timeout=10))  # its serverInfo; then it stops reading
    stalled.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": k, "channelId": c["id"]} for k, c in enumerate(channels.values())]}))
    got: dict[str, list[tuple[int, dict]]] = {t: [] for t in want}
    t_end = time.monotonic() + 20
    while time.monotonic() < t_end and not (got["/phase"] and got["/phase"][-1][1]["phase"] == "land"):
        raw = ws.recv(timeout=10)
        if isinstance(raw, str):
            continue  # advertise / status
        op, sid, log_time = struct.unpack_from("<BIQ", raw)
        assert op == 1
        got[want[sid]].append((log_time, json.loads(raw[13:])))
    return got, channels


@pytest.mark.slow
def test_live_view_serves_the_flight_to_a_websocket_client(tmp_path):
    mission = _mission(tmp_path)
    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "cfflock.cli", "sim", str(mission), "--live", "127.0.0.1:0",
                             "--log-dir", str(logs), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, env=cli_env())
    try:
        line = proc.stderr.readline()
        assert line.startswith("live view: ws://127.0.0.1:") and "paced to real time" in line, line
        url = line.split()[2]
        deadline = time.monotonic() + 30
        with _connect(url, deadline) as ws, _connect(url, deadline) as stalled:  # stalled: subscribes, never reads
            got, channels = _watch(ws, stalled, url, deadline)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    result = json.loads(out)
    assert result["outcome"] == "completed" and result["log_complete"]  # the stalled viewer held nothing up
    assert len(got["/fleet"]) > 20 and len(got["/scene"]) > 5 and len(got["/metrics"]) > 20
    fence_lo, fence_hi = [-2.5, -2.5, 0.0], [2.5, 2.5, 2.8]  # tests/data/log-v1.0.yaml
    validate = jsonschema.Draft202012Validator(json.loads(channels["/scene"]["schema"])).validate
    for lt, scene in got["/scene"]:
        validate(scene)
        drones = next(e for e in scene["entities"] if e["id"] == "drones")
        assert len(drones["spheres"]) == 3 and [t["text"] for t in drones["texts"]] == ["cf01", "cf02", "cf03"]
        for s in drones["spheres"]:
            p = s["pose"]["position"]
            assert all(lo <= p[k] <= hi for k, lo, hi in zip("xyz", fence_lo, fence_hi, strict=True)), p
        ts = drones["timestamp"]
        assert ts["sec"] * 10**9 + ts["nsec"] == lt  # the entity's time is the message's log time
    for _, f in got["/fleet"]:
        assert f["ids"] == ["cf01", "cf02", "cf03"] and len(f["est"]["z"]) == 3
        assert all(-0.1 <= z <= 2.5 for z in f["est"]["z"]) and all(3.0 < v < 4.3 for v in f["vbat"])
    flying = [m for _, m in got["/metrics"] if m["n_members"] == 3]
    assert flying and all(0.1 < m["dist_min"] < 3.0 and 0.0 < m["comp_max"] < 5.0 for m in flying)
    times = [lt for lt, _ in got["/fleet"]]
    assert times == sorted(times)
    paced = (times[-1] - times[0]) / 1e9  # sim --live runs at real time: log time spans what the wall clock did
    assert paced > 1.0 and abs(times[-1] - time.time_ns()) < 60e9


def test_a_taken_port_is_one_line_exit_2_before_any_log(tmp_path, capsys):
    import socket

    from cfflock.cli import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(["sim", str(_mission(tmp_path)), "--live", f"127.0.0.1:{port}", "--log-dir", str(tmp_path / "l")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"cfflock: error: --live 127.0.0.1:{port}: cannot serve")
    assert not list((tmp_path / "l").glob("*.mcap*"))  # refused before a log file was made


def test_a_viewer_that_connects_mid_flight_still_gets_the_mission():
    """Issue 26: /mission is logged once, at the start: a viewer connecting later never had it. The server keeps
    the last message of each latched topic and sends it again to each viewer that subscribes."""
    from cfflock.log.live import LATCHED, LiveServer

    assert "/mission" in LATCHED and "/mission" in LIVE_TOPICS
    live = LiveServer("127.0.0.1", 0, name="cfflock late")
    try:
        live.start()
        live.log("/mission", 0.0, {"name": "late3", "drones": ["cf01", "cf02", "cf03"]})  # nobody connected yet
        with _connect(live.url, time.monotonic() + 10, (PROTOCOL,)) as ws:
            channels: dict[str, dict] = {}
            while "/mission" not in channels:
                msg = json.loads(ws.recv(timeout=10))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId":
                                                                       channels["/mission"]["id"]}]}))
            while isinstance(raw := ws.recv(timeout=10), str):
                pass
            op, sid, _ = struct.unpack_from("<BIQ", raw)
            assert op == 1 and sid == 7
            assert json.loads(raw[13:])["name"] == "late3"
    finally:
        live.close()


@pytest.mark.slow
def test_sim_live_stopped_by_sigterm_lands_and_finishes_its_log(tmp_path):
    """Issue 26: `sim --live` runs paced to real time, so a user stops it like a flight; SIGTERM left a .part log.
    Now it is the first Ctrl-C's abort: the flock lands, the log is finished, exit 1."""
    import signal

    from cfflock.log.reader import summarize

    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "cfflock.cli", "sim", str(_mission(tmp_path)), "--live",
                             "127.0.0.1:0", "--log-dir", str(logs)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, env=cli_env())
    try:
        assert proc.stderr.readline().startswith("live view: ws://")
        time.sleep(1.5)  # mission time ~1 s: in flight
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err
    assert not list(logs.glob("*.part"))
    (log,) = list(logs.glob("*.mcap"))
    s = summarize(log)
    assert s["log_complete"] and s["outcome"] == "aborted" and s["reason"] == "operator abort (SIGTERM)"
