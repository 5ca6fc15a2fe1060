"""CflibRadio against the virtual Crazyflie's firmware-2026.08 behaviour (issue 11), through real cflib.

One fleet serves the module, reached the way a second `cfflock fly` reaches it: a first session opened every
link and closed it on the ground (cflib's close_link sends a zero-thrust set-point whose streaming priority
lasts), then the session under test opens them again. Each test flies its own drone. No mock of cflib.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import cli_env
from test_cflibradio import mission_file, wait_for

from cfflock.clock import WallClock
from cfflock.mission import load_mission
from cfflock.radio.base import HL_CMD_TAKEOFF2, HL_OK, LinkState, takeoff_status
from cfflock.radio.cflibradio import CflibRadio
from cfflock.sim.fleet import SimFleet
from cfflock.sim.llc import LLC_MODELS
from cfflock.sim.vcf.client import free_base_port, inject_remote, query_truth, spawn_fleet, stop_fleet
from cfflock.sim.vcf.server import VirtualFleet

pytestmark = pytest.mark.slow
N = 8
DROPOUTS = (0.3, 1.0, 2.5)  # s; drones 1-3 without the keep-alive, 4-6 with it


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fw")
    base = free_base_port(N)
    mpath = mission_file(tmp, base, keep=N)
    proc, _ = spawn_fleet(N, base, ["--mission", str(mpath), "--noise", "none"], env=cli_env())
    mission = load_mission(mpath, overrides={"radio.cache_dir": str(tmp / "toc")})
    clock = WallClock()
    first = CflibRadio(mission, clock)
    links = first.open(5.0)
    assert all(info.state is LinkState.UP for info in links.values()), links
    first.close()  # the previous session ends on the ground
    radio = CflibRadio(mission, clock)
    links = radio.open(5.0)
    assert all(info.state is LinkState.UP for info in links.values()), links
    yield {"radio": radio, "base": base, "mission": mission, "tmp": tmp}
    radio.close()
    stop_fleet(proc)


def pump_estimates(radio: CflibRadio, seconds: float) -> list:
    out, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        out += radio.poll()
        time.sleep(0.01)
    return out


def pump(radio: CflibRadio, seconds: float) -> None:
    """Poll as the flight loop does (the freshness watchdog and reconnects run in poll)."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        radio.poll()
        time.sleep(0.01)


def test_takeoff_after_a_session_closed_the_links_on_the_ground(session):
    radio, base = session["radio"], session["base"]
    radio.takeoff(0, 0.8, 1.0)
    ests = pump_estimates(radio, 2.0)
    t = query_truth(base)
    assert t["mode"][0] == "HL" and abs(t["pos"][0][2] - 0.8) < 0.05, (t["mode"][0], t["pos"][0])
    last = [e for e in ests if e.drone == 0][-1]  # what the flight loop confirms a take-off with
    assert takeoff_status(float(last.pos[2]), last.supervisor, 0.8, radio.hl_reply(0)[1]) == (True, "")
    assert radio.hl_reply(0)[:2] == (HL_CMD_TAKEOFF2, HL_OK)
    radio.land(0, 0.0, 1.0)
    assert wait_for(lambda: query_truth(base)["mode"][0] == "LANDED", 3.0, 0.1)
    assert not np.any(query_truth(base)["crashes"])


def stream_until(radio: CflibRadio, targets: dict[int, np.ndarray], keepalive: set[int], t_end: float,
                 watch=None) -> None:
    """The flight loop's part: poll, stream each target at 20 Hz, keep-alives at 10 Hz; `watch()` every tick."""
    k = 0
    while time.monotonic() < t_end:
        radio.poll()
        for i, xyz in targets.items():
            radio.send_position(i, xyz, 0.0)
            if i in keepalive and k % 2 == 0:
                radio.keepalive(i)
        if watch is not None:
            watch()
        k += 1
        time.sleep(0.05)


def test_dropouts_with_and_without_the_keepalive(session):
    """A link_drop (cflib: connection_lost, as after 100 unanswered radio packets) of 0.3, 1 and 2.5 s on six
    streaming drones at once. The link must come back, data flow again and the others stay UP; what the
    drone does follows the firmware (docs/hardware.md): the commander watchdog levels out after 0.5 s and
    cuts the motors after 2 s; with the keep-alive armed the e-stop watchdog cuts them 1 s after the last one."""
    radio, base, mission = session["radio"], session["base"], session["mission"]
    drones = list(range(1, 7))
    hover = {i: np.array([*mission.drones[i].spawn[:2], 0.8]) for i in drones}
    keepalive = {4, 5, 6}
    stream_until(radio, hover, keepalive, time.monotonic() + 1.7)
    assert all(abs(query_truth(base)["pos"][i][2] - 0.8) < 0.1 for i in drones)
    t_drop = time.monotonic()
    for k, i in enumerate(drones):
        inject_remote(base, i, "link_drop", duration=DROPOUTS[k % 3])
    lost_at: dict[int, float] = {}
    up_at: dict[int, float] = {}
    others_up = []

    def watch() -> None:
        now = time.monotonic()
        for i in drones:
            st = radio.link(i).state
            if st is LinkState.LOST and i not in lost_at:
                lost_at[i] = now
            if st is LinkState.UP and i in lost_at and i not in up_at:
                up_at[i] = now
        others_up.append(radio.link(0).state is LinkState.UP and radio.link(7).state is LinkState.UP)

    stream_until(radio, hover, keepalive, t_drop + max(DROPOUTS) + 1.6, watch)
    t = query_truth(base)
    session["dropouts"] = {i: {"dropout_s": DROPOUTS[k % 3], "keepalive": i in keepalive,
                               "lost_after_s": lost_at.get(i, np.inf) - t_drop,
                               "reconnect_s": up_at.get(i, np.inf) - t_drop - DROPOUTS[k % 3],
                               "mode": t["mode"][i], "locked": t["locked"][i]} for k, i in enumerate(drones)}
    print("dropouts:", {i: {k: (round(v, 2) if isinstance(v, float) else v) for k, v in r.items()}
                        for i, r in session["dropouts"].items()})
    assert set(lost_at) == set(drones), lost_at
    assert set(up_at) == set(drones), (session["dropouts"], [radio.link(i).detail for i in drones])
    assert all(r["reconnect_s"] < 1.5 for r in session["dropouts"].values()), session["dropouts"]
    assert all(others_up)
    fresh = {e.drone for e in pump_estimates(radio, 0.3)}
    assert set(drones) <= fresh  # data flows again on every reopened link
    outcome = {i: (t["mode"][i] in ("STREAM", "LEVEL_OUT") and not t["locked"][i]) for i in drones}
    assert outcome == {1: True, 2: True, 3: False, 4: True, 5: False, 6: False}, session["dropouts"]
    for i in (1, 2, 4):
        radio.notify_setpoint_stop(i)
        radio.land(i, 0.0, 1.0)


def test_silent_link_past_the_firmwares_link_timeout_is_reopened(session):
    radio, base = session["radio"], session["base"]
    i = 7
    inject_remote(base, i, "silent_link", duration=0.3)  # shorter than the firmware's 1 s: nothing is lost
    assert wait_for(lambda: query_truth(base)["link"][i] == "silent", 0.3, 0.02)
    pump_estimates(radio, 0.4)
    assert any(e.drone == i for e in pump_estimates(radio, 0.3)) and radio.link(i).state is LinkState.UP
    assert radio.stats()[session["mission"].drones[i].id]["reconnects"] == 0
    t0 = time.monotonic()
    inject_remote(base, i, "silent_link", duration=1.6)  # the firmware drops the blocks after 1 s
    assert wait_for(lambda: (radio.poll(), radio.link(i).state is LinkState.LOST)[1], 2.0, 0.02)
    assert wait_for(lambda: (radio.poll(), radio.link(i).state is LinkState.UP)[1], 4.0, 0.02)
    assert time.monotonic() - t0 < 1.6 + 4.0  # reopened soon after the gap (wide: a loaded machine is slow)
    assert any(e.drone == i for e in pump_estimates(radio, 0.5))
    assert query_truth(base)["blocks"][i]  # created again


@pytest.fixture(scope="module")
def brushless(tmp_path_factory):
    """One CF2.1 Brushless (CONFIG_MOTORS_REQUIRE_ARMING): its motors run only after an arming request. In this
    process (no rate is measured), so no second fleet process starts."""
    tmp = tmp_path_factory.mktemp("bl")
    base = free_base_port(1)
    mpath = mission_file(tmp, base, keep=1)
    mission = load_mission(mpath, overrides={"radio.cache_dir": str(tmp / "toc"), "radio.estimator_timeout_s": 4.0})
    fleet = SimFleet(np.array([mission.drones[0].spawn]), LLC_MODELS["A"].without_noise(), np.random.default_rng(0))
    with VirtualFleet(1, base, fleet=fleet, names=["cf01"], platform="cf21bl"):
        radio = CflibRadio(mission, WallClock())
        links = radio.open(5.0)
        assert links[0].state is LinkState.UP, links
        yield {"radio": radio, "base": base}
        radio.close()


def test_preflight_arms_a_platform_that_needs_it_and_it_takes_off(brushless):
    radio, base = brushless["radio"], brushless["base"]
    assert query_truth(base)["supervisor"][0] == 0x201
    rep = radio.preflight_report(6.0)
    assert rep.go, rep.reason
    assert rep.drones[0].checks["arming"].value == "armed"
    assert query_truth(base)["supervisor"][0] == 0x20A  # armed, can fly; not auto-armed
    radio.takeoff(0, 0.8, 0.8)
    assert wait_for(lambda: (radio.poll(), abs(query_truth(base)["pos"][0][2] - 0.8) < 0.05)[1], 3.0, 0.05)
    assert query_truth(base)["mode"][0] == "HL"
    radio.land(0, 0.0, 0.8)
    assert wait_for(lambda: query_truth(base)["mode"][0] == "LANDED", 3.0, 0.1)
