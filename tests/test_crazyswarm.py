"""A mission's drones from a lab's Crazyswarm2 `crazyflies.yaml` (`drones: {crazyswarm: path}`).

tests/data/crazyswarm2/crazyflies.yaml is a real Crazyswarm2 file, copied unchanged (MIT, see the LICENSE
beside it and tests/data/README.md): 9 robots, one disabled, robot_types and `all:` sections cfflock ignores.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from cfflock.cli import main
from cfflock.errors import MissionError
from cfflock.flight.session import RunOptions, run_mission
from cfflock.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT / "tests" / "data" / "crazyswarm2" / "crazyflies.yaml"
HOVER9 = yaml.safe_load((ROOT / "missions" / "hover9.yaml").read_text())


def _mission(tmp_path: Path, ref: str) -> Path:
    """hover9 with its drones from the Crazyswarm2 file `ref`."""
    spec = {**HOVER9, "drones": {"crazyswarm": ref}}
    p = tmp_path / "mission.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


def _robots(tmp_path: Path, text: str) -> Path:
    (tmp_path / "crazyflies.yaml").write_text(text)
    return _mission(tmp_path, "crazyflies.yaml")


def test_a_real_crazyswarm2_file_gives_its_enabled_robots_in_file_order(tmp_path):
    raw = yaml.safe_load(REAL.read_text())["robots"]
    enabled = {k: v for k, v in raw.items() if v["enabled"]}
    assert len(raw) == 9 and len(enabled) == 8 and not raw["cf5"]["enabled"]
    m = load_mission(_mission(tmp_path, str(REAL)))
    assert [d.id for d in m.drones] == list(enabled)
    assert [d.uri for d in m.drones] == [v["uri"] for v in enabled.values()]
    np.testing.assert_array_equal([d.spawn for d in m.drones], [v["initial_position"] for v in enabled.values()])
    takeoff = HOVER9["timeline"][0]["height"]
    np.testing.assert_array_equal([d.hover for d in m.drones],
                                  [[*v["initial_position"][:2], takeoff] for v in enabled.values()])


def test_the_sample_mission_flies_the_sample_file():
    m = load_mission(ROOT / "missions" / "lab-crazyswarm.yaml")
    assert m.n == 8 and "cf05" not in [d.id for d in m.drones]
    r = run_mission(m, RunOptions(log_dir=None))
    assert r.outcome == "completed", r.reason
    assert r.final_states == ["landed"] * 8
    assert r.flight["flight_min_pair_m"] >= 0.14


def test_robot_types_supply_missing_keys(tmp_path):
    p = _robots(tmp_path, """
robots:
  cf1: {type: lab, uri: radio://0/80/2M/E7E7E7E701}
  cf2: {type: lab, uri: radio://0/80/2M/E7E7E7E702, initial_position: [1.0, 0.0, 0.0]}
robot_types:
  lab: {initial_position: [-1.0, 0.0, 0.0], big_quad: false}
""")
    m = load_mission(p)
    assert [d.spawn.tolist() for d in m.drones] == [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]


GOOD = """fileversion: 3
robots:
  cf1:
    enabled: true
    uri: radio://0/80/2M/E7E7E7E701
    initial_position: [0.0, 0.0, 0.0]
    type: cf21
  cf2:
    enabled: true
    uri: radio://0/80/2M/E7E7E7E702
    initial_position: [0.5, 0.0, 0.0]
    type: cf21
robot_types:
  cf21: {big_quad: false}
"""


@pytest.mark.parametrize("old, new, line, fragments", [
    ("type: cf21\n  cf2", "type: cf22\n  cf2", 7, ["robots.cf1.type", "no robot type 'cf22'", "known: cf21"]),
    ("[0.5, 0.0, 0.0]", "[0.5, 0.0]", 11, ["robots.cf2.initial_position", "expected a list of 3", "item 2"]),
    ("    uri: radio://0/80/2M/E7E7E7E702\n", "", 9, ["robots.cf2:", "no uri", "robot_types"]),
    ("radio://0/80/2M/E7E7E7E702", "radio://0/80/2M/E7E7E7E701", 10, ["robots.cf2.uri", "duplicate URI"]),
    ("enabled: true\n    uri: radio://0/80/2M/E7E7E7E701", "enabled: maybe\n    uri: radio://0/80/2M/E7E7E7E701",
     4, ["robots.cf1.enabled", "boolean"]),
    ("enabled: true", "enabled: false", 3, ["robots:", "no enabled robot"]),
    ("[0.5, 0.0, 0.0]", "[0.1, 0.0, 0.0]", 11, ["robots.cf2.initial_position", "apart"]),
    ("[0.5, 0.0, 0.0]", "[9.0, 0.0, 0.0]", 11, ["robots.cf2.initial_position", "outside the geofence"]),
])
def test_mistakes_name_the_crazyswarm_file_its_line_and_key(tmp_path, capsys, old, new, line, fragments):
    text = GOOD.replace(old, new)
    assert text != GOOD
    p = _robots(tmp_path, text)
    with pytest.raises(MissionError) as exc:
        load_mission(p)
    msg = str(exc.value)
    assert msg.startswith(f"{tmp_path / 'crazyflies.yaml'}:{line}: "), msg
    for frag in fragments:
        assert frag in msg, msg
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "crazyflies.yaml" in err


def test_a_missing_or_foreign_file_is_one_line_naming_it(tmp_path, capsys):
    p = _mission(tmp_path, "nowhere/crazyflies.yaml")
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err
    assert "nowhere/crazyflies.yaml" in err and "cannot read" in err and len(err.strip().splitlines()) == 1
    p = _robots(tmp_path, "- just\n- a list\n")
    with pytest.raises(MissionError, match=re.escape(str(tmp_path / "crazyflies.yaml")) + ".*robots:"):
        load_mission(p)
    p = _robots(tmp_path, "fileversion: 3\nrobot_types: {}\n")
    with pytest.raises(MissionError, match="crazyflies.yaml.*robots.*required"):
        load_mission(p)
