"""Virtual Crazyflie fleet: CRTP conformance against cflib's own decoders, and end to end through real cflib.

The end-to-end tests run `cfflock vcf` in a subprocess (the GIL halves log rates in-process) and read the
ground truth over its truth channel. cflib is never mocked.
"""

from __future__ import annotations

import struct
import tempfile
import threading
import time
from collections.abc import Callable, Iterator

import cflib.crtp
import numpy as np
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig, LogTocElement
from cflib.crazyflie.param import ParamTocElement
from cflib.crazyflie.swarm import CachedCfFactory, Swarm
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from conftest import cli_env

from cfflock.errors import UsageError
from cfflock.sim.fleet import SimFleet
from cfflock.sim.llc import LLC_MODELS
from cfflock.sim.vcf import crtp
from cfflock.sim.vcf.cli import parse_faults
from cfflock.sim.vcf.client import (
    free_base_port,
    inject_remote,
    query_truth,
    reboot_remote,
    spawn_fleet,
    stop_fleet,
)
from cfflock.sim.vcf.defaults import grid_starts
from cfflock.sim.vcf.onboard import VAR_POS_CONVERGED, LocoDeck, Onboard, PowerManager
from cfflock.sim.vcf.server import VirtualFleet
from cfflock.vocab import FaultText

cflib.crtp.init_drivers()


# ---------------------------------------------------------------------- helpers
def wait_until(pred: Callable[[], bool], timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


def open_with_timeout(scf: SyncCrazyflie, timeout: float = 5.0) -> None:
    """SyncCrazyflie.open_link blocks forever towards a mute peer: bound it."""
    err: list[BaseException] = []

    def run() -> None:
        try:
            scf.open_link()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
            err.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        raise TimeoutError(f"open_link({scf._link_uri}) did not return in {timeout} s")
    if err:
        raise err[0]


def connect(uri: str, cache: str, timeout: float = 5.0) -> SyncCrazyflie:
    scf = SyncCrazyflie(uri, cf=Crazyflie(rw_cache=cache))
    open_with_timeout(scf, timeout)
    assert wait_until(scf.is_params_updated, timeout), "param values never all arrived"
    return scf


def close_all(scfs: list[SyncCrazyflie]) -> None:
    """close_link on every link at once, each bounded: cflib's takes ~0.5 s each (it joins its packet thread),
    and against a peer that is gone its zero set-point can meet the ICMP error under the send lock while the
    link-statistics thread waits for that lock (cflib 0.1.34's UDP deadlock, docs/hardware.md): a test that
    closes a link after a fault must not hang there (one did, 13 minutes, beside two busy processes)."""
    threads = [threading.Thread(target=scf.close_link, daemon=True) for scf in scfs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(5.0)


def truth(proc) -> dict:
    return query_truth(proc.base_port)


def unstarted(n: int = 1) -> tuple[VirtualFleet, object]:
    """A VirtualFleet without sockets: drive `handle` directly."""
    vf = VirtualFleet(n, 30000, fleet=SimFleet(grid_starts(n), LLC_MODELS["A"].without_noise(),
                                               np.random.default_rng(0)))
    return vf, vf.drones[0]


def log_reply(vf: VirtualFleet, d, payload: bytes) -> bytes:
    (r,) = vf.handle(d, crtp.packet(crtp.PORT_LOG, crtp.CHAN_LOG_SETTINGS, payload), time.monotonic())
    return r[1:]


# ---------------------------------------------------------------------- packets (fast)
def test_tocs_decode_with_cflib_and_crcs_are_distinct_and_sensitive():
    for i, v in enumerate(crtp.LOG_TOC):
        item = crtp.toc_item_v2("log", i)
        assert struct.unpack_from("<BH", item) == (crtp.TOC_ITEM_V2, i)
        el = LogTocElement(i, item[3:])
        assert (el.group, el.name) == (v.group, v.name)
    for i, v in enumerate(crtp.PARAM_TOC):
        el = ParamTocElement(i, crtp.toc_item_v2("param", i)[3:])
        assert (el.group, el.name, el.pytype) == (v.group, v.name, "<" + v.code)
        assert el.get_readable_access() == ("RO" if v.readonly else "RW")
    assert crtp.toc_item_v2("log", len(crtp.LOG_TOC)) is None
    assert crtp.LOG_CRC != crtp.PARAM_CRC
    assert crtp.toc_crc("log", crtp.LOG_TOC) == crtp.LOG_CRC  # stable
    changed = (*crtp.LOG_TOC[:-1], crtp.LogVar("radio", "isConnected", crtp.LOG_UINT16))
    assert crtp.toc_crc("log", changed) != crtp.LOG_CRC
    names = {v.full for v in crtp.LOG_TOC}
    for required in ("stateEstimate.x", "stateEstimate.vz", "stateEstimateZ.z", "pm.vbat", "pm.state",
                     "pm.batteryLevel", "supervisor.info", "kalman.varPZ", "radio.rssi"):
        assert required in names
    assert {"kalman.resetEstimation", "stabilizer.stop", "loco.mode", "hlCommander.groupmask",
            "supervisor.tmblChckEn", "commander.enHighLevel"} <= {v.full for v in crtp.PARAM_TOC}


@pytest.mark.parametrize("fetch", sorted(crtp.LOG_TYPES))
def test_log_values_pack_as_cflib_unpacks(fetch):
    code = LogTocElement.get_unpack_string_from_id(fetch)
    raw = crtp.pack_log_value(fetch, 1.75)
    assert len(raw) == LogTocElement.get_size_from_id(fetch)
    assert struct.unpack(code, raw)[0] == (1.75 if code in ("<f", "<e") else 1)
    if code in ("<B", "<H", "<L"):
        assert struct.unpack(code, crtp.pack_log_value(fetch, -3.0))[0] == 0  # saturates, no wrap
    data = crtp.log_data(5, 0x1234567, [fetch, crtp.LOG_FLOAT], [1.75, -2.5])
    assert data[0] == 5 and data[1:4] == bytes([0x67, 0x45, 0x23])  # 24-bit ms timestamp


def test_sample_covers_the_whole_log_toc():
    vf, d = unstarted()
    vals = vf.firmware.logs.sample(d, time.monotonic(), time.monotonic())
    assert len(vals) == len(crtp.LOG_TOC)
    assert vals[crtp.LOG_INDEX["pm.vbat"]] > 3.9 and int(vals[crtp.LOG_INDEX["supervisor.info"]]) & (1 << 3)


def test_log_block_error_codes():
    vf, d = unstarted()
    x, z = crtp.LOG_INDEX["stateEstimate.x"], crtp.LOG_INDEX["stateEstimate.z"]
    op = lambda t, i: struct.pack("<BH", t, i)  # noqa: E731
    assert log_reply(vf, d, bytes([crtp.LOG_CREATE_V2, 1]) + op(7, x) + op(7, z)) == bytes([6, 1, 0])
    assert log_reply(vf, d, bytes([crtp.LOG_CREATE_V2, 1]) + op(7, x)) == bytes([6, 1, crtp.EEXIST])
    assert log_reply(vf, d, bytes([crtp.LOG_CREATE_V2, 2]) + op(7, 999)) == bytes([6, 2, crtp.ENOENT])
    assert log_reply(vf, d, bytes([crtp.LOG_CREATE_V2, 3]) + op(7, x) * 7) == bytes([6, 3, crtp.E2BIG])
    assert log_reply(vf, d, bytes([crtp.LOG_APPEND_V2, 1]) + op(0x78, x)) == bytes([7, 1, 0])
    assert log_reply(vf, d, bytes([crtp.LOG_APPEND_V2, 9]) + op(7, x)) == bytes([7, 9, crtp.ENOENT])
    assert log_reply(vf, d, bytes([crtp.LOG_START, 1, 2])) == bytes([3, 1, 0])
    assert d.blocks[1].ops[-1] == (8, x) and d.blocks[1].period == pytest.approx(0.02)
    assert log_reply(vf, d, bytes([crtp.LOG_START, 4, 2])) == bytes([3, 4, crtp.ENOENT])
    assert log_reply(vf, d, bytes([crtp.LOG_STOP, 1])) == bytes([4, 1, 0])
    assert log_reply(vf, d, bytes([crtp.LOG_DELETE, 1])) == bytes([2, 1, 0])
    assert log_reply(vf, d, bytes([crtp.LOG_DELETE, 1])) == bytes([2, 1, crtp.ENOENT])
    for b in range(crtp.LOG_MAX_BLOCKS):
        log_reply(vf, d, bytes([crtp.LOG_CREATE_V2, 100 + b]) + op(1, x))
    assert log_reply(vf, d, bytes([crtp.LOG_CREATE_V2, 50]) + op(1, x)) == bytes([6, 50, crtp.ENOMEM])
    assert log_reply(vf, d, bytes([crtp.LOG_RESET])) == bytes([5, 0, 0]) and not d.blocks
    assert log_reply(vf, d, bytes([0, 1, 7, 0])) == bytes([0, 1, crtp.ENOEXEC])  # v1 create


def test_firmware_uses_named_ports_only():
    """No raw port or channel number outside crtp.py: a packet is built from crtp's names."""
    import re
    from pathlib import Path

    root = Path(crtp.__file__).parent
    for path in sorted(root.glob("*.py")):
        if path.name == "crtp.py":
            continue
        text = path.read_text()
        assert not re.search(r"packet\(\s*\d", text), f"{path.name} builds a packet from a raw number"
        assert not re.search(r"(port|chan|channel) == \d", text), f"{path.name} compares a port to a number"


def test_supervisor_and_hl_replies():
    vf, d = unstarted()
    now = time.monotonic()
    sup = lambda *b: vf.handle(d, crtp.packet(crtp.PORT_SUPERVISOR, crtp.CHAN_SUPERVISOR_INFO, bytes(b)), now)  # noqa: E731
    (r,) = sup(crtp.SUP_GET_STATE_BITFIELD)
    bits = struct.unpack_from("<H", r, 2)[0]
    assert r[1] == crtp.SUP_RESPONSE | crtp.SUP_GET_STATE_BITFIELD and bits == vf.fleet.supervisor_info(0)
    (r,) = sup(4)  # can fly (bit 3)
    assert r[1:] == bytes([crtp.SUP_RESPONSE | 4, 1])
    (r,) = vf.handle(d, crtp.hl_takeoff(1.0, 2.0), now)
    assert r == crtp.packet(crtp.PORT_HL_COMMANDER, crtp.CHAN_HL_COMMAND, bytes([crtp.HL_TAKEOFF2, 0, 0, 0]))
    assert vf.fleet.mode[0] == 1  # HL
    (r,) = vf.handle(d, crtp.hl_takeoff(1.5, 2.0, group=0), now)  # flying: the planner is not idle
    assert r[1:] == crtp.hl_takeoff(1.5, 2.0)[1:4] + bytes([1])  # the request's 3 bytes, then the result
    version = crtp.packet(crtp.PORT_PLATFORM, crtp.CHAN_PLATFORM_VERSION, bytes([crtp.VERSION_GET_PROTOCOL]))
    assert vf.handle(d, version, now) == [crtp.packet(crtp.PORT_PLATFORM, crtp.CHAN_PLATFORM_VERSION,
                                                      bytes([0, 12, 0, 0, 0]))]  # [cmd, int32 12]
    name = crtp.packet(crtp.PORT_PLATFORM, crtp.CHAN_PLATFORM_VERSION, bytes([crtp.VERSION_GET_DEVICE_TYPE]))
    assert vf.handle(d, name, now)[0][2:] == b"Crazyflie 2.1\0"
    assert vf.handle(d, crtp.null_packet(), now) == [crtp.null_packet()]
    assert vf.handle(d, crtp.ping(2.0), now) == [crtp.ping(2.0)]
    assert vf.handle(d, crtp.packet(crtp.PORT_CONSOLE, 0, b"hi"), now) == []  # not emulated: ignored


def test_link_fault_windows():
    from cfflock.sim.vcf.linkfaults import LinkFaults

    lf = LinkFaults(2, seed=0)
    with pytest.raises(ValueError, match="unknown fault 'close'"):
        lf.window("close", 0.0, None)
    spike = lf.window("latency_spike", 1.0, 0.5, magnitude=0.3, rate=0.9)
    assert (spike.t0, spike.t1, spike.value) == (1.0, 1.5, 0.3)  # a spike's value is its magnitude
    assert lf.window("packet_loss", 0.0, None, magnitude=0.3, rate=0.9).value == 0.9
    lf.begin(0, spike)
    lf.begin(1, lf.window("silent_link", 0.0, None))
    assert lf.delay(0) == 0.3 and lf.delay(1) == 0.0
    assert lf.silent(1) and not lf.silent(0) and not lf.lost(0)
    lf.begin(0, lf.window("packet_loss", 0.0, None, rate=1.0))
    assert lf.lost(0)
    lf.end(0, spike)
    assert lf.delay(0) == 0.0


def test_kalman_reset_sets_the_firmware_variances_then_they_converge_with_positioning():
    """kalman_core.c: a reset sets P to 1e4, 1e4, 1 (position) and 1e-4 (velocity), bounded at 100 from the
    filter's first step; with TDoA3 ranging the position variance converges, without it it grows."""
    vf, d = unstarted()
    now = time.monotonic()
    d.boot(now - 10.0)
    for k in range(100):  # the deck finds TDoA3 (auto: TDoA2 first), the filter converges
        d.onboard.tick(now - 10.0 + 0.1 * k, 0, 4.0, 3.2, 3.0)
    assert d.onboard.loco.running == 3 and not d.onboard.loco.searching
    pid = crtp.PARAM_INDEX["kalman.resetEstimation"]
    write = crtp.packet(crtp.PORT_PARAM, crtp.CHAN_PARAM_WRITE, struct.pack("<HB", pid, 1))
    (echo,) = vf.handle(d, write, now)
    assert echo == write and d.params[pid] == 0  # the estimator clears the flag once it has reset
    est = d.onboard.estimator
    assert est.values(now) == (1e4, 1e4, 1.0, 1e-4, 1e-4, 1e-4)
    vx, vy, vz, vpx, _, _ = est.values(now + 0.05)
    assert 1.0 < vx <= 100.0 and vz < 1.0 and vpx < 1e-3  # the velocity variance says nothing of convergence
    x2, _, z2, _, _, _ = est.values(now + 1.6)
    assert abs(x2 - VAR_POS_CONVERGED[0]) < 1e-3 and abs(z2 - VAR_POS_CONVERGED[2]) < 1e-3
    d.onboard.lps_on = False  # no anchors in view: the position variance grows again
    d.onboard.tick(now + 2.0, 0, 4.0, 3.2, 3.0)
    assert est.values(now + 12.0)[0] > 0.4


def test_loco_mode_param_is_the_request_and_the_log_is_the_running_mode():
    deck = LocoDeck()
    deck.tick(0.0, 0, True)
    assert deck.running == 2  # auto: TDoA2 first
    deck.tick(1.05, 0, True)
    assert deck.running == 3 and deck.searching
    deck.tick(2.1, 0, True)
    assert deck.running == 3 and not deck.searching  # locked to TDoA3
    deck.tick(2.2, 2, True)
    assert deck.running == 2  # a requested mode runs at once, even where the anchors do not answer it
    blind = LocoDeck()
    seen = set()
    for k in range(60):
        blind.tick(0.1 * k, 0, False)
        seen.add(blind.running)
    assert seen == {1, 2, 3} and blind.searching  # no anchors: the search cycles on
    assert crtp.PARAM_TOC[crtp.PARAM_INDEX["loco.mode"]].default == 0


def test_power_manager_low_power_after_5_s_and_shutdown_5_s_critically_low():
    pm = PowerManager()
    t = 0.0
    while t < 4.9:
        assert not pm.tick(t, 3.1, 3.2, 3.0) and pm.state == 0
        t += 0.1
    while pm.state != 3:
        pm.tick(t, 3.1, 3.2, 3.0)
        t += 0.1
    assert 5.0 <= t <= 5.3
    pm.tick(t, 3.25, 3.2, 3.0)
    assert pm.state == 0  # above the low voltage again (motors off, no sag): back to battery
    t0 = t
    off = False
    while not off and t < t0 + 20:
        t += 0.1
        off = pm.tick(t, 2.9, 3.2, 3.0)
    assert off and pm.off and 5.0 <= t - t0 <= 5.5  # both timers ran from the drop below 3.0 V
    assert Onboard.booted(1.0).estimator.values(1.0)[0] == 1e4


def test_parse_fault_and_cli_usage_errors(capsys):
    assert parse_faults(["link_drop@10:cf03"]) == [FaultText("link_drop", 10.0, "cf03", {})]
    assert parse_faults(["packet_loss@2.5:rate=0.3,duration=2"]) == [
        FaultText("packet_loss", 2.5, None, {"rate": 0.3, "duration": 2.0})]
    with pytest.raises(UsageError, match="unknown kind 'explode'"):
        parse_faults(["explode@1"])
    with pytest.raises(UsageError, match="unknown kind 'estimate_freeze'"):  # a mission fault, not a link fault
        parse_faults(["estimate_freeze@1"])
    with pytest.raises(UsageError, match="expected kind@t"):
        parse_faults(["link_drop"])
    from cfflock.cli import main

    assert main(["vcf", "--host", "192.0.2.1"]) == 2
    assert "not loopback" in capsys.readouterr().err
    assert main(["vcf", "--fault", "close@1"]) == 2  # the old name is gone
    assert "unknown kind 'close'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="loopback"):
        VirtualFleet(1, 30000, host="192.0.2.1")


# ---------------------------------------------------------------------- end to end (subprocess + real cflib)
@pytest.fixture(scope="module")
def fleet9() -> Iterator:
    """One 9-drone fleet for the single-drone tests; each test uses its own drone."""
    proc, uris = spawn_fleet(9, extra_args=["--noise", "none"], env=cli_env())
    proc.uris = uris
    yield proc
    stop_fleet(proc)


@pytest.fixture()
def cache() -> Iterator[str]:
    with tempfile.TemporaryDirectory() as d:
        yield d


def takeoff(scf: SyncCrazyflie, proc, i: int, z: float = 1.0, duration: float = 1.0) -> None:
    scf.cf.high_level_commander.takeoff(z, duration)
    assert wait_until(lambda: abs(truth(proc)["pos"][i][2] - z) < 0.05, duration + 2.0)


@pytest.mark.slow
def test_swarm_of_nine_opens_in_parallel(fleet9, cache):
    """First on the module's fleet, so every drone still sits at its grid point."""
    swarm = Swarm(fleet9.uris, factory=CachedCfFactory(rw_cache=cache))
    done = threading.Event()
    t0 = time.monotonic()
    th = threading.Thread(target=lambda: (swarm.open_links(), done.set()), daemon=True)
    th.start()
    assert done.wait(10.0), "Swarm.open_links did not finish"
    opened_s = time.monotonic() - t0
    try:
        assert opened_s < 20.0  # a few tens of ms when idle: this only catches a hang
        pos = swarm.get_estimated_positions()
        grid = grid_starts(9)
        for k, uri in enumerate(fleet9.uris):
            assert abs(pos[uri].x - grid[k][0]) < 0.6 and abs(pos[uri].y - grid[k][1]) < 0.6
        assert all(truth(fleet9)["client"])
    finally:  # in parallel: cflib's close_link takes ~0.5 s each (its packet thread's poll)
        swarm.parallel_safe(lambda scf: scf.close_link())
        for k in range(9):  # close_link's zero thrust holds the streaming priority: start the others afresh
            reboot_remote(fleet9.base_port, k)


@pytest.mark.slow
def test_connect_tocs_log_rate_params_and_stop(fleet9, cache):
    t0 = time.monotonic()
    scf = connect(fleet9.uris[0], cache)
    connect_s = time.monotonic() - t0
    cf = scf.cf
    try:
        assert cf.platform.get_protocol_version() == 12
        assert cf.log.toc.get_element("stateEstimateZ", "z").ctype == "int16_t"
        assert cf.log.toc.get_element("supervisor", "info").ctype == "uint16_t"
        assert cf.param.get_value("loco.mode") == "0" and cf.param.get_value("stabilizer.estimator") == "2"
        assert connect_s < 20.0  # 30 ms when idle (docs/vcf.md): this only catches a hang

        lc = LogConfig("state", 20)  # 50 Hz
        for v in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw", "pm.vbat",
                  "supervisor.info"):
            lc.add_variable(v)
        got: list[tuple[float, int, dict]] = []
        lc.data_received_cb.add_callback(lambda ts, data, _: got.append((time.monotonic(), ts, data)))
        cf.log.add_config(lc)
        lc.start()
        assert wait_until(lambda: len(got) > 0, 2.0)
        time.sleep(2.0)
        window = [g for g in got if g[0] >= got[0][0] + 0.2 and g[0] < got[0][0] + 2.2]
        # the block runs at its period on the drone's clock (below); what a loaded machine delivers is a benchmark
        # figure (50.0 Hz when idle: docs/vcf.md)
        assert len(window) >= 20, f"{len(window) / 2:.1f} Hz delivered"
        ts = np.diff([g[1] for g in window])
        assert np.median(ts) == pytest.approx(20, abs=1)  # drone timestamps 20 ms apart
        _, _, sample = got[-1]
        start = grid_starts(9)[0]
        assert sample["stateEstimate.x"] == pytest.approx(start[0], abs=1e-6)  # --noise none
        assert 3.9 < sample["pm.vbat"] < 4.2 and sample["supervisor.info"] & (1 << 3)  # can fly

        # param write round trip: the update callback fires on the echo
        echoed = threading.Event()
        cf.param.add_update_callback(group="supervisor", name="tmblChckEn", cb=lambda n, v: echoed.set())
        cf.param.set_value("supervisor.tmblChckEn", 0)
        assert echoed.wait(2.0) and cf.param.get_value("supervisor.tmblChckEn") == "0"

        cf.param.set_value("stabilizer.stop", 1)
        assert wait_until(lambda: truth(fleet9)["locked"][0], 2.0)
        assert wait_until(lambda: got[-1][2]["supervisor.info"] & (1 << 6), 1.0)  # locked bit in the log
    finally:
        close_all([scf])


@pytest.mark.slow
def test_hl_then_stream_then_watchdog_level_out_and_lock(fleet9, cache):
    i = 1
    scf = connect(fleet9.uris[i], cache)
    cf = scf.cf
    try:
        x0, y0, _ = truth(fleet9)["pos"][i]
        takeoff(scf, fleet9, i, duration=0.6)
        cf.high_level_commander.go_to(x0 + 0.5, y0, 1.0, 0.0, 0.6)
        assert wait_until(lambda: abs(truth(fleet9)["pos"][i][0] - (x0 + 0.5)) < 0.05, 3.0)
        assert truth(fleet9)["mode"][i] == "HL"

        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            cf.commander.send_position_setpoint(x0, y0 + 0.4, 1.2, 0.0)
            time.sleep(0.05)
        t = truth(fleet9)
        assert t["mode"][i] == "STREAM"
        assert np.allclose(t["pos"][i], [x0, y0 + 0.4, 1.2], atol=0.1)
        t_stop = time.monotonic()
        time.sleep(0.3)
        assert truth(fleet9)["mode"][i] == "STREAM"
        assert wait_until(lambda: truth(fleet9)["mode"][i] == "LEVEL_OUT", 0.6)
        assert time.monotonic() - t_stop < 1.5  # 0.5 s on the drone; wall-clock margin for a loaded machine
        assert abs(truth(fleet9)["pos"][i][2] - 1.2) < 0.1  # z held while levelling out
        assert wait_until(lambda: truth(fleet9)["mode"][i] in ("FALLING", "LOCKED"), 2.0)
        assert time.monotonic() - t_stop > 1.9
        assert wait_until(lambda: truth(fleet9)["locked"][i], 2.0)
    finally:
        close_all([scf])


@pytest.mark.slow
def test_notify_stop_then_land_is_soft(fleet9, cache):
    i = 2
    scf = connect(fleet9.uris[i], cache)
    cf = scf.cf
    try:
        takeoff(scf, fleet9, i)
        x, y, _ = truth(fleet9)["pos"][i]
        for _ in range(10):
            cf.commander.send_position_setpoint(x, y, 1.0, 0.0)
            time.sleep(0.05)
        cf.commander.send_notify_setpoint_stop()
        cf.high_level_commander.land(0.0, 1.0)
        assert wait_until(lambda: truth(fleet9)["mode"][i] == "LANDED", 4.0)
        t = truth(fleet9)
        assert not t["locked"][i] and t["crashes"][i] == 0
    finally:
        close_all([scf])


@pytest.mark.slow
def test_supervisor_estop_latches(fleet9, cache):
    i = 3
    scf = connect(fleet9.uris[i], cache)
    cf = scf.cf
    try:
        takeoff(scf, fleet9, i)
        assert cf.supervisor.is_flying and not cf.supervisor.is_locked
        cf.supervisor.send_emergency_stop()
        assert wait_until(lambda: truth(fleet9)["locked"][i], 2.0)
        cf.high_level_commander.takeoff(1.0, 1.0)  # ignored: latched until reboot
        cf.commander.send_position_setpoint(0.0, 0.0, 1.0, 0.0)
        time.sleep(0.5)
        t = truth(fleet9)
        assert t["locked"][i] and t["pos"][i][2] == 0.0
        time.sleep(0.15)  # past the supervisor's 0.1 s property cache
        assert cf.supervisor.is_locked and not cf.supervisor.can_fly
    finally:
        close_all([scf])


@pytest.mark.slow
def test_estop_watchdog_trips_one_second_after_last_keepalive(fleet9, cache):
    i = 4
    scf = connect(fleet9.uris[i], cache)
    cf = scf.cf
    try:
        takeoff(scf, fleet9, i, duration=0.6)
        for _ in range(3):
            cf.supervisor.send_emergency_stop_watchdog()
            time.sleep(0.2)
        t_last = time.monotonic()
        cf.supervisor.send_emergency_stop_watchdog()
        time.sleep(0.7)
        assert truth(fleet9)["mode"][i] == "HL"  # HL flight alone keeps it up for < 1 s
        assert wait_until(lambda: truth(fleet9)["mode"][i] in ("FALLING", "LOCKED"), 1.0)
        assert 0.9 < time.monotonic() - t_last < 3.0  # not before its 1 s; a loaded machine is late, not early
        assert wait_until(lambda: truth(fleet9)["locked"][i], 2.0)
    finally:
        close_all([scf])


@pytest.mark.slow
def test_streaming_priority_lasts_after_close_link(fleet9, cache):
    """commander.c (firmware 2026.08): close_link's zero-thrust set-point holds the streaming priority for good;
    the next session's HL take-off is planned but not flown until a notify-setpoint-stop hands over to it."""
    i = 5
    scf = connect(fleet9.uris[i], cache)
    scf.close_link()  # on the ground: what a no-go preflight does
    scf = connect(fleet9.uris[i], cache)
    cf = scf.cf
    try:
        cf.high_level_commander.takeoff(0.8, 0.5)
        time.sleep(0.8)
        t = truth(fleet9)
        assert t["mode"][i] == "LANDED" and t["pos"][i][2] == 0.0, t["mode"][i]
        assert t["supervisor"][i] & (1 << 8) and not t["supervisor"][i] & (1 << 4)  # HL "active", not flying
        cf.commander.send_notify_setpoint_stop()  # relaxed: the planner's take-off drives the drone now
        assert wait_until(lambda: truth(fleet9)["pos"][i][2] > 0.4, 3.0)
        assert truth(fleet9)["mode"][i] == "HL"
    finally:
        close_all([scf])


@pytest.mark.slow
def test_firmware_replies_params_memory_supervisor_and_power_through_cflib(fleet9, cache):
    """The smaller firmware-2026.08 behaviours, seen through cflib: idle bits 0x20E, stabilizer.stop UINT8, the
    persistent (extended) parameters and the trajectory memory cflib discovers while connecting, the HL
    commander's result bytes (take-off only from an idle planner), the e-stop locked within a supervisor tick
    while still falling, pm.state low power after 5 s and the shutdown 5 s critically low."""
    from cflib.crazyflie.mem import MemoryElement

    i = 6
    scf = connect(fleet9.uris[i], cache)
    cf = scf.cf
    t_low = time.monotonic()
    cf.param.set_value("pm.lowVoltage", 4.5)  # the battery is "below" it from now: low power in 5 s
    try:
        assert cf.platform.get_protocol_version() == 12
        assert cf.param.toc.get_element_by_complete_name("stabilizer.stop").ctype == "uint8_t"
        assert cf.param.toc.get_element_by_complete_name("supervisor.tmblChckEn").is_persistent()
        assert not cf.param.toc.get_element_by_complete_name("loco.mode").is_persistent()
        states: list = []
        cf.param.persistent_get_state("pm.lowVoltage", lambda name, st: states.append(st))
        stored: list = []
        cf.param.persistent_store("supervisor.tmblChckEn", lambda name, ok: stored.append(ok))
        assert wait_until(lambda: states and stored, 2.0)
        assert states[0].default_value == pytest.approx(3.2) and not states[0].is_stored and stored == [True]
        (traj,) = cf.mem.get_mems(MemoryElement.TYPE_TRAJ)
        assert traj.size == crtp.MEM_TRAJ_SIZE

        replies: list[bytes] = []
        cf.add_port_callback(crtp.PORT_HL_COMMANDER, lambda pk: replies.append(bytes(pk.data)))
        lc = LogConfig("sup", 10)
        for v in ("stateEstimate.z", "supervisor.info", "pm.state"):
            lc.add_variable(v)
        got: list[tuple[float, dict]] = []
        lc.data_received_cb.add_callback(lambda ts, data, _: got.append((time.monotonic(), data)))
        cf.log.add_config(lc)
        lc.start()
        assert wait_until(lambda: got, 2.0) and got[-1][1]["supervisor.info"] == 0x20E
        cf.high_level_commander.takeoff(1.0, 1.0)
        assert wait_until(lambda: abs(truth(fleet9)["pos"][i][2] - 1.0) < 0.05, 3.0)
        cf.param.set_value("pm.criticalLowVoltage", 4.4)  # critically low too, ~2 s later: shutdown 5 s after
        t_crit = time.monotonic()
        cf.high_level_commander.takeoff(1.5, 1.0)  # the planner is not idle: refused
        assert wait_until(lambda: len(replies) >= 2, 1.0)
        assert replies[0][0] == crtp.HL_TAKEOFF2 and replies[0][3] == 0 and replies[1][3] == 1, replies
        t_stop = time.monotonic()
        cf.supervisor.send_emergency_stop()
        assert wait_until(lambda: any(d["supervisor.info"] & (1 << 6) for t, d in got if t > t_stop), 1.0)
        t_lock, d_lock = next((t, d) for t, d in got if t > t_stop and d["supervisor.info"] & (1 << 6))
        assert t_lock - t_stop < 0.3 and d_lock["stateEstimate.z"] > 0.3  # locked while still falling
        assert wait_until(lambda: any(d["pm.state"] == 3 for _, d in got), 6.0)
        t_pm = next(t for t, d in got if d["pm.state"] == 3)
        assert 4.9 < t_pm - t_low < 6.5
        assert wait_until(lambda: truth(fleet9)["link"][i] == "off", max(0.5, t_crit + 6.5 - time.monotonic()))
        assert time.monotonic() - t_crit > 4.9  # 5 s critically low, in low power
    finally:
        close_all([scf])
        reboot_remote(fleet9.base_port, i)


@pytest.mark.slow
def test_link_loss_deletes_the_log_blocks_and_a_dropped_link_stays_dropped(fleet9, cache):
    """log.c: the log blocks go 1 s after the last packet (not at once); cflib notices a closed peer
    (connection_lost) but never reopens the link, so data only flows again through a new connection that
    creates its blocks again; a silent peer cflib never notices at all (a freshness watchdog must)."""
    i = 7

    def logging(scf: SyncCrazyflie) -> list[float]:
        got: list[float] = []
        lc = LogConfig("z", 20)
        lc.add_variable("stateEstimate.z")
        lc.data_received_cb.add_callback(lambda ts, d, _: got.append(time.monotonic()))
        scf.cf.log.add_config(lc)
        lc.start()
        assert wait_until(lambda: got, 2.0)
        return got

    scf = connect(fleet9.uris[i], cache)
    lost = threading.Event()
    scf.cf.connection_lost.add_callback(lambda uri, msg: lost.set())
    got = logging(scf)
    try:
        t0 = time.monotonic()
        assert inject_remote(fleet9.base_port, i, "link_drop", duration=0.4) == {"ok": True}
        assert lost.wait(5.0), "connection_lost did not fire"  # within ~0.1 s when idle; a loaded machine is late
        t = truth(fleet9)
        if time.monotonic() < t0 + 0.35:  # the answer came while the link was still down (a loaded machine: later)
            assert t["link"][i] == "closed", t["link"]
        time.sleep(max(0.0, t0 + 0.6 - time.monotonic()))
        t = truth(fleet9)
        if time.monotonic() < t0 + 0.95:  # asked and answered before the blocks' 1 s is up: they must still be there
            assert t["link"][i] == "open" and t["blocks"][i], t["blocks"][i]  # back, blocks not yet dropped
        assert wait_until(lambda: not truth(fleet9)["blocks"][i], 5.0)  # 1 s without a packet: gone
        n = len(got)
        time.sleep(0.3)
        assert len(got) == n and not scf.cf.is_connected()  # cflib did not reopen it
    finally:
        close_all([scf])
    scf = connect(fleet9.uris[i], cache)  # the ground station reopens it: blocks must be created again
    try:
        assert not truth(fleet9)["blocks"][i]
        got = logging(scf)
        lost.clear()
        scf.cf.connection_lost.add_callback(lambda uri, msg: lost.set())
        t_silent = time.monotonic()
        assert inject_remote(fleet9.base_port, i, "silent_link", duration=1.5) == {"ok": True}
        time.sleep(0.2)
        n = len(got)
        time.sleep(1.1)
        if time.monotonic() < t_silent + 1.45:  # still inside the silence (a loaded machine may wake up after it)
            assert len(got) == n, "a silent drone sent log data"
        assert scf.is_link_open() and not lost.is_set()  # cflib never notices: needs a freshness watchdog
    finally:
        close_all([scf])


@pytest.mark.slow
def test_delay_drop_and_scheduled_faults_over_raw_udp():
    """Faults at the CRTP level, seen by a bare UDP client (in-process fleet: no rate is measured here)."""
    import socket

    base = free_base_port(2)
    with VirtualFleet(2, base) as vf, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(1.0)
        ping = crtp.ping(1.0)

        def rtt(port: int) -> float | None:
            t = time.monotonic()
            s.sendto(ping, ("127.0.0.1", port))
            try:
                assert s.recvfrom(64)[0] == ping
            except TimeoutError:
                return None
            return time.monotonic() - t

        assert rtt(base) < 0.1
        vf.inject(0, "latency_spike", magnitude=0.3, duration=1.0)
        time.sleep(0.05)
        assert 0.28 < rtt(base) < 0.5
        vf.inject(1, "packet_loss", rate=1.0)
        time.sleep(0.05)
        assert rtt(base + 1) is None
        s.sendto(crtp.null_packet(), ("127.0.0.1", base))  # null packet: scan_interfaces gets an answer
        assert s.recvfrom(64)[0] == bytes([0xFF])
        assert vf.truth()["link"] == ["open", "open"]

    proc, _ = spawn_fleet(2, extra_args=["--fault", "link_drop@0.3:cf02:duration=1"], env=cli_env())
    try:
        assert truth(proc)["link"] == ["open", "open"]
        assert wait_until(lambda: truth(proc)["link"][1] == "closed", 1.0)
        assert wait_until(lambda: truth(proc)["link"][1] == "open", 1.5)  # reopened after the duration
    finally:
        stop_fleet(proc)


def test_hover9_vcf_mission_is_hover9_with_udp_uris():
    """missions/hover9-vcf.yaml must track missions/hover9.yaml: only the name and the URIs differ."""
    from pathlib import Path

    import yaml

    root = Path(__file__).resolve().parents[1] / "missions"
    base, vcf = (yaml.safe_load((root / f).read_text()) for f in ("hover9.yaml", "hover9-vcf.yaml"))
    assert vcf["mission"]["name"] == "hover9-vcf"
    assert [d["uri"] for d in vcf["drones"]] == [f"udp://127.0.0.1:{19850 + i}" for i in range(9)]
    for m in (base, vcf):
        m["mission"].pop("name")
        for d in m["drones"]:
            d.pop("uri")
    assert vcf == base, "copy the change in missions/hover9.yaml into missions/hover9-vcf.yaml"
