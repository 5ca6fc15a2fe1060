"""CflibRadio through real cflib against the virtual fleet in a subprocess (`cfflock vcf`). No mock of cflib.

One fleet + one open radio serve the class (drones are given distinct jobs so the tests do not interfere);
the end-to-end flight gets its own fleet and runs the CLI as a subprocess.
"""

from __future__ import annotations

import re
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_env, run_cli

from cfflock.clock import WallClock
from cfflock.mission import load_mission
from cfflock.radio.base import SUP_LOCKED, EstimatorReset, LinkState, ParamAccess, PowerState, Radio
from cfflock.radio.cflib_link import LOG_MAX_BYTES, MAIN_VARS, log_block_bytes, period_ms
from cfflock.radio.cflibradio import CflibRadio
from cfflock.radio.preflight import preflight, render
from cfflock.sim.vcf.client import control, free_base_port, inject_remote, query_truth, spawn_fleet, stop_fleet

ROOT = Path(__file__).resolve().parents[1]
VCF_MISSION = ROOT / "missions" / "hover9-vcf.yaml"
pytestmark = pytest.mark.slow


def mission_file(tmp: Path, base: int, keep: int | None = None, ports: dict[int, int] | None = None) -> Path:
    """hover9-vcf with its URIs moved to `base` (optionally only the first `keep` drones, or some ports
    replaced), so parallel runs never share ports."""
    text = VCF_MISSION.read_text()
    k = iter(range(100))

    def port(m: re.Match) -> str:
        i = next(k)
        return f"udp://127.0.0.1:{(ports or {}).get(i, int(m.group(1)) - 19850 + base)}"

    text = re.sub(r"udp://127\.0\.0\.1:(\d+)", port, text)
    if keep is not None:
        lines = text.splitlines()
        drone_lines = [i for i, ln in enumerate(lines) if re.match(r"\s*- \{id: cf\d\d", ln)]
        drop = set(drone_lines[keep:])
        text = "\n".join(ln for i, ln in enumerate(lines) if i not in drop) + "\n"
    path = tmp / f"m{base}-{keep}.yaml"
    path.write_text(text)
    return path


def wait_for(pred, timeout: float, step: float = 0.05):
    t_end = time.monotonic() + timeout
    while True:
        v = pred()
        if v or time.monotonic() > t_end:
            return v
        time.sleep(step)


def test_log_block_fits_one_packet():
    # stateEstimate.x/y/z/yaw float, pm.vbat float, supervisor.info uint16, pm.state int8
    types = ["float"] * 5 + ["uint16_t", "int8_t"]
    assert len(types) == len(MAIN_VARS)
    assert log_block_bytes(types) == 23 <= LOG_MAX_BYTES
    assert period_ms(20) == 50 and period_ms(50) == 20 and period_ms(100) == 10 and period_ms(30) == 30


def test_positioning_check_wants_the_running_mode():
    """loco.mode: the parameter is the request (0 auto or the wanted mode), the log the running mode."""
    from cfflock.radio.preflight import _positioning

    assert _positioning("0", 3, "tdoa3", None) == _positioning("3", 3, "tdoa3", None)
    assert _positioning("0", 3, "tdoa3", None).ok
    assert _positioning("3", 3, "tdoa3", "tdoa2").value == "tdoa3 (set, was tdoa2)"
    bad = _positioning("0", 2, "tdoa3", None)
    assert bad.ok is False and "loco.mode log 2 (tdoa2)" in bad.reason
    assert _positioning("0", None, "tdoa3", None).ok is False
    assert _positioning("2", 3, "tdoa3", None).ok is False  # a request preflight could not rewrite
    assert _positioning("0", "n/a", "tdoa3", None).ok and _positioning("1", 1, "any", None).ok is None


class _NeverArms:
    """A radio (not cflib) whose drones report a CF2.1 Brushless's bits and never confirm the arming request."""

    def __init__(self, spawn: list, bits: int) -> None:
        self.spawn, self.n, self.bits, self.requests = spawn, len(spawn), bits, []  # drones where the mission put them
        self.clock = WallClock()

    def link(self, i):
        from cfflock.radio.base import LinkInfo

        return LinkInfo(LinkState.UP)

    def poll(self):
        from cfflock.radio.base import Estimate

        return [Estimate(i, self.clock.now(), 0.0, self.spawn[i], 0.0, 4.1, self.bits) for i in range(self.n)]

    def arm(self, i: int) -> None:
        self.requests.append(i)


def test_preflight_names_an_arming_that_is_not_confirmed():
    from cfflock.radio.preflight import ARM_TIMEOUT_S

    mission = load_mission(VCF_MISSION, overrides={"radio.positioning": "any"})
    radio = _NeverArms([d.spawn for d in mission.drones], 0x201)  # can be armed, not armed, not auto-armed
    rep = preflight(radio, mission, radio.clock, 2.0)
    assert not rep.go and radio.requests == list(range(mission.n))
    assert all(d.checks["supervisor"].ok for d in rep.drones)  # "to arm": not a no-go by itself
    why = rep.drones[0].checks["arming"].reason
    assert f"arming not confirmed within {ARM_TIMEOUT_S:g} s (supervisor.info 0x201)" in why, why
    locked = _NeverArms([d.spawn for d in mission.drones], 0x040)
    rep = preflight(locked, mission, locked.clock, 1.0)
    assert not rep.go and not locked.requests and "locked" in rep.reason  # no arming without a go


def test_takeoff_status_says_why_a_takeoff_is_not_confirmed():
    from cfflock.radio.base import HL_EBUSY, HL_REFUSED, takeoff_status

    assert takeoff_status(1.18, 0x21E, 1.2) == (True, "")  # flying, at height
    assert takeoff_status(0.6, 0x21E, 1.2)[1] == "at 0.60 m, commanded 1.20 m"
    ok, why = takeoff_status(0.0, 0x10E, 1.2)  # HL "active" but not flying: held back by a streaming priority
    assert not ok and "planned but not flown" in why
    assert "EBUSY" in takeoff_status(0.0, 0x201, 1.2, HL_EBUSY)[1]
    assert "not idle" in takeoff_status(0.0, 0x30E, 1.2, HL_REFUSED)[1]
    assert "locked" in takeoff_status(0.0, 0x244, 1.2)[1]


def test_crazyradio_serial_uris_are_accepted_and_explained(tmp_path):
    """radio://<serial>/... names one dongle wherever it is plugged (cflib radiodriver.parse_uri looks the serial
    up in crazyradio.get_serials()); radio://N follows USB enumeration order."""
    from cfflock.radio.cflib_link import explain_failure

    def serial_uri(m: re.Match) -> str:
        return f"radio://E7E7E7E7E7/80/2M/E7E7E7E7{int(m[1]) - 19849:02X}"

    text = re.sub(r"udp://127\.0\.0\.1:(\d+)", serial_uri, VCF_MISSION.read_text())
    path = tmp_path / "serial.yaml"
    path.write_text(text)
    mission = load_mission(path)
    assert mission.drones[0].uri == "radio://E7E7E7E7E7/80/2M/E7E7E7E701"
    why = explain_failure(mission.drones[0].uri, "Cannot find radio with serial E7E7E7E7E7")
    assert why.startswith("Crazyradio with serial E7E7E7E7E7 not found") and "enumeration order" in why


def _stalled_sender(done: list[str]):
    """A per-drone sender (no cflib) whose first send stalls until the returned event is set."""
    import threading

    from cfflock.radio.sender import Job, Sender

    stall, stalled = threading.Event(), threading.Event()
    sender = Sender("cf01", WallClock(), trace=None)

    def blocked() -> None:
        stalled.set()
        stall.wait(5.0)
        done.append("stall")

    sender.put(Job("cmd", blocked))
    assert stalled.wait(5.0)
    return sender, stall


def test_keepalives_between_setpoints_never_queue_a_stale_one():
    """Issue 22, item 3: with keep-alives interleaved (the loop's 20 Hz set-points and 10 Hz keep-alives) a set-point
    was coalesced only with one right before it, so a slow link sent every stale one. Now one slot per kind since
    the last command: while a send stalls, the queue holds one set-point (the newest) and one keep-alive, and a
    command stays a barrier (what came before it goes before it)."""
    from cfflock.radio.sender import Job

    done: list[str] = []
    sender, stall = _stalled_sender(done)
    try:
        for k in range(6):
            sender.put(Job("sp", lambda k=k: done.append(f"sp{k}")))
            if k % 2:
                sender.put(Job("ka", lambda: done.append("ka")))
        assert sender.pending() == 2 and sender.coalesced == 7  # 5 set-points and 2 keep-alives superseded
        sender.put(Job("cmd", lambda: done.append("land")))
        sender.put(Job("sp", lambda: done.append("sp-after")))  # after a command: its own slot, behind it
        stall.set()
    finally:
        assert sender.stop(5.0)
    assert done == ["stall", "sp5", "ka", "land", "sp-after"]


def test_sender_keeps_order_coalesces_setpoints_and_estop_jumps_the_queue():
    """The per-drone sender (no cflib): while a send stalls, newer set-points replace unsent ones, commands
    keep their order, and the emergency stop discards what is pending."""
    from cfflock.radio.sender import Job

    done: list[str] = []
    sender, stall = _stalled_sender(done)
    try:
        for k in range(3):
            sender.put(Job("sp", lambda k=k: done.append(f"sp{k}")))
        sender.put(Job("cmd", lambda: done.append("stop")))
        sender.put(Job("cmd", lambda: done.append("land")))
        assert sender.coalesced == 2 and sender.pending() == 3
        stall.set()
    finally:
        assert sender.stop(5.0)
    assert done == ["stall", "sp2", "stop", "land"]

    done.clear()
    sender, stall = _stalled_sender(done)
    try:
        sender.put(Job("sp", lambda: done.append("sp")))
        sender.put(Job("cmd", lambda: done.append("land")))
        sender.urgent(Job("cmd", lambda: done.append("estop")))
        assert sender.dropped == 2
        stall.set()
    finally:
        assert sender.stop(5.0)
    assert done == ["stall", "estop"]


class TestFleet:
    """Nine virtual drones, one CflibRadio opened once (as the loop does)."""

    @pytest.fixture(scope="class")
    @classmethod
    def env(cls, tmp_path_factory):
        tmp = tmp_path_factory.mktemp("vcf")
        base = free_base_port(9)
        mpath = mission_file(tmp, base)
        proc, uris = spawn_fleet(9, base, ["--mission", str(mpath)], env=cli_env())
        mission = load_mission(mpath, overrides={"radio.cache_dir": str(tmp / "toc")})
        clock = WallClock()
        radio = CflibRadio(mission, clock)
        t0 = time.perf_counter()
        links = radio.open(5.0)
        t_open = time.perf_counter() - t0
        yield {"radio": radio, "clock": clock, "mission": mission, "base": base, "links": links, "t_open": t_open,
               "proc": proc, "tmp": tmp}
        radio.close()
        stop_fleet(proc)

    def drain(self, env, seconds: float) -> list:
        out, t_end = [], time.monotonic() + seconds
        while time.monotonic() < t_end:
            out += env["radio"].poll()
            time.sleep(0.005)
        return out

    def stream(self, env, i: int, xyz, seconds: float, hz: float = 20.0, keepalive: bool = False) -> None:
        """What the loop does: poll and stream at a fixed rate (keep-alives at 4 Hz if asked)."""
        radio = env["radio"]
        t_end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < t_end:
            radio.poll()
            if xyz is not None:
                radio.send_position(i, np.asarray(xyz, float), 0.0)
            if keepalive and k % max(1, int(hz / 4)) == 0:
                radio.keepalive(i)
            k += 1
            time.sleep(1.0 / hz)

    def test_opens_nine_links_in_parallel(self, env):
        radio = env["radio"]
        assert isinstance(radio, Radio)
        assert isinstance(radio, EstimatorReset) and isinstance(radio, ParamAccess) and isinstance(radio, PowerState)
        assert all(info.state is LinkState.UP for info in env["links"].values()), env["links"]
        assert env["t_open"] < 3.0  # cold TOC cache, 9 links in parallel; the deadline was 5 s
        assert sorted(Path(env["tmp"] / "toc").glob("*.json"))  # the shared TOC cache was written
        # cold cache: one link fetched the TOCs (and wrote the cache) before the others were opened
        stats = radio.stats()
        first = min(stats.values(), key=lambda st: st["t_open"])
        assert all(st["t_open"] >= first["t_connected"] for st in stats.values() if st is not first), stats
        assert env["radio"].truth() is None

    def test_estimates_at_configured_rate(self, env):
        ests = self.drain(env, 2.0)
        mission = env["mission"]
        nominal = 1000.0 / period_ms(mission.spec.radio.log_rate_hz)
        for i, d in enumerate(mission.drones):
            mine = [e for e in ests if e.drone == i]
            assert len(mine) >= 0.85 * nominal * 2.0, (d.id, len(mine))
            pos = np.array([e.pos for e in mine])
            err = np.linalg.norm(pos - d.spawn, axis=1)  # LPS noise ~0.1 m around the spawn point, rare outliers
            assert np.median(err) < 0.3 and np.mean(err < 0.6) > 0.9, (d.id, np.round(err, 2))
            assert all(3.0 < e.vbat < 4.3 for e in mine)
            assert all(e.var is not None for e in mine[10:])  # the 10 Hz variance block may start a bit later
            t_drone = np.array([e.t_drone for e in mine])
            assert np.all(np.diff(t_drone) > 0)
            assert np.all(np.diff([e.t_recv for e in mine]) >= 0)
            dt = np.median(np.diff(t_drone))
            assert abs(dt - 1.0 / nominal) < 0.006

    def test_preflight_go_for_healthy_fleet(self, env):
        rep = env["radio"].preflight_report(10.0)
        assert rep.go, rep.reason
        assert rep.reason is None
        assert all(d.checks["estimator"].ok and d.checks["positioning"].value == "tdoa3" for d in rep.drones)
        assert rep.elapsed_s < env["mission"].spec.radio.estimator_timeout_s
        assert render(rep).row_count == 9
        assert all(float(d.checks["placement"].value.split()[0]) <= 0.3 for d in rep.drones)
        # the same drones, but a mission whose cf03 and cf04 trade places (swapped addresses, as labs meet them):
        # everything else is go, and preflight names the pair (issue 22)
        m = env["mission"]
        swapped = load_mission(m.path, overrides={"radio.cache_dir": m.spec.radio.cache_dir,
                                                  "drones.2.initial_position": m.drones[3].spawn.tolist(),
                                                  "drones.3.initial_position": m.drones[2].spawn.tolist()})
        rep = preflight(env["radio"], swapped, env["clock"], 10.0)
        assert not rep.go and [d.id for d in rep.drones if not d.go] == ["cf03", "cf04"], rep.reason
        assert "cf03 and cf04 look swapped" in rep.reason
        env["radio"].set_param(5, "pm.lowVoltage", 4.5)  # cf06: low power 5 s from now (test_preflight_no_go)
        env["t_low"] = time.monotonic()

    def test_estimates_carry_the_position_variance(self, env):
        """kalman.varX/Y/Z: large right after a reset (1e4 bounded at 100), then under safety.max_variance."""
        radio = env["radio"]
        radio.reset_estimator(8)
        ests = [e for e in self.drain(env, 2.0) if e.drone == 8 and e.var is not None]
        worst = [float(np.max(e.var)) for e in ests]
        assert max(worst[:8]) > 1.0, worst[:8]
        assert worst[-1] < env["mission"].spec.safety.max_variance, worst[-1]

    def test_send_position_moves_drone_then_handover_lands_softly(self, env):
        radio, base = env["radio"], env["base"]
        spawn = env["mission"].drones[0].spawn
        target = [spawn[0] + 0.2, spawn[1], 0.7]
        self.stream(env, 0, target, 2.3)
        tr = query_truth(base)
        assert tr["mode"][0] == "STREAM" and np.allclose(tr["pos"][0], target, atol=0.12), tr["pos"][0]
        radio.notify_setpoint_stop(0)  # back to back, in order, through the sender thread
        radio.land(0, 0.0, 1.2)
        wait_for(lambda: query_truth(base)["mode"][0] == "LANDED", 4.0, 0.2)
        tr = query_truth(base)
        assert tr["mode"][0] == "LANDED" and not tr["locked"][0] and tr["crashes"][0] == 0, tr
        assert tr["pos"][0][2] < 0.05

    def test_takeoff_goto_land_through_hl(self, env):
        radio, base = env["radio"], env["base"]
        spawn = env["mission"].drones[1].spawn
        radio.takeoff(1, 0.8, 1.0)
        self.stream(env, 1, None, 1.6)
        tr = query_truth(base)
        assert tr["mode"][1] == "HL" and abs(tr["pos"][1][2] - 0.8) < 0.1
        radio.go_to(1, np.array([spawn[0] + 0.4, spawn[1], 1.0]), 1.0)
        self.stream(env, 1, None, 1.6)
        assert np.allclose(query_truth(base)["pos"][1], [spawn[0] + 0.4, spawn[1], 1.0], atol=0.1)
        radio.land(1, 0.0, 1.0)
        wait_for(lambda: query_truth(base)["mode"][1] == "LANDED", 4.0, 0.2)
        tr = query_truth(base)
        assert tr["mode"][1] == "LANDED" and not tr["locked"][1] and tr["crashes"][1] == 0

    def test_preflight_no_go_reasons(self, env):
        radio, mission, base = env["radio"], env["mission"], env["base"]
        radio.set_param(4, "loco.mode", 2)  # cf05 asks for TDoA2: preflight sets the mission's TDoA3
        control(base, {"op": "positioning", "drone": 6, "on": False})  # cf07 sees no anchors
        try:
            assert wait_for(lambda: radio.param(4, "loco.mode") == "2", 2.0)
            assert wait_for(lambda: (radio.poll(), radio.pm_state(5) == 3)[1], 7.0, 0.05)  # pm.lowVoltage 4.5
            assert time.monotonic() - env["t_low"] > 4.9
            # a launch threshold above every battery as well: each drone is refused with its voltage
            # (the class's earlier tests flew drones away from their initial positions: placement not judged here)
            quick = load_mission(mission.path, overrides={"radio.estimator_timeout_s": 2.5, "safety.placement_m": None,
                                                          "safety.battery_launch_v": 4.3,
                                                          "radio.cache_dir": mission.spec.radio.cache_dir})
            rep = preflight(radio, quick, env["clock"], 5.0)
            assert all("< launch threshold 4.3 V" in " ".join(d.reasons) for d in rep.drones), rep.reason
            bad = {d.id: {k for k, c in d.checks.items() if c.ok is False} for d in rep.drones}
            assert bad["cf06"] == {"battery"} and "cf06: power state low power" in rep.reason, rep.reason
            # var 1e2: no anchors in view
            assert bad["cf07"] == {"battery", "estimator"}, rep.reason
            assert "estimator not converged" in rep.drones[6].checks["estimator"].reason
            assert rep.drones[6].checks["positioning"].ok  # the deck stays locked to TDoA3 when anchors vanish
            assert all(b == {"battery"} for d, b in bad.items() if d not in ("cf07",)), bad
            assert radio.param(4, "loco.mode") == "3" and rep.drones[4].checks["positioning"].value.startswith(
                "tdoa3 (set, was tdoa2)")
        finally:
            radio.set_param(5, "pm.lowVoltage", 3.2)
            control(base, {"op": "positioning", "drone": 6, "on": True})

    def test_emergency_stop_locks(self, env):
        radio, base = env["radio"], env["base"]
        radio.takeoff(2, 0.6, 1.0)
        self.stream(env, 2, None, 1.5)
        radio.send_position(2, np.array([0.5, -0.5, 0.6]))  # queued behind-or-not, the e-stop jumps ahead
        radio.emergency_stop(2)
        assert wait_for(lambda: query_truth(base)["locked"][2], 2.0)
        ests = self.drain(env, 0.5)
        assert any(e.drone == 2 and e.supervisor & SUP_LOCKED for e in ests)

    def test_keepalive_holds_watchdog_and_stopping_trips_it(self, env):
        radio, base = env["radio"], env["base"]
        radio.takeoff(3, 0.6, 1.0)
        self.stream(env, 3, None, 2.5, keepalive=True)  # armed by the first keep-alive, fed at 4 Hz
        tr = query_truth(base)
        assert not tr["locked"][3] and tr["mode"][3] == "HL"
        t0 = time.monotonic()
        assert wait_for(lambda: query_truth(base)["locked"][3], 3.0)  # no more keep-alives: 1 s watchdog
        assert 0.7 < time.monotonic() - t0 < 3.5  # not before its 1 s (wide above: a loaded machine is late)

    def test_closed_socket_is_lost_within_a_second(self, env):
        radio, base = env["radio"], env["base"]
        assert radio.link(6).state is LinkState.UP
        inject_remote(base, 6, "link_drop")
        t0 = time.monotonic()
        assert wait_for(lambda: (radio.poll(), radio.link(6).state is LinkState.LOST)[1], 4.0, 0.02)
        assert time.monotonic() - t0 < 4.0  # about 0.1 s when idle (benchmarks/radio.py); a loaded machine is late
        assert "cf07" in radio.link(6).detail and "connection lost" in radio.link(6).detail
        radio.send_position(6, np.zeros(3))  # commands to a dead link are dropped, never raise
        assert radio.link(7).state is LinkState.UP

    def test_silent_socket_is_lost_by_the_freshness_watchdog(self, env):
        radio, base = env["radio"], env["base"]
        inject_remote(base, 7, "silent_link")
        t0 = time.monotonic()
        assert wait_for(lambda: (radio.poll(), radio.link(7).state is LinkState.LOST)[1], 3.0, 0.02)
        dt = time.monotonic() - t0
        assert 0.9 < dt < 1.6, dt
        info = radio.link(7)
        assert re.search(r"silent \(no data for 1\.\d s\)", info.detail), info.detail
        assert radio.link(8).state is LinkState.UP
        assert radio.stats()["cf08"]["errors"] == []


def test_radio_links_through_virtual_crazyradios(tmp_path):
    """cflib's own radio driver (shared radio, safelink, continuous polling) over a virtual dongle: the link
    comes up, data flows, and the dongle is busy all the time, mostly with null polls."""
    import cflib.crtp.radiodriver as radiodriver

    from cfflock.sim.vcf.dongle import VirtualDongles
    from cfflock.sim.vcf.server import VirtualFleet

    base = free_base_port(1)
    text = (ROOT / "missions" / "hover9.yaml").read_text()
    lines = [ln for ln in text.splitlines() if "{id: cf0" not in ln or "cf01" in ln]
    path = tmp_path / "one.yaml"
    path.write_text("\n".join(lines) + "\n")
    mission = load_mission(path, overrides={"radio.cache_dir": str(tmp_path / "toc")})
    vd = VirtualDongles({(0, 80, bytes.fromhex("E7E7E7E701")): base}, transaction_s=0.002)
    with VirtualFleet(1, base, names=["cf01"]):
        old = vd.install()
        try:
            radio = CflibRadio(mission, WallClock())
            assert radio.open(5.0)[0].state is LinkState.UP
            vd.reset_counts()
            ests: list = []
            t0 = time.monotonic()
            # 1 s when idle (20 Hz, ~500 transactions); a loaded machine gets there later: a hang never does
            while time.monotonic() - t0 < 1.0 or (time.monotonic() - t0 < 15.0 and (
                    len(ests) < 5 or sum(c.transactions for c in vd.counts.values()) <= 300)):
                ests += radio.poll()
                time.sleep(0.01)
            radio.close()
        finally:
            radiodriver.Crazyradio = old
    assert len(ests) >= 5  # 20 Hz when idle; the rate is a benchmark figure (benchmarks/radio.py)
    (count,) = vd.counts.values()
    (link,) = count.links.values()
    assert count.transactions > 300 and link.down_data < 0.3 * link.transactions  # polled all the time


def test_failed_at_open_within_deadline(tmp_path):
    """Nothing listening → FAILED fast (ICMP refused); a mute peer → FAILED at the deadline, not a hang."""
    mute = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mute.bind(("127.0.0.1", 0))
    dead_port = free_base_port(1)
    path = mission_file(tmp_path, 30000, keep=2, ports={0: dead_port, 1: mute.getsockname()[1]})
    mission = load_mission(path, overrides={"radio.cache_dir": str(tmp_path / "toc")})
    radio = CflibRadio(mission, WallClock())
    try:
        t0 = time.perf_counter()
        links = radio.open(1.0)
        dt = time.perf_counter() - t0
        assert dt < 5.0  # the 1 s deadline, not cflib's open_link that never returns (a loaded machine is late)
        assert links[0].state is LinkState.FAILED and links[1].state is LinkState.FAILED
        assert links[0].detail.startswith(f"cf01 udp://127.0.0.1:{dead_port}: connection refused"), links[0].detail
        assert "cf02" in links[1].detail and "not up within 1 s (no answer)" in links[1].detail, links[1].detail
    finally:
        radio.close()
        mute.close()


#: hover9's shape (take-off, the flock's controller with a target move, the column-by-column landing) in 8 s
#: instead of 65: the minute of hovering between target moves checked nothing the short flight does not.
SHORT_TIMELINE = ("timeline=["
                  "{t: 0.0, action: takeoff, height: 1.2, duration: 1.6}, {t: 2.0, action: enable_controller},"
                  " {t: 2.0, action: set_target, target: [0.0, 0.0, 1.4]}, {t: 3.5, action: metrics_start},"
                  " {t: 4.0, action: set_target, target: [0.0, 0.5, 1.4]}, {t: 6.5, action: metrics_stop},"
                  " {t: 6.5, action: land, duration: 1.5}]")


def test_fly_hover9_end_to_end(tmp_path):
    """`cfflock fly` (the CLI, a subprocess) flies hover9 through real cflib against 9 virtual drones, after a
    first `fly` whose preflight said no-go and closed every link on the ground (close_link's zero-thrust
    set-point holds the streaming priority: the second take-off must still fly). The vcf's truth record judges
    what the LPS-noisy estimates cannot: the true closest pair of airborne drones, and that every drone landed."""
    base = free_base_port(9)
    mpath = mission_file(tmp_path, base)
    proc, _ = spawn_fleet(9, base, ["--mission", str(mpath)], env=cli_env())
    cache = f"radio.cache_dir={tempfile.mkdtemp(dir=tmp_path)}"
    try:
        nogo = run_cli("fly", str(mpath), "--no-dashboard", "--no-log", "--set", cache, "--set",
                       "safety.battery_launch_v=4.3", "--set", "radio.estimator_timeout_s=0.5", timeout=60)
        assert "launch threshold 4.3 V" in nogo.stdout + nogo.stderr, nogo.stdout[-2000:] + nogo.stderr[-2000:]
        assert all(m == "LANDED" for m in query_truth(base)["mode"])
        control(base, {"op": "closest", "reset": True})
        res = run_cli("fly", str(mpath), "--no-dashboard", "--log-dir", str(tmp_path / "logs"), "--set", cache,
                      "--set", SHORT_TIMELINE, timeout=150)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        assert "outcome: completed" in res.stdout, res.stdout[-2000:]
        tr = query_truth(base)
        # every drone touched down softly; once the CLI exits its keep-alives stop, and 1 s later the armed
        # emergency-stop watchdog locks the landed drones (as supervisor.c does): LOCKED on the ground is expected
        assert set(tr["mode"]) <= {"LANDED", "LOCKED"}, tr["mode"]
        assert not any(tr["crashes"]) and max(p[2] for p in tr["pos"]) < 0.05, tr
        closest = control(base, {"op": "closest"})
        assert closest["max_airborne"] == 9 and closest["min_dist"] >= 0.14, closest  # the true separation
        events = control(base, {"op": "events"})["events"]
        for name in tr["names"]:  # each took off through the HL commander, not by the flock's first set-point
            first = next(e for e in events if f" {name} " in f" {e} " and "->" in e)
            assert first.endswith(f"{name} LANDED -> HL"), first
        from cfflock.log.reader import summarize

        (log,) = list((tmp_path / "logs").rglob("*.mcap"))
        summ = summarize(log)
        assert summ["outcome"] == "completed" and not [e for e in summ["events"] if e["kind"] == "estop"]
        assert [p["phase"] for p in summ["phases"]][:3] == ["takeoff", "flock", "land"], summ["phases"]
        # the loop's own dist_min is on LPS-noisy estimates (σ 0.1 m against a 0.2 m threshold): it may flag a
        # pair the truth record above shows apart; it is not what judges the separation here
        assert summ["metrics"]["dist_min"]["samples"] > 0
        # 20 Hz when idle; a loaded machine delivers fewer (the rate is a benchmark figure, not a test's)
        assert all(st["estimate_rate_hz"] > 5 for st in summ["drone_stats"].values()), summ["drone_stats"]
        print(f"true closest airborne pair {closest['min_dist']:.3f} m, drones {closest['pair']}")
    finally:
        stop_fleet(proc)
