"""Generate the hostile-input corpus: bad missions and bad command lines (issue 13).

    python tests/corpus/make_corpus.py        # rewrites tests/corpus/missions/ and tests/corpus/cli.json

Never edit the generated files by hand: tests/test_corpus.py regenerates them and fails if they differ.
Each case records fragments its one-line error must contain; `{file}` stands for the case's mission path.
"""

from __future__ import annotations

import copy
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
OUT = HERE / "missions"
HOVER9 = yaml.safe_load((ROOT / "missions" / "hover9.yaml").read_text())
PAPER = yaml.safe_load((ROOT / "missions" / "paper_obs3.yaml").read_text())
DEL = object()

# (name, base, [(path, value)], fragments): a mission mutated from a good one
EDITS: list[tuple[str, dict, list[tuple[tuple, Any]], list[str]]] = [
    ("nan target", HOVER9, [(("timeline", 4, "target"), [float("nan"), 0.0, 1.0])], ["timeline[4].target", "finite"]),
    ("inf fence", HOVER9, [(("geofence", "max"), [float("inf"), 2.5, 2.8])], ["geofence.max", "finite"]),
    ("huge fence", HOVER9, [(("geofence", "max"), [1e6, 2.5, 2.8])], ["geofence.max[0]", "1000"]),
    ("inf link timeout", HOVER9, [(("safety", "link_timeout_s"), float("inf"))], ["safety.link_timeout_s", "finite"]),
    ("long link timeout", HOVER9, [(("safety", "link_timeout_s"), 41.0)], ["safety.link_timeout_s", "2"]),
    ("huge outside tolerance", HOVER9, [(("geofence", "outside_tolerance"), 1e9)], ["outside_tolerance", "1"]),
    ("inf max step", HOVER9, [(("safety", "max_step"), float("inf"))], ["safety.max_step", "finite"]),
    ("bool max step", HOVER9, [(("safety", "max_step"), True)], ["safety.max_step", "boolean"]),
    ("inf eps", HOVER9, [(("controller", "params"), {"eps": float("inf")})], ["controller.params", "eps"]),
    ("huge n_star", HOVER9, [(("controller", "params"), {"n_star": 100000})], ["controller.params", "n_star", "100"]),
    ("fractional n_star", HOVER9, [(("controller", "params"), {"n_star": 2.5})], ["n_star", "whole number"]),
    ("text dynamic_n", HOVER9, [(("controller", "params"), {"dynamic_n": "maybe"})], ["dynamic_n", "true or false"]),
    ("text eps", HOVER9, [(("controller", "params"), {"eps": "small"})], ["eps", "expected a number"]),
    ("bool eps", HOVER9, [(("controller", "params"), {"eps": True})], ["eps", "expected a number"]),
    ("nan initial position", HOVER9, [(("drones", 0, "initial_position"), [float("nan"), 0.0, 0.0])],
     ["drones[0].initial_position", "finite"]),
    ("nan fault magnitude", HOVER9, [(("faults",), [{"kind": "battery_sag", "t": 5, "magnitude": float("nan")}])],
     ["faults[0].magnitude", "finite"]),
    ("land at 1e12", HOVER9, [(("timeline", 8, "t"), 1e12)], ["timeline[8].t", "3600"]),
    ("land at inf", HOVER9, [(("timeline", 8, "t"), float("inf"))], ["timeline[8].t", "finite"]),
    ("tiny sim dt", HOVER9, [(("sim", "dt"), 1e-7)], ["sim.dt", "0.0001"]),
    ("negative seed", HOVER9, [(("sim", "seed"), -1)], ["sim.seed", "greater than or equal to 0"]),
    ("huge seed", HOVER9, [(("sim", "seed"), 2**40)], ["sim.seed", "less than or equal"]),
    ("endless loop stall", HOVER9, [(("faults",), [{"kind": "loop_stall", "t": 5, "magnitude": 1e9}])],
     ["faults[0].magnitude", "100"]),
    ("endless fault", HOVER9, [(("faults",), [{"kind": "link_drop", "t": 5, "duration": 1e9, "drone": "cf01"}])],
     ["faults[0].duration", "3600"]),
    ("huge rate", HOVER9, [(("controller", "rate_hz"), 1e6)], ["controller.rate_hz", "200"]),
    ("long land", HOVER9, [(("timeline", 8, "duration"), 1e6)], ["timeline[8].duration", "120"]),
    ("huge timeout", HOVER9, [(("radio", "connect_timeout_s"), 1e9)], ["radio.connect_timeout_s", "300"]),
    ("low battery volts", HOVER9, [(("safety", "battery_critical_v"), 0.1)], ["battery_critical_v", "2.5"]),
    ("obstacle on start grid", HOVER9, [(("obstacles",), [{"x": -0.5, "y": -0.5, "radius": 0.2}])],
     ["initial_position of cf01", "obstacle 0"]),
    ("obstacle covers arena", HOVER9, [(("obstacles",), [{"x": 0.0, "y": 0.0, "radius": 50.0}])],
     ["obstacle 0", "radius 50.0"]),
    ("target in obstacle", HOVER9, [(("obstacles",), [{"x": 1.0, "y": 0.0, "radius": 0.3}])],
     ["timeline[", "target", "inside obstacle 0"]),
    ("takeoff above fence", PAPER, [(("timeline", 0, "height"), 5.0)], ["timeline[0].height", "outside the geofence"]),
    ("inverted metric window", HOVER9, [(("metrics_window",), [50.0, 10.0])], ["metrics_window", "start < end"]),
    ("bad radio uri", HOVER9, [(("drones", 0, "uri"), "radio://zz/not/a/uri")], ["drones[0].uri", "cflib URI"]),
    ("uri without slashes", HOVER9, [(("drones", 0, "uri"), "radio://0E7E7E7E701")], ["drones[0].uri", "cflib URI"]),
    ("uri channel 200", HOVER9, [(("drones", 0, "uri"), "radio://0/200/2M/E7E7E7E701")], ["drones[0].uri"]),
    ("uri bad datarate", HOVER9, [(("drones", 0, "uri"), "radio://0/80/3M/E7E7E7E701")], ["drones[0].uri"]),
    ("udp uri no port", HOVER9, [(("drones", 0, "uri"), "udp://127.0.0.1")], ["drones[0].uri"]),
    ("yes as number", HOVER9, [(("geofence", "margin"), "yes")], ["geofence.margin"]),
    ("empty drones", HOVER9, [(("drones",), [])], ["drones", "at least one drone"]),
    ("empty timeline", HOVER9, [(("timeline",), [])], ["timeline", "at least one event"]),
    ("too many flock drones", PAPER, [(("flock", "size"), 5000)], ["flock.size", "1000"]),
    ("drone id with space", HOVER9, [(("drones", 0, "id"), "cf 01")], ["drones[0].id"]),
    ("mission name missing", HOVER9, [(("mission",), {})], ["mission.name", "required"]),
    ("timeline not a list", HOVER9, [(("timeline",), "soon")], ["timeline"]),
    ("fence is a number", HOVER9, [(("geofence",), 5)], ["geofence"]),
    ("obstacle nan x", PAPER, [(("obstacles", 0, "x"), float("nan"))], ["obstacles[0].x", "finite"]),
    ("negative radius", PAPER, [(("obstacles", 0, "radius"), -1.0)], ["obstacles[0].radius"]),
    ("jitter huge", PAPER, [(("flock", "jitter"), 5.0)], ["flock.jitter"]),
    ("noise sigma inf", HOVER9, [(("sim", "noise", "sigma"), float("inf"))], ["sim.noise.sigma", "finite"]),
    ("latency nan", HOVER9, [(("sim", "latency", "observation_s"), float("nan"))], ["observation_s", "finite"]),
    ("unknown fault key", HOVER9, [(("faults",), [{"kind": "link_drop", "t": 5, "speed": 3}])],
     ["faults[0].speed", "unknown key"]),
    ("fault rate 7", HOVER9, [(("faults",), [{"kind": "packet_loss", "t": 5, "rate": 7}])], ["faults[0].rate"]),
    ("fault at -5", HOVER9, [(("faults",), [{"kind": "link_drop", "t": -5}])], ["faults[0].t"]),
    ("fault unknown drone", HOVER9, [(("faults",), [{"kind": "link_drop", "t": 5, "drone": "cf99"}])],
     ["faults[0].drone", "cf99"]),
    ("params not a mapping", HOVER9, [(("controller", "params"), [1, 2])], ["controller.params"]),
    ("timeline event not a mapping", HOVER9, [(("timeline", 2), "enable")], ["timeline[2]"]),
]

# (name, text or bytes, fragments): files that are not even a mission-shaped mapping
RAW: list[tuple[str, str | bytes, list[str]]] = [
    ("not utf-8", b"# \xe9\nmission: {name: x}\n", ["not UTF-8"]),
    ("utf-16", "mission: {name: x}\n".encode("utf-16"), ["not UTF-8"]),
    ("binary", bytes(range(256)), ["not UTF-8"]),
    ("empty", "", ["expected a YAML mapping"]),
    ("a list", "- a\n- b\n", ["expected a YAML mapping"]),
    ("a scalar", "42\n", ["expected a YAML mapping"]),
    ("unclosed", "mission: [unclosed\n", ["not valid YAML"]),
    ("tab indent", "mission:\n\tname: x\n", ["not valid YAML"]),
    ("python tag", "mission: !!python/object/apply:os.getcwd []\n", ["not valid YAML"]),
    ("complex key", "? [a, b]\n: 1\n", ["not valid YAML", "plain value"]),
    ("alias bomb", "a: &a [x,x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{','.join(['*' + chr(97 + i)] * 10)}]\n" for i in range(8)), ["aliases"]),
    ("deep nesting", "a: " + "[" * 5000 + "]" * 5000 + "\n", ["mission"]),
    ("over 1 MB", "mission: {name: x}\n#" + "x" * 1_100_000 + "\n", ["over 1 MB"]),
]

# duplicate keys: a second block silently replaced the first
DUPLICATES = [
    ("duplicate geofence", "geofence:\n  min: [-50, -50, 0]\n  max: [50, 50, 50]\n", ["duplicate key 'geofence'",
                                                                                    "first at line"]),
    ("duplicate nested key", None, ["duplicate key 'rate_hz'"]),
]

# (name, argv, fragments): bad command lines; argv may name {hover9}, {paper}, {file} (a regular file), {ro}
CLI: list[tuple[str, list[str], list[str]]] = [
    ("seed -1", ["sim", "{hover9}", "--seed", "-1"], ["--seed -1"]),
    ("seed text", ["sim", "{hover9}", "--seed", "x"], ["--seed", "invalid int"]),
    ("drones 0", ["sim", "{paper}", "--drones", "0"], ["--drones 0"]),
    ("drones 100000", ["sim", "{paper}", "--drones", "100000"], ["--drones 100000"]),
    ("drones on a list mission", ["sim", "{hover9}", "--drones", "4"], ["--drones needs a mission with a flock"]),
    ("set unclosed list", ["check", "{hover9}", "--set", "controller.rate_hz=[1"], ["--set", "not valid YAML"]),
    ("set into a value", ["check", "{hover9}", "--set", "controller.rate_hz.sub=1"], ["--set", "holds a value"]),
    ("set list index text", ["check", "{hover9}", "--set", "drones.x.id=a"], ["--set", "not an index"]),
    ("set list index out of range", ["check", "{hover9}", "--set", "drones.99.id=a"], ["--set", "not an index"]),
    ("set python tag", ["check", "{hover9}", "--set", "mission.name=!!python/object/apply:os.getcwd []"],
     ["--set", "not valid YAML"]),
    ("set unknown key", ["check", "{hover9}", "--set", "nosuch.key=1"], ["--set nosuch.key", "unknown key"]),
    ("set without value", ["check", "{hover9}", "--set", "rate"], ["expected KEY=VALUE"]),
    ("set empty key part", ["check", "{hover9}", "--set", "controller..rate_hz=1"], ["expected KEY=VALUE"]),
    ("set nan rate", ["check", "{hover9}", "--set", "controller.rate_hz=.nan"], ["--set controller.rate_hz"]),
    ("fault unknown drone", ["sim", "{hover9}", "--fault", "link_drop@5:cf99"], ["no drone 'cf99'"]),
    ("fault key without value", ["sim", "{hover9}", "--fault", "link_drop@5:cf03:duration"], ["needs a value"]),
    ("fault at -5", ["sim", "{hover9}", "--fault", "link_drop@-5"], ["time after @"]),
    ("fault at nan", ["sim", "{hover9}", "--fault", "link_drop@nan"], ["time after @"]),
    ("fault negative duration", ["sim", "{hover9}", "--fault", "link_drop@5:duration=-2"], ["duration"]),
    ("fault unknown key", ["sim", "{hover9}", "--fault", "link_drop@5:foo=1"], ["unknown key 'foo'"]),
    ("fault rate 7", ["sim", "{hover9}", "--fault", "packet_loss@5:rate=7"], ["rate"]),
    ("fault magnitude nan", ["sim", "{hover9}", "--fault", "battery_sag@5:magnitude=nan"], ["magnitude"]),
    ("fault unknown kind", ["sim", "{hover9}", "--fault", "meteor@3"], ["unknown kind 'meteor'"]),
    ("fault no at", ["sim", "{hover9}", "--fault", "link_drop"], ["expected kind@t"]),
    ("fault two drones", ["sim", "{hover9}", "--fault", "link_drop@5:cf01:cf02"], ["two drones"]),
    ("fault on real radios", ["fly", "{hover9}", "--fault", "link_drop@5:cf01", "--no-dashboard"], ["--mock"]),
    ("log dir is a file", ["sim", "{hover9}", "--log-dir", "{file}"], ["--log-dir", "is a file"]),
    ("log dir read-only", ["sim", "{hover9}", "--log-dir", "{ro}/logs"], ["--log-dir", "cannot write"]),
    ("log dir under a file", ["sim", "{hover9}", "--log-dir", "{file}/logs"], ["--log-dir"]),
    ("missing mission", ["check", "missions/does-not-exist.yaml"], ["cannot read mission file"]),
    ("mission is a directory", ["check", "missions"], ["cannot read mission file"]),
    ("unknown command", ["fly-away"], ["invalid choice"]),
    ("unknown flag", ["sim", "{hover9}", "--speed", "9"], ["unrecognized arguments"]),
    ("controller unknown", ["sim", "{hover9}", "--controller", "mpc"], ["--controller"]),
    ("llc unknown", ["sim", "{hover9}", "--llc", "Z"], ["--llc"]),
    ("bench seeds 0", ["bench", "--seeds", "0", "--no-figure"], ["--seeds"]),
    ("bench drones 7", ["bench", "--drones", "7", "--no-figure"], ["--drones 7"]),
    ("bench jobs 0", ["bench", "--quick", "--jobs", "0", "--no-figure", "--out", "{tmp}/b"], ["--jobs"]),
    ("bench llc-model field", ["bench", "--quick", "--llc-model", "mass=3", "--no-figure"], ["--llc-model"]),
    ("bench from missing", ["bench", "--from", "{tmp}/none.jsonl"], ["--from"]),
    ("replay missing", ["replay", "{tmp}/none.mcap"], ["none.mcap"]),
    ("replay not mcap", ["replay", "{file}"], ["not an MCAP"]),
    ("vcf remote host", ["vcf", "--host", "0.0.0.0", "--duration", "0"], ["loopback"]),
    ("vcf bad fault", ["vcf", "--fault", "meteor@1", "--duration", "0"], ["meteor"]),
]


def _set(d: Any, path: tuple, value: Any) -> None:
    *parents, leaf = path
    for p in parents:
        d = d[p]
    if value is DEL:
        del d[leaf]
    else:
        d[leaf] = value


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-")


def build() -> dict[str, Any]:
    """Every case as {file name: (bytes, fragments)} plus the CLI list; nothing written."""
    files: dict[str, tuple[bytes, list[str]]] = {}
    for k, (name, base, edits, frags) in enumerate(EDITS):
        data = copy.deepcopy(base)
        for path, value in edits:
            _set(data, path, value)
        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
        files[f"e{k:03d}-{_slug(name)}.yaml"] = (text.encode(), frags)
    for k, (name, content, frags) in enumerate(RAW):
        raw = content if isinstance(content, bytes) else content.encode()
        files[f"r{k:03d}-{_slug(name)}.yaml"] = (raw, frags)
    hover = (ROOT / "missions" / "hover9.yaml").read_text()
    for k, (name, extra, frags) in enumerate(DUPLICATES):
        text = hover + extra if extra else hover.replace("controller:\n", "controller:\n  rate_hz: 30\n", 1)
        files[f"d{k:03d}-{_slug(name)}.yaml"] = (text.encode(), frags)
    return {"missions": files, "cli": [{"name": n, "argv": a, "fragments": f} for n, a, f in CLI]}


def write(out: Path = HERE) -> None:
    corpus = build()
    mdir = out / "missions"
    shutil.rmtree(mdir, ignore_errors=True)
    mdir.mkdir(parents=True)
    index = {}
    for name, (raw, frags) in corpus["missions"].items():
        (mdir / name).write_bytes(raw)
        index[name] = frags
    (mdir / "index.json").write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    (out / "cli.json").write_text(json.dumps(corpus["cli"], indent=1) + "\n")


if __name__ == "__main__":
    write(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
    print(f"wrote {len(build()['missions'])} missions and {len(CLI)} command lines under {HERE}")
