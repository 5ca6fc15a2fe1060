"""From a validated mission file to a `Mission`: drones placed, presets applied, and the checks that span
several keys (geometry against the fence, the timeline's order, fault drones, radio budgets)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cfflock import controllers_registry as registry
from cfflock.errors import MissionError
from cfflock.metrics import Thresholds, closest_pair
from cfflock.mission.drones import Where, make_drones
from cfflock.mission.model import R_DRONE, Drone, Mission
from cfflock.mission.schema import RADIO_URI, MissionFile
from cfflock.mission.yamlfile import locate
from cfflock.vocab import FAULT_KINDS, VAR_RATE_HZ

#: Crazyradio budget (packets per second per dongle, each direction; cflib-notes §8) and the ping rate
#: cflib adds per link.
RADIO_BUDGET_PPS = 500.0
PING_PPS = 10.0


def resolve(path: Path, text: str, spec: MissionFile, root: yaml.Node | None) -> Mission:
    """The validated file as a Mission, after every check that spans several keys."""
    def fail(loc: tuple[Any, ...], msg: str) -> MissionError:
        return MissionError(f"{locate(path, loc, root)}: {msg}")

    c = spec.controller
    try:
        entry = registry.lookup(c.type)
        if entry.imported:
            params, used_preset = registry.make_params(entry.cls, c.preset, spec.sim.llc, c.params)
        else:  # named only (cfflock check): the thresholds from SPC's defaults, the plug-in's params unchecked
            params, used_preset = registry.make_params(entry.cls, "auto", spec.sim.llc, {})
    except (TypeError, ValueError) as exc:
        raise fail(("controller", "params"), str(exc)) from None
    r_drone = float(getattr(params, "r_drone", R_DRONE))
    r_obs = spec.obstacles[0].radius if spec.obstacles else 0.15
    thresholds = Thresholds.from_radii(r_drone, r_obs, spec.safety.r_safety, spec.safety.comp_thr)
    obstacles = np.array([[o.x, o.y, o.radius] for o in spec.obstacles], float).reshape(-1, 3)
    fence = spec.geofence
    lo, hi = np.array(fence.min, float), np.array(fence.max, float)
    inner_lo, inner_hi = lo + fence.margin, hi - fence.margin
    drones, where, notes = make_drones(path, spec, root, thresholds.dist_thr, r_drone + spec.safety.r_safety,
                                inner_lo, inner_hi, obstacles)

    ids: dict[str, int] = {}
    uris: dict[str, int] = {}
    for i, d in enumerate(drones):
        if d.id in ids:
            raise MissionError(f"{where(i, 'id')}: duplicate drone id {d.id!r} (also drone {ids[d.id]}); ids must "
                               "be unique")
        if d.uri in uris:
            raise MissionError(f"{where(i, 'uri')}: duplicate URI {d.uri!r} (also drone {uris[d.uri]}); each "
                               "drone needs its own radio address")
        ids[d.id], uris[d.uri] = i, i

    for i, d in enumerate(drones):
        for what, p in (("initial_position", d.spawn), ("start (hover) position", d.hover)):
            ground_ok = what == "initial_position"
            check_lo = np.array([inner_lo[0], inner_lo[1], lo[2] if ground_ok else inner_lo[2]])
            if np.any(p < check_lo) or np.any(p > inner_hi):
                raise MissionError(f"{where(i, 'initial_position')}: {what} {np.round(p, 3).tolist()} of drone "
                                   f"{d.id} is outside the geofence (min {list(fence.min)}, max {list(fence.max)}, "
                                   f"margin {fence.margin} m)")
    for what, pts in (("initial_position", np.array([d.spawn for d in drones])),
                      ("start (hover) position", np.array([d.hover for d in drones]))):
        if len(pts) > 1:
            dmin, a, b = closest_pair(pts)  # compiled pairs: a 1000-drone flock has half a million
            if dmin < thresholds.dist_thr:
                raise MissionError(f"{where(max(a, b), 'initial_position')}: {what}s of {drones[a].id} and "
                                   f"{drones[b].id} are {dmin:.3f} m apart; expected at least dist_thr = "
                                   f"{thresholds.dist_thr:.2f} m")
    _check_obstacles(spec, drones, r_drone, where)
    for i, e in enumerate(spec.timeline):
        if e.action == "takeoff" and e.height is not None and not inner_lo[2] <= e.height <= inner_hi[2]:
            raise fail(("timeline", i, "height"), f"take-off height {e.height} m is outside the geofence's "
                       f"heights ({inner_lo[2]:g} to {inner_hi[2]:g} m inside the {fence.margin} m margin)")

    times = [e.t for e in spec.timeline]
    for i in range(1, len(times)):
        if times[i] < times[i - 1]:
            raise fail(("timeline", i, "t"), f"events must be in time order ({times[i]} s after {times[i - 1]} s)")
    actions = [e.action for e in spec.timeline]
    if actions[0] != "takeoff":
        raise fail(("timeline", 0, "action"), "the first event must be takeoff")
    if "land" not in actions:
        raise fail(("timeline",), "the timeline must end with a land event")
    if actions.index("land") != len(actions) - 1:
        raise fail(("timeline", actions.index("land")), "land must be the last event")
    for i, e in enumerate(spec.timeline):
        if e.action == "set_target":
            assert e.target is not None
            tgt = np.array(e.target)
            if np.any(tgt < inner_lo) or np.any(tgt > inner_hi):
                raise fail(("timeline", i, "target"), f"target {list(e.target)} is outside the geofence "
                           f"(min {list(fence.min)}, max {list(fence.max)}, margin {fence.margin} m)")
            for k, o in enumerate(spec.obstacles):
                if np.hypot(tgt[0] - o.x, tgt[1] - o.y) < o.radius + r_drone:
                    raise fail(("timeline", i, "target"), f"target {list(e.target)} is inside obstacle {k} at "
                               f"({o.x}, {o.y}) with radius {o.radius} m; the flock could never reach it")
            if "enable_controller" not in actions[:i + 1]:
                raise fail(("timeline", i), "set_target before enable_controller; enable the controller first")

    for i, o in enumerate(spec.obstacles):
        if not (lo[0] <= o.x <= hi[0] and lo[1] <= o.y <= hi[1]):
            raise fail(("obstacles", i), f"obstacle at ({o.x}, {o.y}) is outside the geofence")
    for i, f in enumerate(spec.faults):
        if f.drone is not None and f.drone not in ids:
            raise fail(("faults", i, "drone"), f"no drone with id {f.drone!r}; ids: {', '.join(list(ids)[:12])}"
                       + (" ..." if len(ids) > 12 else ""))
    _check_faults(spec, fail)
    _check_radio_budget(spec, drones, fail)

    return Mission(path, text, spec, drones, params, thresholds, obstacles, lo, hi, tuple(spec.timeline), entry.cls,
                   used_preset, entry.source, tuple(notes))


def _check_obstacles(spec: MissionFile, drones: tuple[Drone, ...], r_drone: float, where: Where) -> None:
    """Obstacles are infinitely tall cylinders: no drone may start, or be sent to start, inside one plus its
    own radius and the safety margin (clear_thr on the centre distance)."""
    for k, o in enumerate(spec.obstacles):
        need = o.radius + r_drone + spec.safety.r_safety
        for what, pts in (("initial_position", np.array([d.spawn for d in drones])),
                          ("start (hover) position", np.array([d.hover for d in drones]))):
            dist = np.hypot(pts[:, 0] - o.x, pts[:, 1] - o.y)
            j = int(np.argmin(dist))
            if dist[j] < need:
                raise MissionError(f"{where(j, 'initial_position')}: {what} of {drones[j].id} is {dist[j]:.2f} m "
                                   f"from the centre of obstacle {k} at ({o.x}, {o.y}) with radius {o.radius} m; "
                                   f"expected at least {need:.2f} m (radius + r_drone + r_safety)")


def _check_faults(spec: MissionFile, fail) -> None:
    for i, f in enumerate(spec.faults):
        if f.kind not in FAULT_KINDS:
            raise fail(("faults", i, "kind"),
                       f"unknown fault kind {f.kind!r}; expected one of {', '.join(FAULT_KINDS)}")


def _check_radio_budget(spec: MissionFile, drones: tuple[Drone, ...], fail) -> None:
    """Per Crazyradio and direction, the packets of all its drones must fit the dongle's budget.

    Up: set-points, emergency-stop keep-alives, pings. Down: the estimate log block, the variance block
    (at most 10 Hz, cfflock.radio.cflibradio), ping echoes."""
    per_radio: Counter[str] = Counter()
    for d in drones:
        m = RADIO_URI.match(d.uri)
        if m:
            per_radio[m["dongle"].upper()] += 1  # an index and a serial may name the same dongle: not known here
    rate = spec.controller.rate_hz
    log_rate = spec.radio.log_rate_hz
    up = rate + (spec.safety.keepalive_hz if spec.safety.watchdog else 0.0) + PING_PPS
    down = log_rate + min(log_rate, VAR_RATE_HZ) + PING_PPS
    for dongle, count in per_radio.items():
        pps = count * max(up, down)
        if pps > RADIO_BUDGET_PPS:
            raise fail(("controller", "rate_hz"), f"Crazyradio {dongle} carries {count} drones x {max(up, down):g} "
                       f"packets/s (up: {rate:g} Hz set-points + keep-alives + pings; down: {log_rate:g} Hz log + "
                       f"variance + pings) = {pps:.0f} packets/s; expected at most {RADIO_BUDGET_PPS:.0f}: "
                       "lower the rates or spread the drones over more radios")
