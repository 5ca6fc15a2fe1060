"""Issue 20, item 5: the controller is a guest. A plug-in that exits, raises KeyboardInterrupt, hangs, is slow
or writes into what it is handed lands the flock (judged on the mock's ground truth), never the ground
station; a constructor that raises is a user mistake (one line, exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from cfflock.cli import main
from cfflock.clock import WallClock
from cfflock.flight.guest import GuestController
from cfflock.flight.observers import Observer
from cfflock.flight.session import RunOptions, wire
from cfflock.mission import load_mission
from cfflock.sim.fleet import DroneMode

ROOT = Path(__file__).resolve().parents[1]
HOVER9 = ROOT / "missions" / "hover9.yaml"
#: a real-time flight of a few seconds: take off, flock, land (the guest's deadline is wall-clock time)
QUICK = [{"t": 0.0, "action": "takeoff", "height": 1.0, "duration": 1.0},
         {"t": 1.5, "action": "enable_controller"},
         {"t": 1.5, "action": "set_target", "target": [0.0, 0.0, 1.2]},
         {"t": 6.0, "action": "land", "duration": 1.0}]

PLUGIN = textwrap.dedent('''
    import sys
    import time

    from cfflock.controller import BaseController


    class Exits(BaseController):
        def step(self, obs):
            if obs.t > 2.0:
                sys.exit(3)
            return obs.own()


    class Interrupts(BaseController):
        def step(self, obs):
            if obs.t > 2.0:
                raise KeyboardInterrupt
            return obs.own()


    class Hangs(BaseController):
        def step(self, obs):
            while obs.t > 2.0:
                time.sleep(0.01)
            return obs.own()


    class Slow(BaseController):
        def step(self, obs):
            time.sleep(0.27)
            return obs.own()


    class Writes(BaseController):
        def step(self, obs):
            out = obs.own().copy()
            obs.views[:, 2] += 100.0  # would fake every estimate the fleet logs and judges, if it could
            obs.obstacles[:, 2] = 0.0
            return out


    class BadInit(BaseController):
        def __init__(self, params, n):
            raise RuntimeError("no licence file")
''')


@pytest.fixture
def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "cfflock_guest_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("cfflock_guest_plugin", None)


class Truth(Observer):
    """The fastest true descent of any drone (a fall passes 2.5 m/s) and the last tick's modes."""

    def __init__(self) -> None:
        self.prev: tuple[float, np.ndarray] | None = None
        self.fall = 0.0

    def on_tick(self, rec) -> None:
        z = np.maximum(rec.truth[:, 2], 0.05)
        if self.prev is not None and rec.t - self.prev[0] >= 0.1:
            self.fall = max(self.fall, float(((self.prev[1] - z) / (rec.t - self.prev[0])).max()))
            self.prev = (rec.t, z)
        elif self.prev is None:
            self.prev = (rec.t, z)


def _mission(tmp: Path, controller: str, **cfg: float) -> Path:
    """hover9 flown by a plug-in of PLUGIN (its own preset and parameters), with `controller.<key>: value`."""
    text = HOVER9.read_text()
    block = text[text.index("controller:\n"):text.index("  rate_hz:")]
    keys = "".join(f"  {k}: {v}\n" for k, v in cfg.items())
    out = tmp / f"hover9-{controller}.yaml"
    out.write_text(text.replace(block, f"controller:\n  type: cfflock_guest_plugin:{controller}\n{keys}"))
    return out


def _fly(plugin: Path, controller: str, *, realtime: bool, **cfg: float):
    m = load_mission(_mission(plugin, controller, **cfg), overrides={"timeline": QUICK})
    spy = Truth()
    run = wire(m, RunOptions(mode="mock" if realtime else "sim", log_dir=None, observers=[spy],
                             clock=WallClock() if realtime else None))
    res = run.loop.run()
    run.radio.close()
    return res, spy, [DroneMode(int(x)).name for x in run.radio.fleet.mode]


@pytest.mark.parametrize("name, why", [("Exits", "SystemExit: 3"), ("Interrupts", "KeyboardInterrupt: ")])
def test_a_plugin_that_exits_or_interrupts_lands_the_flock(plugin, name, why):
    res, spy, modes = _fly(plugin, name, realtime=False)
    assert res.outcome == "aborted" and res.reason == f"exception: controller raised {why}", res.reason
    assert modes == ["LANDED"] * 9 and spy.fall < 2.5  # truth: every drone landed, none fell
    assert res.final_states == ["landed"] * 9


def test_sim_exits_with_the_verdicts_code_not_the_plugins(plugin, capsys):
    rc = main(["sim", str(_mission(plugin, "Exits")), "--no-log", "--json", "--allow-code",
               "--set", "timeline=" + json.dumps(QUICK)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and out["outcome"] == "aborted" and out["final_states"] == ["landed"] * 9


@pytest.mark.slow
def test_a_step_that_never_returns_lands_the_flock_on_a_wall_clock(plugin):
    t0 = time.monotonic()
    res, spy, modes = _fly(plugin, "Hangs", realtime=True, hang_s=1.0)
    assert time.monotonic() - t0 < 30.0  # the loop never waited on the hung step
    hold = [e for e in res.events if e["kind"] == "controller" and e["action"] == "hold"]
    land = [e for e in res.events if e["kind"] == "controller" and e["action"] == "land_all"]
    assert hold and land and "has not returned for" in land[0]["reason"], res.events
    assert land[0]["t"] - hold[0]["t"] >= 0.9  # held for hang_s, then landed
    assert res.outcome == "aborted" and modes == ["LANDED"] * 9 and spy.fall < 2.5


@pytest.mark.slow
def test_a_controller_that_keeps_missing_its_rate_lands_the_flock(plugin):
    res, spy, modes = _fly(plugin, "Slow", realtime=True)
    land = [e for e in res.events if e["kind"] == "controller" and e["action"] == "land_all"]
    assert land and "controller missed" in land[0]["reason"], res.events
    # the loop kept its rate: blocking 0.27 s steps would miss 80 % of the 20 Hz ticks (3.6 Hz); a margin for a
    # loaded machine
    assert res.missed_ticks < 0.6 * res.ticks
    assert res.outcome == "aborted" and modes == ["LANDED"] * 9 and spy.fall < 2.5


def test_a_controller_cannot_write_into_the_fleets_arrays(plugin):
    seen = []

    class Heights(Observer):
        def on_tick(self, rec):
            if rec.t > 2.0 and rec.members.any():
                seen.append(float(np.abs(rec.est[:, 2] - rec.truth[:, 2]).max()))

    m = load_mission(_mission(plugin, "Writes"), overrides={"timeline": QUICK})
    run = wire(m, RunOptions(mode="sim", log_dir=None, observers=[Heights()]))
    res = run.loop.run()
    assert res.outcome == "completed" and res.final_states == ["landed"] * 9, res.reason
    assert seen and max(seen) < 1.0  # the fleet's estimates stayed the drones' (LPS noise), never +100 m


def test_every_array_a_step_gets_is_a_copy():
    seen = []

    def ctl(t, idx, views, target, obstacles):
        seen.append((idx, views, target, obstacles))
        return views.copy()

    g = GuestController(ctl, wait_s=5.0, hang_s=5.0, rate_hz=20.0)
    est = np.zeros((3, 3))
    res = g.step(0.0, np.arange(3), est, np.ones(3), np.zeros((1, 3)))
    g.close()
    assert res.setpoints is not None and res.setpoints.shape == (3, 3)
    idx, views, _, _ = seen[0]
    assert not np.shares_memory(views, est) and (views == est).all()


def test_a_late_answer_holds_and_is_dropped():
    """Unit: no answer within wait_s is a hold (None); its late answer is not used by the next step."""
    calls = []

    def ctl(t, idx, views, target, obstacles):
        calls.append(t)
        if t == 0.0:
            time.sleep(0.3)
        return np.full((len(idx), 3), t)

    g = GuestController(ctl, wait_s=0.05, hang_s=5.0, rate_hz=20.0)
    a = g.step(0.0, np.arange(2), np.zeros((2, 3)), None, np.zeros((0, 3)))
    assert a.setpoints is None and a.land is None and a.note and "holding" in a.note
    time.sleep(0.4)  # the first answer arrives late
    b = g.step(1.0, np.arange(2), np.zeros((2, 3)), None, np.zeros((0, 3)))
    g.close()
    assert b.setpoints is not None and (b.setpoints == 1.0).all() and calls == [0.0, 1.0]


def test_a_constructor_that_raises_is_one_line_and_exit_2(plugin, capsys):
    rc = main(["sim", str(_mission(plugin, "BadInit")), "--no-log", "--allow-code"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "Traceback" not in err[0]
    assert err[0] == ("cfflock: error: controller 'cfflock_guest_plugin:BadInit': its constructor raised "
                      "RuntimeError: no licence file")


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_and_sigterm_work_while_a_step_hangs(plugin, tmp_path, sig):
    """A real process: the hung step blocks nothing, the signal lands the flock, the log is complete."""
    import signal

    mission = _mission(plugin, "Hangs", hang_s=60)
    logs = tmp_path / "logs"
    env = {**__import__("os").environ, "PYTHONPATH": str(plugin)}
    proc = subprocess.Popen([sys.executable, "-m", "cfflock.cli", "fly", str(mission), "--mock", "--no-dashboard",
                             "--allow-code", "--log-dir", str(logs), "--set", "timeline=" + json.dumps(QUICK)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:  # the go/no-go table ends as the take-off starts
        if proc.stdout.readline().startswith("└"):
            break
    time.sleep(3.0)  # mission time ~3 s: the step hangs since 2 s, the land event is at 6 s
    assert proc.poll() is None
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    from cfflock.log.reader import summarize

    (log,) = list(logs.glob("*.mcap"))
    s = summarize(log)
    assert s["log_complete"] and s["final_states"] == ["landed"] * 9, s
    assert s["reason"].startswith("operator abort")
