"""Bad mission files: each distinct mistake gives exit code 2 and one line naming file, key and expectation."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from cfflock.cli import main

ROOT = Path(__file__).resolve().parents[1]
HOVER9 = yaml.safe_load((ROOT / "missions" / "hover9.yaml").read_text())
PAPER = yaml.safe_load((ROOT / "missions" / "paper_obs3.yaml").read_text())


def _set(d, path, value):
    *parents, leaf = path
    for p in parents:
        d = d[p]
    if value is _DEL:
        del d[leaf]
    else:
        d[leaf] = value


_DEL = object()

# (name, base, [(path, value)], expected fragments of the error line)
CASES = [
    ("unknown top key", HOVER9, [(("colour",), "red")], ["colour", "unknown key"]),
    ("unknown drone key", HOVER9, [(("drones", 2, "speed"), 3)], ["drones[2].speed", "unknown key"]),
    ("missing geofence", HOVER9, [(("geofence",), _DEL)], ["geofence", "required key is missing"]),
    ("missing timeline", HOVER9, [(("timeline",), _DEL)], ["timeline", "required"]),
    ("missing mission name", HOVER9, [(("mission", "name"), _DEL)], ["mission.name", "required"]),
    ("bad controller type", HOVER9, [(("controller", "type"), "mpc")],
     ["controller.type", "unknown controller 'mpc'", "'reynolds' or 'olfati'"]),
    ("bad preset", HOVER9, [(("controller", "preset"), "C")], ["controller.preset", "'hardware'"]),
    ("unknown controller param", HOVER9, [(("controller", "params"), {"epsilon": 0.1})],
     ["controller.params", "unknown controller parameter 'epsilon'"]),
    ("rate zero", HOVER9, [(("controller", "rate_hz"), 0)], ["controller.rate_hz", "greater than 0"]),
    ("rate too high", HOVER9, [(("controller", "rate_hz"), 500)], ["controller.rate_hz", "less than or equal to 200"]),
    ("rate over radio budget", HOVER9, [(("controller", "rate_hz"), 200)], ["controller.rate_hz", "packets/s"]),
    ("rate is text", HOVER9, [(("controller", "rate_hz"), "fast")], ["controller.rate_hz", "a valid number"]),
    ("duplicate id", HOVER9, [(("drones", 1, "id"), "cf01")], ["drones[1].id", "duplicate drone id 'cf01'"]),
    ("duplicate uri", HOVER9, [(("drones", 4, "uri"), "radio://0/80/2M/E7E7E7E701")],
     ["drones[4].uri", "duplicate URI"]),
    ("bad uri", HOVER9, [(("drones", 0, "uri"), "bluetooth://cf")], ["drones[0].uri", "cflib URI"]),
    ("bad drone id", HOVER9, [(("drones", 0, "id"), "cf 01")], ["drones[0].id", "pattern"]),
    ("position 2d", HOVER9, [(("drones", 3, "initial_position"), [0.0, 1.0])],
     ["drones[3].initial_position", "expected"]),
    ("start outside fence", HOVER9, [(("drones", 8, "initial_position"), [3.0, 0.5, 0.0])],
     ["drones[8].initial_position", "outside the geofence"]),
    ("starts too close", HOVER9, [(("drones", 1, "initial_position"), [-0.45, -0.45, 0.0])],
     ["drones[1]", "apart", "dist_thr"]),
    ("target outside fence", HOVER9, [(("timeline", 4, "target"), [0.0, 4.0, 1.0])],
     ["timeline[4].target", "outside the geofence"]),
    ("target missing", HOVER9, [(("timeline", 2), {"t": 4.0, "action": "set_target"})],
     ["timeline[2]", "set_target needs target"]),
    ("unknown action", HOVER9, [(("timeline", 3, "action"), "dance")], ["timeline[3].action", "'takeoff'"]),
    ("negative time", HOVER9, [(("timeline", 1, "t"), -1.0)], ["timeline[1].t", "greater than or equal to 0"]),
    ("events out of order", HOVER9, [(("timeline", 5, "t"), 5.0)], ["timeline[5].t", "time order"]),
    ("no takeoff first", HOVER9, [(("timeline", 0, "action"), "metrics_start")],
     ["timeline[0].action", "first event must be takeoff"]),
    ("no land", HOVER9, [(("timeline", 8), {"t": 62.0, "action": "metrics_stop"})], ["timeline", "land"]),
    ("target before enable", HOVER9, [(("timeline", 1), {"t": 4.0, "action": "set_target", "target": [0, 0, 1]})],
     ["timeline[1]", "before enable_controller"]),
    ("fence inverted", HOVER9, [(("geofence", "max"), [-3.0, 2.5, 2.2])], ["geofence", "max.x must exceed min.x"]),
    ("fence negative margin", HOVER9, [(("geofence", "margin"), -0.1)], ["geofence.margin", "greater than or equal"]),
    ("bad breach rule", HOVER9, [(("geofence", "on_breach"), "panic")], ["geofence.on_breach", "'land_drone'"]),
    ("battery order", HOVER9, [(("safety", "battery_land_v"), 3.0)], ["safety", "battery_critical_v < battery_land_v"]),
    ("bad llc", HOVER9, [(("sim", "llc"), "C")], ["sim.llc", "'A' or 'B'"]),
    ("bad noise mode", HOVER9, [(("sim", "noise", "mode"), "gauss")], ["sim.noise.mode", "'paper'"]),
    ("loss of one", HOVER9, [(("sim", "loss"), 1.0)], ["sim.loss", "less than 1"]),
    ("sim dt too large", HOVER9, [(("sim", "dt"), 0.02)], ["sim.dt", "less than or equal to 0.005"]),
    ("drones and flock", HOVER9, [(("flock",), PAPER["flock"])], ["exactly one of drones"]),
    ("empty drones", HOVER9, [(("drones",), [])], ["drones: expected at least one drone"]),
    ("flock too big for the fence", PAPER, [(("flock", "size"), 1000)], ["flock.size", "geofence", "1000 drones"]),
    ("obstacle radius", PAPER, [(("obstacles", 0, "radius"), 0)], ["obstacles[0].radius", "greater than 0"]),
    ("obstacle outside", PAPER, [(("obstacles", 1, "x"), 50.0)], ["obstacles[1]", "outside the geofence"]),
    ("fault unknown drone", HOVER9, [(("faults",), [{"kind": "link_drop", "t": 20, "drone": "cf42"}])],
     ["faults[0].drone", "no drone with id 'cf42'"]),
    ("fault unknown kind", HOVER9, [(("faults",), [{"kind": "meteor", "t": 20}])],
     ["faults[0].kind", "unknown fault kind 'meteor'"]),
    ("log rate too high", HOVER9, [(("radio", "log_rate_hz"), 500)],
     ["radio.log_rate_hz", "less than or equal to 100"]),
]


@pytest.mark.parametrize("name,base,edits,fragments", CASES, ids=[c[0] for c in CASES])
def test_bad_mission_exits_2_with_one_clear_line(tmp_path, capsys, name, base, edits, fragments):
    data = copy.deepcopy(base)
    for path, value in edits:
        _set(data, path, value)
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(data, sort_keys=False))
    code = main(["check", str(f)])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    assert str(f) in err
    for frag in fragments:
        assert frag in err, f"{frag!r} not in {err!r}"


def test_error_names_the_yaml_line(tmp_path, capsys):
    text = (ROOT / "missions" / "hover9.yaml").read_text().replace("rate_hz: 20 ", "rate_hz: -5 ")
    f = tmp_path / "m.yaml"
    f.write_text(text)
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if "rate_hz: -5" in ln)
    assert f"{f}:{line}: controller.rate_hz" in err


@pytest.mark.parametrize("content,fragment", [
    ("mission: [unclosed", "not valid YAML"),
    ("- just\n- a list\n", "expected a YAML mapping"),
    ("", "expected a YAML mapping"),
])
def test_not_a_mission(tmp_path, capsys, content, fragment):
    f = tmp_path / "x.yaml"
    f.write_text(content)
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert fragment in err and str(f) in err and len(err.strip().splitlines()) == 1


def test_missing_file(capsys):
    assert main(["check", "missions/does-not-exist.yaml"]) == 2
    assert "cannot read mission file" in capsys.readouterr().err


def test_bad_cli_override(capsys):
    assert main(["sim", "missions/paper_obs0.yaml", "--drones", "1000", "--no-log"]) == 2
    assert "enlarge geofence" in capsys.readouterr().err
    assert main(["sim", "missions/hover9.yaml", "--drones", "4", "--no-log"]) == 2
    assert "--drones needs a mission with a flock" in capsys.readouterr().err
    assert main(["sim", "missions/hover9.yaml", "--set", "rate", "--no-log"]) == 2
    assert "expected KEY=VALUE" in capsys.readouterr().err
    assert main(["sim", "missions/hover9.yaml", "--fault", "meteor@3", "--no-log"]) == 2
    assert "unknown kind 'meteor'" in capsys.readouterr().err


def test_good_missions_check(capsys):
    for name in ("hover9", "paper_obs0", "paper_obs3", "paper_obs11"):
        assert main(["check", str(ROOT / "missions" / f"{name}.yaml")]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "hover9" in out and "9 drones" in out


# ------------------------------------------------------------------------------------------ inputs that bit (issue 26)
def test_a_fifo_as_the_crazyswarm_file_is_refused_not_waited_on(tmp_path, capsys):
    import os

    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    lab = (ROOT / "missions" / "lab-crazyswarm.yaml").read_text()
    mission = tmp_path / "lab.yaml"
    mission.write_text(lab.replace("crazyswarm: crazyflies.yaml", f"crazyswarm: {fifo}"))
    assert main(["check", str(mission)]) == 2  # before: blocked for ever in open()
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"cfflock: error: {fifo}: not a regular file (a pipe or a device); expected a YAML file"]


def test_an_alias_bomb_in_a_set_value_is_one_short_line(capsys):
    bomb = "[&a [1,1,1,1,1,1,1,1,1]" + "".join(f",&{c} [{','.join([f'*{p}'] * 9)}]" for p, c in zip("abcde", "bcdef",
                                                                                              strict=True)) + "]"
    assert main(["check", str(ROOT / "missions" / "hover9.yaml"), "--set", f"controller.rate_hz={bomb}"]) == 2
    err = capsys.readouterr().err
    assert len(err) < 200 and "aliases expand to more than 20000 YAML nodes" in err, err[:300]
