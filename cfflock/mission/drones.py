"""The mission's drones, from whichever source it names: a `drones:` list, a lab's Crazyswarm2 file, or a
`flock:` generator. Each drone carries where an error about it should point (file, line, key)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cfflock.mission.crazyswarm import load_robots
from cfflock.mission.layout import flock_grid
from cfflock.mission.model import Drone
from cfflock.mission.schema import CrazyswarmDrones, MissionFile
from cfflock.mission.yamlfile import locate, read_yaml

#: where(i, key) -> "file:line: key path" of drone i's `key` (initial_position, id, uri)
Where = Callable[[int, str], str]


def make_drones(path: Path, spec: MissionFile, root: yaml.Node | None, dist_thr: float, clear: float,
                inner_lo: np.ndarray, inner_hi: np.ndarray, obstacles: np.ndarray
                ) -> tuple[tuple[Drone, ...], Where, list[str]]:
    """The drones, where an error about each points, and notes for `check` (what a Crazyswarm2 file left out)."""
    notes: list[str] = []
    takeoff = next((e.height for e in spec.timeline if e.action == "takeoff" and e.height), 1.0)
    if isinstance(spec.drones, CrazyswarmDrones):
        cs_path, specs, notes = load_robots(path, spec.drones.crazyswarm)
        _, cs_root, _ = read_yaml(cs_path)
        names = [d.id for d in specs]

        def where(i: int, key: str) -> str:
            return locate(cs_path, ("robots", names[i], key), cs_root)
    elif spec.drones is not None:
        specs = spec.drones

        def where(i: int, key: str) -> str:
            return locate(path, ("drones", i, key), root)
    else:
        return (*_generated(path, spec, root, dist_thr, clear, inner_lo, inner_hi, obstacles), notes)
    drones = tuple(Drone(d.id, d.uri, np.array(d.initial_position, float),
                         np.array([*d.initial_position[:2], takeoff])) for d in specs)
    return drones, where, notes


def _generated(path: Path, spec: MissionFile, root: yaml.Node | None, dist_thr: float, clear: float,
               inner_lo: np.ndarray, inner_hi: np.ndarray, obstacles: np.ndarray) -> tuple[tuple[Drone, ...], Where]:
    f = spec.flock
    assert f is not None
    first = next((e.target for e in spec.timeline if e.action == "set_target"), None)
    centre = np.array(f.centre if f.centre is not None else first[:2] if first is not None
                      else (inner_lo[:2] + inner_hi[:2]) / 2.0, float)
    spawn_xy, hover_xy = flock_grid(f, inner_lo[:2], inner_hi[:2], centre, obstacles, clear, dist_thr,
                                    locate(path, ("flock", "size"), root))
    rng = np.random.default_rng(spec.sim.seed + 7919)  # the start jitter is part of the seeded scenario
    jitter = _clear_of_obstacles(hover_xy, rng.uniform(-f.jitter, f.jitter, size=(f.size, 3)), obstacles, clear)
    out = []
    for i in range(f.size):
        hover = np.array([*(hover_xy[i] + jitter[i, :2]), f.hover_z + f.z_alternate * (i % 2) + jitter[i, 2]])
        out.append(Drone(f.id_template.format(i=i), f.uri_template.format(i=i), np.array([*spawn_xy[i], 0.0]), hover))
    key: tuple[Any, ...] = ("flock", "layouts", f.size) if f.size in f.layouts else ("flock", "size")

    def where(i: int, _: str) -> str:
        return locate(path, key, root)
    return tuple(out), where


def _clear_of_obstacles(hover_xy: np.ndarray, jitter: np.ndarray, obstacles: np.ndarray, clear: float) -> np.ndarray:
    """The seeded start jitter, with each start it would put inside an obstacle's clearance (radius + r_drone +
    r_safety) pulled back towards its layout point, halving its xy jitter until it is clear: a seed must not
    decide whether the scenario runs. Only those drones change, so every seed that flew before flies the same."""
    if not len(obstacles):
        return jitter
    out = jitter.copy()
    for i in range(len(out)):
        for _ in range(8):  # 1/256 of the jitter left, then none: the layout point itself is clear
            p = hover_xy[i] + out[i, :2]
            if np.all(np.hypot(p[0] - obstacles[:, 0], p[1] - obstacles[:, 1]) >= obstacles[:, 2] + clear):
                break
            out[i, :2] *= 0.5
        else:
            out[i, :2] = 0.0
    return out
