"""Mission files: schema (pydantic v2), loading, cross-checks and one-line errors.

A mission is YAML. Unknown keys are errors. Every problem is reported as one `MissionError` line naming
the file, the key path (with the line where the YAML has one) and what was expected, so the CLI can print
it and exit 2 instead of showing a traceback.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections import Counter
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cfflock.controller import SPCParams, preset
from cfflock.metrics import Thresholds
from cfflock.radio.base import VAR_RATE_HZ

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]

#: Crazyradio budget (packets per second per dongle, each direction; cflib-notes §8) and the ping rate
#: cflib adds per link.
RADIO_BUDGET_PPS = 500.0
PING_PPS = 10.0


class MissionError(Exception):
    """A user mistake in a mission file or a command-line override: one line, exit code 2."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MissionInfo(_Model):
    name: str
    description: str = ""
    source: str = ""


class DroneSpec(_Model):
    """One Crazyflie, named after Crazyswarm2's crazyflies.yaml (`uri`, `initial_position`)."""

    id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    uri: str
    initial_position: Vec3

    @field_validator("uri")
    @classmethod
    def _uri(cls, v: str) -> str:
        if not re.match(r"^(radio|udp|usb|sim|tcp)://", v):
            raise ValueError("a cflib URI such as radio://0/80/2M/E7E7E7E701, udp://127.0.0.1:19850 or sim://0")
        return v


class GridLayout(_Model):
    columns: Annotated[int, Field(gt=0)]
    spacing: Annotated[float, Field(gt=0)]
    origin: Vec2


class SizeLayout(_Model):
    spawn: GridLayout
    hover: GridLayout


class FlockGenerator(_Model):
    """Drones generated per flock size, as in the paper's scenarios (spc-notes §5.2)."""

    size: Annotated[int, Field(gt=0)]
    layouts: dict[int, SizeLayout]
    uri_template: str = "sim://{i}"
    id_template: str = "cf{i:02d}"
    hover_z: float = 2.0
    z_alternate: float = 0.2
    jitter: Annotated[float, Field(ge=0)] = 0.15

    @model_validator(mode="after")
    def _size_known(self) -> FlockGenerator:
        if self.size not in self.layouts:
            raise ValueError(f"size {self.size} has no layout; known sizes: {sorted(self.layouts)}")
        return self


class ControllerConfig(_Model):
    type: Literal["spc", "pfc"] = "spc"
    preset: Literal["A", "B", "hardware", "auto"] = "auto"
    params: dict[str, Any] = Field(default_factory=dict)
    rate_hz: Annotated[float, Field(gt=0, le=200)] = 20.0

    @field_validator("params")
    @classmethod
    def _params(cls, v: dict[str, Any]) -> dict[str, Any]:
        known = {f.name for f in dataclasses.fields(SPCParams)}
        for key in v:
            if key not in known:
                raise ValueError(f"unknown controller parameter {key!r}; known: {', '.join(sorted(known))}")
        return v


class Event(_Model):
    t: Annotated[float, Field(ge=0)]
    action: Literal[
        "takeoff", "goto_start", "enable_controller", "set_target", "metrics_start", "metrics_stop", "land"
    ]
    target: Vec3 | None = None
    height: Annotated[float, Field(gt=0)] | None = None
    duration: Annotated[float, Field(gt=0)] = 3.0

    @model_validator(mode="after")
    def _target(self) -> Event:
        if self.action == "set_target" and self.target is None:
            raise ValueError("set_target needs target: [x, y, z]")
        if self.action != "set_target" and self.target is not None:
            raise ValueError(f"target is only allowed on set_target, not on {self.action}")
        return self


class Obstacle(_Model):
    """An infinitely tall cylinder (the paper's obstacles), projected to xy."""

    x: float
    y: float
    radius: Annotated[float, Field(gt=0)] = 0.15


class Geofence(_Model):
    min: Vec3
    max: Vec3
    margin: Annotated[float, Field(ge=0)] = 0.2
    outside_tolerance: Annotated[float, Field(ge=0)] = 0.3
    on_breach: Literal["land_drone", "land_all"] = "land_drone"

    @model_validator(mode="after")
    def _order(self) -> Geofence:
        for a, lo, hi in zip("xyz", self.min, self.max, strict=True):
            if not hi - lo > 2 * self.margin:
                raise ValueError(f"max.{a} must exceed min.{a} by more than twice the margin ({self.margin} m)")
        return self


class SafetyConfig(_Model):
    r_safety: Annotated[float, Field(ge=0)] = 0.06
    comp_thr: Annotated[float, Field(gt=0)] = 4.0
    max_step: Annotated[float, Field(gt=0)] = 1.0
    link_timeout_s: Annotated[float, Field(gt=0)] = 0.3
    max_speed: Annotated[float, Field(gt=0)] = 4.0
    max_variance: Annotated[float, Field(gt=0)] = 0.05
    battery_launch_v: Annotated[float, Field(gt=0)] = 3.8
    battery_land_v: Annotated[float, Field(gt=0)] = 3.3
    battery_critical_v: Annotated[float, Field(gt=0)] = 3.1
    battery_sustain_s: Annotated[float, Field(ge=0)] = 2.0
    loop_overrun_s: Annotated[float, Field(gt=0)] = 0.3
    keepalive_hz: Annotated[float, Field(gt=1, le=20)] = 10.0  # 1 s firmware timeout: ~9 losses in a row
    land_duration_s: Annotated[float, Field(gt=0)] = 3.0
    lost_drone_radius: Annotated[float, Field(gt=0)] = 0.25
    watchdog: bool = True

    @model_validator(mode="after")
    def _battery(self) -> SafetyConfig:
        if not self.battery_critical_v < self.battery_land_v < self.battery_launch_v:
            raise ValueError("battery thresholds must satisfy battery_critical_v < battery_land_v < battery_launch_v")
        return self


class NoiseConfig(_Model):
    mode: Literal["paper", "lps", "none"] = "lps"
    sigma: Annotated[float, Field(ge=0)] = 0.10
    clip_sigma: Annotated[float, Field(gt=0)] = 5.0
    hold_s: Annotated[float, Field(ge=0)] = 0.0
    tau: Annotated[float, Field(gt=0)] = 0.3
    outlier_rate: Annotated[float, Field(ge=0, le=1)] = 0.007
    bias: Annotated[float, Field(ge=0)] = 0.04


class LatencyConfig(_Model):
    observation_s: Annotated[float, Field(ge=0, le=1)] = 0.02
    setpoint_s: Annotated[float, Field(ge=0, le=1)] = 0.02
    jitter_s: Annotated[float, Field(ge=0, le=0.5)] = 0.01


class SimConfig(_Model):
    llc: Literal["A", "B"] = "A"
    seed: int = 0
    dt: Annotated[float, Field(gt=0, le=0.005)] = 0.005
    noise: NoiseConfig = NoiseConfig()
    latency: LatencyConfig = LatencyConfig()
    loss: Annotated[float, Field(ge=0, lt=1)] = 0.01
    accel_noise: Annotated[float, Field(ge=0)] | None = None


class RadioConfig(_Model):
    """Link settings shared by the real radio and the mocks (the mock delivers estimates at log_rate_hz)."""

    log_rate_hz: Annotated[float, Field(ge=1, le=100)] = 20.0
    connect_timeout_s: Annotated[float, Field(gt=0)] = 10.0
    positioning: Literal["tdoa3", "tdoa2", "twr", "any"] = "tdoa3"
    estimator_timeout_s: Annotated[float, Field(gt=0)] = 10.0
    cache_dir: str | None = None


class FaultSpec(_Model):
    """One injected fault (mock radio / simulation only); interpreted by cfflock.sim.faults."""

    kind: str
    t: Annotated[float, Field(ge=0)]
    drone: str | None = None
    duration: Annotated[float, Field(gt=0)] | None = None
    magnitude: float | None = None
    rate: Annotated[float, Field(ge=0, le=1)] | None = None


class MissionFile(_Model):
    mission: MissionInfo
    drones: list[DroneSpec] | None = None
    flock: FlockGenerator | None = None
    controller: ControllerConfig = ControllerConfig()
    timeline: list[Event]
    obstacles: list[Obstacle] = Field(default_factory=list)
    geofence: Geofence
    safety: SafetyConfig = SafetyConfig()
    sim: SimConfig = SimConfig()
    radio: RadioConfig = RadioConfig()
    metrics_window: tuple[float, float] | None = None
    faults: list[FaultSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _drones_xor_flock(self) -> MissionFile:
        if (self.drones is None) == (self.flock is None):
            raise ValueError("give exactly one of drones: (a list) or flock: (a generator)")
        if self.drones is not None and not self.drones:
            raise ValueError("drones: needs at least one drone")
        if not self.timeline:
            raise ValueError("timeline: needs at least one event")
        return self


@dataclasses.dataclass(frozen=True)
class Drone:
    id: str
    uri: str
    spawn: np.ndarray  # (3,) ground position
    hover: np.ndarray  # (3,) start (hover) position


@dataclasses.dataclass(frozen=True)
class Mission:
    """A validated mission, resolved into arrays: what the loop, the radios and the recorder use."""

    path: Path
    text: str
    spec: MissionFile
    drones: tuple[Drone, ...]
    params: SPCParams
    thresholds: Thresholds
    obstacles: np.ndarray  # (k, 3) [x, y, r]
    fence_min: np.ndarray
    fence_max: np.ndarray
    timeline: tuple[Event, ...]

    @property
    def name(self) -> str:
        return self.spec.mission.name

    @property
    def n(self) -> int:
        return len(self.drones)

    @property
    def rate_hz(self) -> float:
        return self.spec.controller.rate_hz

    @property
    def controller(self) -> str:
        return self.spec.controller.type

    @property
    def llc(self) -> str:
        return self.spec.sim.llc

    @property
    def seed(self) -> int:
        return self.spec.sim.seed

    @property
    def end_time(self) -> float:
        """Last timeline event plus the landing time: after this the loop waits only for touchdown."""
        last = self.timeline[-1]
        return last.t + (last.duration if last.action in ("land", "takeoff", "goto_start") else 0.0)

    def metrics_window(self) -> tuple[float, float]:
        if self.spec.metrics_window is not None:
            return self.spec.metrics_window
        start = next((e.t for e in self.timeline if e.action == "metrics_start"), None)
        stop = next((e.t for e in self.timeline if e.action == "metrics_stop"), None)
        flock = next((e.t for e in self.timeline if e.action == "enable_controller"), 0.0)
        land = next((e.t for e in self.timeline if e.action == "land"), math.inf)
        return (start if start is not None else flock, stop if stop is not None else land)

    def summary_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "path": str(self.path),
            "controller": self.controller,
            "llc": self.llc,
            "seed": self.seed,
            "rate_hz": self.rate_hz,
            "drones": [{"id": d.id, "uri": d.uri} for d in self.drones],
            "fence": {"min": self.fence_min.tolist(), "max": self.fence_max.tolist()},
            "obstacles": self.obstacles.tolist(),
            "thresholds": dataclasses.asdict(self.thresholds),
        }


# --------------------------------------------------------------------------------------------- loading


def _line_of(root: yaml.Node | None, loc: tuple[Any, ...]) -> int | None:
    """1-based line of the deepest YAML node on `loc` (pydantic's error location)."""
    node, line = root, None
    for key in loc:
        if node is None:
            break
        line = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            nxt = None
            for k, v in node.value:
                if str(k.value) == str(key):
                    line, nxt = k.start_mark.line + 1, v
                    break
            node = nxt
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and key < len(node.value):
            node = node.value[key]
        else:
            node = None
    if node is not None:
        line = node.start_mark.line + 1
    return line


def _where(path: Path, loc: tuple[Any, ...], root: yaml.Node | None) -> str:
    key = ".".join(f"[{k}]" if isinstance(k, int) else str(k) for k in loc).replace(".[", "[")
    line = _line_of(root, loc)
    return f"{path}:{line}: {key}" if line else f"{path}: {key}"


def _explain(err: dict[str, Any]) -> str:
    typ, msg = err["type"], err["msg"]
    if typ == "extra_forbidden":
        return "unknown key"
    if typ == "missing":
        return "required key is missing"
    if typ == "literal_error":
        return "expected " + msg.removeprefix("Input should be ")
    if typ in ("tuple_too_short", "tuple_too_long", "too_short", "too_long"):
        return "expected " + msg.removeprefix("Input should be ").replace("Tuple", "a list")
    msg = msg.removeprefix("Value error, ").removeprefix("Input should be ")
    got = err.get("input")
    if typ not in ("value_error", "assertion_error") and not isinstance(got, dict | list):
        return f"expected {msg}, got {got!r}"
    return msg


def load_mission(
    path: str | Path,
    *,
    drones: int | None = None,
    controller: str | None = None,
    llc: str | None = None,
    seed: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> Mission:
    """Load and validate a mission; command-line flags override the file. Raises MissionError."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise MissionError(f"{path}: cannot read mission file ({exc.strerror or exc})") from None
    try:
        root = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionError(f"{where}: not valid YAML ({problem})") from None
    if not isinstance(data, dict):
        raise MissionError(f"{path}: expected a YAML mapping with mission:, timeline:, geofence: ...")
    data = _apply_overrides(path, data, drones, controller, llc, seed, overrides or {})
    try:
        spec = MissionFile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(k for k in err["loc"] if not (isinstance(k, str) and "[" in k))
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            loc, err = loc[:-1], {**err, "type": "value_error", "msg": f"expected a list of more values "
                                  f"(item {loc[-1]} is missing), e.g. [x, y, z]"}
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise MissionError(f"{_where(path, loc, root)}: {_explain(err)}{more}") from None
    return _resolve(path, text, spec, root)


def _apply_overrides(path, data, drones, controller, llc, seed, overrides) -> dict[str, Any]:
    data = dict(data)
    if drones is not None:
        if not isinstance(data.get("flock"), dict):
            raise MissionError(f"{path}: --drones needs a mission with a flock: generator, this one lists drones:")
        data["flock"] = {**data["flock"], "size": drones}
    if controller is not None:
        data["controller"] = {**(data.get("controller") or {}), "type": controller}
    if llc is not None or seed is not None:
        sim = dict(data.get("sim") or {})
        if llc is not None:
            sim["llc"] = llc
        if seed is not None:
            sim["seed"] = seed
        data["sim"] = sim
    for dotted, value in overrides.items():
        node = data
        *parents, leaf = dotted.split(".")
        for p in parents:
            node[p] = dict(node.get(p) or {})
            node = node[p]
        node[leaf] = value
    return data


def _grid(layout: GridLayout, n: int) -> np.ndarray:
    i = np.arange(n)
    return np.stack(
        [(i % layout.columns) * layout.spacing + layout.origin[0],
         (i // layout.columns) * layout.spacing + layout.origin[1]],
        axis=1,
    )


def _make_drones(spec: MissionFile) -> tuple[Drone, ...]:
    if spec.drones is not None:
        takeoff = next((e.height for e in spec.timeline if e.action == "takeoff" and e.height), 1.0)
        return tuple(
            Drone(d.id, d.uri, np.array(d.initial_position, float), np.array([*d.initial_position[:2], takeoff]))
            for d in spec.drones
        )
    f = spec.flock
    assert f is not None
    lay = f.layouts[f.size]
    rng = np.random.default_rng(spec.sim.seed + 7919)  # the start jitter is part of the seeded scenario
    spawn_xy, hover_xy = _grid(lay.spawn, f.size), _grid(lay.hover, f.size)
    jitter = rng.uniform(-f.jitter, f.jitter, size=(f.size, 3))
    out = []
    for i in range(f.size):
        hover = np.array([*(hover_xy[i] + jitter[i, :2]), f.hover_z + f.z_alternate * (i % 2) + jitter[i, 2]])
        out.append(Drone(f.id_template.format(i=i), f.uri_template.format(i=i), np.array([*spawn_xy[i], 0.0]), hover))
    return tuple(out)


def _resolve(path: Path, text: str, spec: MissionFile, root: yaml.Node | None) -> Mission:
    def fail(loc: tuple[Any, ...], msg: str) -> MissionError:
        return MissionError(f"{_where(path, loc, root)}: {msg}")

    drones = _make_drones(spec)
    dkey = "drones" if spec.drones is not None else "flock"
    ids: dict[str, int] = {}
    uris: dict[str, int] = {}
    for i, d in enumerate(drones):
        if d.id in ids:
            raise fail((dkey, i, "id"), f"duplicate drone id {d.id!r} (also drone {ids[d.id]}); ids must be unique")
        if d.uri in uris:
            raise fail((dkey, i, "uri"), f"duplicate URI {d.uri!r} (also drone {uris[d.uri]}); each drone needs "
                       "its own radio address")
        ids[d.id], uris[d.uri] = i, i

    c = spec.controller
    name = spec.sim.llc if c.preset == "auto" else c.preset
    try:
        params = preset(name, **c.params)
    except (TypeError, ValueError) as exc:
        raise fail(("controller", "params"), str(exc)) from None
    r_obs = spec.obstacles[0].radius if spec.obstacles else 0.15
    thresholds = Thresholds.from_radii(params.r_drone, r_obs, spec.safety.r_safety, spec.safety.comp_thr)

    fence = spec.geofence
    lo, hi = np.array(fence.min, float), np.array(fence.max, float)
    inner_lo, inner_hi = lo + fence.margin, hi - fence.margin
    for i, d in enumerate(drones):
        for what, p in (("initial_position", d.spawn), ("start (hover) position", d.hover)):
            ground_ok = what == "initial_position"
            check_lo = np.array([inner_lo[0], inner_lo[1], lo[2] if ground_ok else inner_lo[2]])
            if np.any(p < check_lo) or np.any(p > inner_hi):
                where = (dkey, i, "initial_position") if spec.drones is not None else ("flock", "layouts")
                raise fail(where, f"{what} {np.round(p, 3).tolist()} of drone {d.id} is outside the geofence "
                           f"(min {list(fence.min)}, max {list(fence.max)}, margin {fence.margin} m)")
    for what, pts in (("initial_position", np.array([d.spawn for d in drones])),
                      ("start (hover) position", np.array([d.hover for d in drones]))):
        if len(pts) > 1:
            dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
            a, b = np.unravel_index(np.argmin(dist), dist.shape)
            if dist[a, b] < thresholds.dist_thr:
                where = (dkey, int(max(a, b))) if spec.drones is not None else ("flock", "layouts")
                raise fail(where, f"{what}s of {drones[a].id} and {drones[b].id} are {dist[a, b]:.3f} m apart; "
                           f"expected at least dist_thr = {thresholds.dist_thr:.2f} m")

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
            if "enable_controller" not in actions[:i + 1]:
                raise fail(("timeline", i), "set_target before enable_controller; enable the controller first")

    for i, o in enumerate(spec.obstacles):
        if not (lo[0] <= o.x <= hi[0] and lo[1] <= o.y <= hi[1]):
            raise fail(("obstacles", i), f"obstacle at ({o.x}, {o.y}) is outside the geofence")
    for i, f in enumerate(spec.faults):
        if f.drone is not None and f.drone not in ids:
            raise fail(("faults", i, "drone"), f"no drone with id {f.drone!r}; ids: {', '.join(ids)}")
    _check_faults(spec, fail)
    _check_radio_budget(spec, drones, fail)

    obstacles = np.array([[o.x, o.y, o.radius] for o in spec.obstacles], float).reshape(-1, 3)
    return Mission(path, text, spec, drones, params, thresholds, obstacles, lo, hi, tuple(spec.timeline))


def _check_faults(spec: MissionFile, fail) -> None:
    try:
        from cfflock.sim.faults import FAULT_KINDS
    except ImportError:  # the fault injector is optional at load time
        return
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
        m = re.match(r"^radio://([^/]+)/", d.uri)
        if m:
            per_radio[m.group(1)] += 1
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
