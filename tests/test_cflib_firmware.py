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
from cfflock.radio.base import LinkState
from cfflock.radio.cflibradio import CflibRadio
from cfflock.sim.vcf.client import free_base_port, query_truth, spawn_fleet, stop_fleet

pytestmark = pytest.mark.slow
N = 6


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


def pump(radio: CflibRadio, seconds: float) -> None:
    """Poll as the flight loop does (the freshness watchdog and reconnects run in poll)."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        radio.poll()
        time.sleep(0.01)


def test_takeoff_after_a_session_closed_the_links_on_the_ground(session):
    radio, base = session["radio"], session["base"]
    radio.takeoff(0, 0.8, 1.0)
    pump(radio, 2.0)
    t = query_truth(base)
    assert t["mode"][0] == "HL" and abs(t["pos"][0][2] - 0.8) < 0.05, (t["mode"][0], t["pos"][0])
    radio.land(0, 0.0, 1.0)
    assert wait_for(lambda: query_truth(base)["mode"][0] == "LANDED", 3.0, 0.1)
    assert not np.any(query_truth(base)["crashes"])


@pytest.fixture(scope="module")
def brushless(tmp_path_factory):
    """One CF2.1 Brushless (CONFIG_MOTORS_REQUIRE_ARMING): its motors run only after an arming request."""
    tmp = tmp_path_factory.mktemp("bl")
    base = free_base_port(1)
    mpath = mission_file(tmp, base, keep=1)
    proc, _ = spawn_fleet(1, base, ["--mission", str(mpath), "--noise", "none", "--platform", "cf21bl"],
                          env=cli_env())
    mission = load_mission(mpath, overrides={"radio.cache_dir": str(tmp / "toc"), "radio.estimator_timeout_s": 4.0})
    radio = CflibRadio(mission, WallClock())
    links = radio.open(5.0)
    assert links[0].state is LinkState.UP, links
    yield {"radio": radio, "base": base}
    radio.close()
    stop_fleet(proc)


def test_preflight_arms_a_platform_that_needs_it_and_it_takes_off(brushless):
    radio, base = brushless["radio"], brushless["base"]
    assert query_truth(base)["supervisor"][0] == 0x201
    rep = radio.preflight_report(6.0)
    assert rep.go, rep.reason
    assert rep.drones[0].checks["arming"].value == "armed"
    assert query_truth(base)["supervisor"][0] == 0x20A  # armed, can fly; not auto-armed
    radio.takeoff(0, 0.8, 1.0)
    pump(radio, 2.0)
    t = query_truth(base)
    assert t["mode"][0] == "HL" and abs(t["pos"][0][2] - 0.8) < 0.05, t["mode"][0]
    radio.land(0, 0.0, 1.0)
    assert wait_for(lambda: query_truth(base)["mode"][0] == "LANDED", 3.0, 0.1)
