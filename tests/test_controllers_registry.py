"""Bring your own controller: the registry (built-ins, entry points, module:Name, file.py:Name), the mission's
one-line errors for controller.type/preset/params, the harness around a controller, and the log's naming."""

from __future__ import annotations

import json
import os
import re
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import MISSIONS, ROOT, cli_env, run_cli

from cfflock import controllers_registry as registry
from cfflock.cli import main
from cfflock.controller import PFC, SPC, OlfatiSaber, Reynolds, controller_batch
from cfflock.errors import MissionError
from cfflock.flight.control import RegisteredController, mission_controller
from cfflock.flight.session import RunOptions, run_mission
from cfflock.lab.bench import SHORT_TIMELINE

OBS0 = MISSIONS / "paper_obs0.yaml"
OBS3 = MISSIONS / "paper_obs3.yaml"
SHORT = {"timeline": SHORT_TIMELINE}

#: the docs' example controller (docs/controllers.md), run as a user would: from a file
DOC = (ROOT / "docs" / "controllers.md").read_text()
EXAMPLE = re.search(r"```python\n(# my_controller\.py.*?)```", DOC, re.S)

PLUGIN = textwrap.dedent('''
    from dataclasses import dataclass

    import numpy as np

    from cfflock.controller import BaseController


    @dataclass(frozen=True)
    class Params:
        gain: float = 0.5
        hover: bool = False


    class Towards(BaseController):
        """Each drone a fraction `gain` of the way to the target."""

        Params = Params
        param_limits = {"gain": (0.0, 1.0)}

        def step(self, obs):
            own = obs.own()
            if self.params.hover or obs.target is None:
                return own
            return own + self.params.gain * (obs.target - own)


    class Broken(BaseController):
        def step(self, obs):
            return np.zeros(3)


    not_a_class = 3
''')


def load(path=OBS0, **kw):
    from cfflock.mission import load_mission

    overrides = kw.pop("overrides", {})
    return load_mission(path, overrides={**SHORT, **overrides}, **kw)


@pytest.fixture
def plugin_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "cfflock_demo_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("cfflock_demo_plugin", None)


def _dist(root: Path, name: str, entries: str) -> None:
    """An installed distribution as importlib.metadata finds it: a .dist-info directory on sys.path."""
    info = root / f"{name.replace('-', '_')}-0.3.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.3\n")
    (info / "entry_points.txt").write_text(f"[{registry.GROUP}]\n{entries}\n")


# ----------------------------------------------------------------------------- the registry
def test_builtins() -> None:
    assert {n: registry.lookup(n).cls for n in ("spc", "pfc", "reynolds", "olfati")} == {
        "spc": SPC, "pfc": PFC, "reynolds": Reynolds, "olfati": OlfatiSaber}
    assert registry.lookup("olfati").source == "builtin"
    assert list(registry.available())[:4] == ["spc", "pfc", "reynolds", "olfati"]
    with pytest.raises(ValueError, match="unknown controller 'mpc'; expected 'spc', 'pfc', 'reynolds'"):
        registry.lookup("mpc")


def test_module_and_file_specs(plugin_dir: Path) -> None:
    e = registry.lookup("cfflock_demo_plugin:Towards")
    assert e.cls.__name__ == "Towards" and e.source.startswith("module ") and "cfflock_demo_plugin.py" in e.source
    f = registry.lookup(f"{plugin_dir / 'cfflock_demo_plugin.py'}:Towards")
    assert f.cls.__name__ == "Towards" and f.cls is not e.cls  # its own module, loaded once per path
    assert registry.lookup(f"{plugin_dir / 'cfflock_demo_plugin.py'}:Towards").cls is f.cls
    for spec, msg in (("cfflock_demo_plugin:Nope", "cannot be loaded: AttributeError"),
                      ("cfflock_demo_plugin:not_a_class", "not a class with a step"),
                      ("no_such_module_xyz:Name", "ModuleNotFoundError"),
                      ("missing/file.py:Name", "no file"),
                      ("a b:Name", "neither a module name nor a .py file")):
        with pytest.raises(ValueError, match=msg):
            registry.lookup(spec)


def test_entry_points(tmp_path: Path, plugin_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _dist(tmp_path, "cfflock-demo", "towards = cfflock_demo_plugin:Towards\nspc = cfflock_demo_plugin:Towards")
    _dist(tmp_path, "cfflock", "olfati = cfflock.controller:OlfatiSaber")  # cfflock's own pyproject declaration
    monkeypatch.syspath_prepend(str(tmp_path))
    e = registry.lookup("towards")
    assert e.cls.__name__ == "Towards" and e.source == "entry point cfflock-demo 0.3"
    assert registry.lookup("spc").cls is SPC  # built-in names are reserved
    avail = registry.available()
    assert avail["towards"].startswith("entry point cfflock_demo_plugin:Towards") and "spc (ignored)" in avail
    assert "olfati (ignored)" not in avail and avail["olfati"] == "builtin"
    assert "'towards'" in registry.describe()


def test_two_distributions_claiming_one_name(tmp_path: Path, plugin_dir: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    _dist(tmp_path, "demo-one", "towards = cfflock_demo_plugin:Towards")
    _dist(tmp_path, "demo-two", "towards = cfflock_demo_plugin:Broken")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ValueError, match="registered twice"):
        registry.lookup("towards")


# ----------------------------------------------------------------------------- missions
def test_mission_params_for_each_controller() -> None:
    m = load(controller="reynolds", overrides={"controller.params.w_sep": 0.4})
    assert m.controller_class is Reynolds and m.params.w_sep == 0.4 and m.controller_preset is None
    assert m.thresholds.dist_thr == pytest.approx(0.20)  # the same thresholds for every controller
    s = load(llc="B")
    assert s.controller_class is SPC and s.controller_preset == "B" and s.params.n_star == 3


@pytest.mark.parametrize(("overrides", "fragments"), [
    ({"controller.type": "reynolds", "controller.params.eps": 0.1},
     ["--set controller.params.eps", "unknown controller parameter 'eps' for reynolds", "w_sep"]),
    ({"controller.type": "reynolds", "controller.params.w_sep": "strong"}, ["w_sep: expected a number"]),
    ({"controller.type": "olfati", "controller.params.c1_alpha": 1e9}, ["c1_alpha: expected a number from 0 to"]),
    ({"controller.type": "olfati", "controller.params.a": 9.0}, ["controller.params", "a must be <= b"]),
    ({"controller.type": "reynolds", "controller.preset": "A"}, ["controller.preset", "expected 'auto'"]),
    ({"controller.type": "spc", "controller.preset": "C"}, ["controller.preset", "'A', 'B', 'hardware' or 'auto'"]),
    ({"controller.type": "no.such.module:Thing"}, ["controller.type", "ModuleNotFoundError"]),
])
def test_mission_errors_are_one_line(overrides: dict, fragments: list[str]) -> None:
    with pytest.raises(MissionError) as exc:
        load(overrides=overrides)
    msg = str(exc.value)
    assert "\n" not in msg and all(f in msg for f in fragments), msg


def test_a_bad_param_in_the_file_names_its_line(tmp_path: Path) -> None:
    text = OBS0.read_text().replace("  type: spc                   # or pfc", "  type: reynolds\n  params: {r_sep: -1}")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    from cfflock.mission import load_mission

    with pytest.raises(MissionError, match=r"bad\.yaml:\d+: controller\.params: r_sep: expected a number from 0"):
        load_mission(bad)


# ----------------------------------------------------------------------------- the harness
def test_spc_through_the_harness_is_the_batched_call() -> None:
    m = load(drones=9)
    ctl = mission_controller(m)
    rng = np.random.default_rng(3)
    views = np.array([d.hover for d in m.drones])[None] + rng.normal(0, 0.1, (9, 9, 3))
    target = np.array([0.0, 4.0, 2.0])
    got = ctl(10.0, np.arange(9), views, target, m.obstacles)
    want = controller_batch("spc", views, target, m.obstacles, m.params)
    assert np.array_equal(got, want)
    assert isinstance(ctl, RegisteredController) and ctl.velocities is None  # SPC asks for no velocities


def test_harness_time_step_velocities_and_shape_check(plugin_dir: Path) -> None:
    m = load(controller="reynolds")
    ctl = RegisteredController(m)
    seen = []
    step = ctl.ctl.step
    ctl.ctl.step = lambda obs: seen.append(obs) or step(obs)
    P = np.array([d.hover for d in m.drones])
    idx = np.arange(m.n)
    ctl(5.0, idx, P, np.zeros(3) + [0, 0, 2], m.obstacles)
    ctl(5.1, idx[:4], P[:4], np.zeros(3) + [0, 0, 2], m.obstacles)
    assert seen[0].dt == pytest.approx(1 / m.rate_hz) and seen[1].dt == pytest.approx(0.1)
    assert seen[1].velocities.shape == (4, 3) and np.isfinite(seen[1].velocities).all()
    broken = load(controller="cfflock_demo_plugin:Broken")
    from cfflock.flight.guest import GuestController  # the loop's side of a step: the shape is checked there

    guest = GuestController(RegisteredController(broken), wait_s=30.0, hang_s=30.0, rate_hz=m.rate_hz)
    res = guest.step(5.0, idx, P, np.array([0, 0, 2.0]), m.obstacles)
    assert res.setpoints is None and res.cause == "exception"
    assert "cfflock_demo_plugin:Broken returned set-points of shape (3,), expected (9, 3)" in res.land
    guest.close()


def test_a_broken_controller_lands_the_flock(plugin_dir: Path) -> None:
    res = run_mission(load(controller="cfflock_demo_plugin:Broken", drones=4), RunOptions(log_dir=None))
    assert res.outcome == "aborted" and "returned set-points of shape (3,), expected (4, 3)" in res.reason
    assert res.events[0]["action"] == "land_all" and res.to_json()["final_states"] == ["landed"] * 4


@pytest.mark.parametrize("name", ["reynolds", "olfati"])
def test_baselines_fly_deterministically(name: str) -> None:
    a = run_mission(load(controller=name, drones=4, seed=7, path=OBS3), RunOptions(log_dir=None)).to_json()
    b = run_mission(load(controller=name, drones=4, seed=7, path=OBS3), RunOptions(log_dir=None)).to_json()
    machine = ("wall_time_s", "realtime_factor", "lateness_p50", "lateness_p99", "late_ticks")
    assert a["outcome"] == "completed", a["reason"]
    assert {k: v for k, v in a.items() if k not in machine} == {k: v for k, v in b.items() if k not in machine}


def test_summary_names_the_controller_and_its_params(plugin_dir: Path) -> None:
    s = load(controller="reynolds", overrides={"controller.params.w_ali": 3.0}).summary_dict()
    assert s["controller"] == "reynolds" and s["controller_source"] == "builtin"
    assert s["controller_params"]["w_ali"] == 3.0 and s["controller_preset"] is None
    p = load(controller="cfflock_demo_plugin:Towards", overrides={"controller.params.gain": 0.25}).summary_dict()
    assert p["controller"] == "cfflock_demo_plugin:Towards" and p["controller_params"] == {"gain": 0.25,
                                                                                           "hover": False}
    assert p["controller_source"].startswith("module ")
    spc = load().summary_dict()
    assert spc["controller_preset"] == "A" and spc["controller_params"]["n_star"] == 5


# ----------------------------------------------------------------------------- the documented example and the CLI
def test_the_documented_controller_is_short_and_flies(tmp_path: Path) -> None:
    assert EXAMPLE is not None, "docs/controllers.md lost its example"
    code = EXAMPLE.group(1)
    assert len(code.strip().splitlines()) <= 30
    path = tmp_path / "my_controller.py"
    path.write_text(code)
    res = run_mission(load(controller=f"{path}:Follow", drones=4, path=OBS3), RunOptions(log_dir=None)).to_json()
    assert res["outcome"] == "completed" and res["min_dist_min"] > 0.2, res


@pytest.mark.slow
def test_cli_sim_with_a_file_and_with_an_entry_point(tmp_path: Path) -> None:
    (tmp_path / "demo_ctl.py").write_text(PLUGIN)
    _dist(tmp_path, "cfflock-demo", "towards = demo_ctl:Towards")
    short = json.dumps(SHORT_TIMELINE)
    p = run_cli("sim", str(OBS0), "--drones", "4", "--controller", f"{tmp_path / 'demo_ctl.py'}:Towards",
                "--set", f"timeline={short}", "--json", "--no-log")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["outcome"] == "completed"
    env = cli_env()
    env["PYTHONPATH"] = os.pathsep.join([env["PYTHONPATH"], str(tmp_path)])
    q = run_cli("sim", str(OBS0), "--drones", "4", "--controller", "towards", "--set", f"timeline={short}",
                "--set", "controller.params.gain=0.3", "--json", "--no-log", env=env)
    assert q.returncode == 0, q.stderr
    bad = run_cli("sim", str(OBS0), "--controller", "towardz", env=env)
    assert bad.returncode == 2 and "'towards'" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------------ code a mission names
def test_a_mission_file_runs_no_code_unless_the_user_says_so(tmp_path, capsys, monkeypatch):
    """Issue 26: `controller.type: file.py:Name` imports (runs) that file. check validates the name without
    importing it; sim refuses it in one line (exit 2); --allow-code, or the user naming it with --controller,
    imports it. Built-ins and installed entry points need nothing."""
    marker = tmp_path / "ran"
    plugin = tmp_path / "marks.py"
    plugin.write_text(f"import pathlib\npathlib.Path({str(marker)!r}).write_text('x')\n"
                      "from cfflock.controller import SPC\n\nclass Mine(SPC):\n    pass\n")
    mission = tmp_path / "m.yaml"
    mission.write_text(OBS0.read_text().replace("type: spc", f"type: {plugin}:Mine", 1))
    assert f"type: {plugin}:Mine" in mission.read_text()
    monkeypatch.delenv("COLUMNS", raising=False)
    short = ["--set", "timeline=" + json.dumps(SHORT_TIMELINE), "--no-log", "--drones", "4"]

    assert main(["check", str(mission)]) == 0
    assert f"not imported: file {plugin}" in capsys.readouterr().out and not marker.exists()
    assert main(["sim", str(mission), *short]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is code that the mission file names" in err[0] and "--allow-code" in err[0], err
    assert err[0].startswith(f"cfflock: error: {mission}:") and not marker.exists()
    assert main(["check", str(mission.with_name("nope.yaml"))]) == 2  # (the file's own errors are unchanged)
    capsys.readouterr()
    missing = tmp_path / "gone.yaml"
    missing.write_text(OBS0.read_text().replace("type: spc", "type: gone.py:Mine", 1))
    assert main(["check", str(missing)]) == 2 and "no file 'gone.py'" in capsys.readouterr().err
    assert main(["sim", str(mission), *short, "--allow-code"]) == 0 and marker.exists()
    capsys.readouterr()
    assert main(["check", str(mission), "--allow-code"]) == 0  # imported: its parameters are checked
    assert "not imported" not in capsys.readouterr().out
    # the user's own words on the command line are consent; a built-in never needed any
    assert main(["sim", str(OBS0), *short, "--controller", f"{plugin}:Mine"]) == 0
    assert main(["sim", str(OBS0), *short]) == 0


def test_a_plugin_that_exits_at_import_is_an_error_not_a_pass(tmp_path, capsys):
    plugin = tmp_path / "quits.py"
    plugin.write_text("import sys\nsys.exit(0)\n")
    mission = tmp_path / "m.yaml"
    mission.write_text(OBS0.read_text().replace("type: spc", f"type: {plugin}:Mine", 1))
    assert main(["check", str(mission), "--allow-code"]) == 2
    assert "cannot be loaded: SystemExit: 0" in capsys.readouterr().err
