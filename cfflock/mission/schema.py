"""The mission file's schema (pydantic v2): every key, its type, bounds and default.

Unknown keys are errors (`extra="forbid"`); models are frozen. Every number is finite (no NaN, no inf:
`allow_inf_nan=False`), never a YAML boolean (`yes` is not 1.0), and bounded by what a flight can be
(the `LIMITS` below), so a typo can neither pass as unsafe nor keep a simulation running for ever.
Cross-checks that need more than one key (geometry, the timeline's order, radio budgets) live in
`cfflock.mission.resolve`.
"""

from __future__ import annotations

import re
import types
import typing
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationInfo, field_validator, model_validator

from cfflock import controllers_registry as registry
from cfflock.controller import SPC_LIMITS

#: what a flight can be: beyond these a value is a typo, not a plan
MAX_MISSION_S = 3600.0  # a timeline event, fault time or duration (a Crazyflie battery lasts ~7 min)
MAX_MOVE_S = 120.0  # one take-off, go-to or landing
MAX_COORD_M = 1000.0  # any coordinate
MAX_DRONES = 1000

Coord = Annotated[float, Field(ge=-MAX_COORD_M, le=MAX_COORD_M)]
Vec3 = tuple[Coord, Coord, Coord]
Vec2 = tuple[Coord, Coord]

#: SPC's and PFC's controller.params limits (kept under this name; every controller has its own `param_limits`)
PARAM_LIMITS: dict[str, tuple[float, float]] = dict(SPC_LIMITS)

#: radio://<index or serial>/<channel>/<datarate>/<address>[?rate_limit=N] (cflib's radiodriver.parse_uri)
RADIO_URI = re.compile(r"^radio://(?P<dongle>[0-9]{1,2}|[0-9A-Fa-f]{8,16})/(?P<channel>[0-9]{1,3})/"
                       r"(?P<rate>250K|1M|2M)/(?P<address>[0-9A-Fa-f]{1,10})(\?rate_limit=[0-9]+)?$")
UDP_URI = re.compile(r"^udp://(?P<host>[A-Za-z0-9_.:-]+):(?P<port>[0-9]{1,5})$")
OTHER_URI = re.compile(r"^(usb://[0-9]{1,2}|sim://[0-9]{1,4})$")


def _takes_bool(annotation: Any) -> bool:
    if annotation is bool:
        return True
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_takes_bool(a) for a in typing.get_args(annotation))
    return annotation is Any


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_numbers(cls, v: Any, info: ValidationInfo) -> Any:
        """YAML reads yes/no/on/off as booleans; pydantic would take them as 1.0 and 0.0."""
        if isinstance(v, bool) and info.field_name and not _takes_bool(cls.model_fields[info.field_name].annotation):
            raise ValueError(f"expected a value, not the boolean {str(v).lower()}")
        return v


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
        m = RADIO_URI.match(v)
        if m and int(m["channel"]) <= 125:
            return v
        u = UDP_URI.match(v)
        if (u and 0 < int(u["port"]) < 65536) or OTHER_URI.match(v):
            return v
        raise ValueError(f"expected a cflib URI such as radio://0/80/2M/E7E7E7E701 (dongle index or serial, "
                         f"channel 0-125, 250K/1M/2M, address), udp://127.0.0.1:19850 or sim://0, got {v!r}")


class GridLayout(_Model):
    columns: Annotated[int, Field(gt=0, le=MAX_DRONES)]
    spacing: Annotated[float, Field(gt=0, le=100)]
    origin: Vec2


class SizeLayout(_Model):
    spawn: GridLayout
    hover: GridLayout


class FlockGenerator(_Model):
    """Drones generated per flock size: the paper's grids where `layouts` names the size (spc-notes §5.2),
    a generated grid for any other size (cfflock.mission.layout)."""

    size: Annotated[int, Field(gt=0, le=MAX_DRONES)]
    layouts: dict[Annotated[int, Field(gt=0, le=MAX_DRONES)], SizeLayout] = Field(default_factory=dict)
    spacing: Annotated[float, Field(ge=0.1, le=100)] | None = None  # generated grids; default >= 0.5 m
    centre: Vec2 | None = None  # of generated grids; default: the first target, else the fence's centre
    uri_template: str = "sim://{i}"
    id_template: str = "cf{i:02d}"
    hover_z: Annotated[float, Field(gt=0, le=100)] = 2.0
    z_alternate: Annotated[float, Field(ge=-10, le=10)] = 0.2
    jitter: Annotated[float, Field(ge=0, le=1)] = 0.15

    @field_validator("uri_template", "id_template")
    @classmethod
    def _template(cls, v: str) -> str:
        """Only `{i}` or `{i:03d}`-style fields: a format string may otherwise reach into Python objects."""
        fields = re.findall(r"\{[^}]*\}", v)
        if not fields or any(not re.fullmatch(r"\{i(:0?[0-9]?d)?\}", x) for x in fields):
            raise ValueError(f"expected a template with {{i}} (or {{i:02d}}) for the drone's index, got {v!r}")
        return v


class CrazyswarmDrones(_Model):
    """`drones: {crazyswarm: crazyflies.yaml}`: the drones of a lab's Crazyswarm2 file (relative to the mission)."""

    crazyswarm: Annotated[str, Field(min_length=1)]


class ControllerConfig(_Model):
    """Which controller flies the flock (a registry name, cfflock.controllers_registry) and its parameters.

    `params` are checked against the chosen controller's `Params` fields, types and limits, so a typo is one
    line naming the key; `preset: auto` is the controller's own choice for `sim.llc` (SPC/PFC: A or B)."""

    type: Annotated[str, Field(min_length=1, max_length=300)] = "spc"
    preset: Annotated[str, Field(min_length=1, max_length=100)] = "auto"
    params: dict[str, Any] = Field(default_factory=dict)
    rate_hz: Annotated[float, Field(gt=0, le=200)] = 20.0
    # the controller is a guest (cfflock.flight.guest): a step may take this long before the loop holds the flock
    # (default two control periods); one that has not returned after hang_s lands the flock
    deadline_s: Annotated[float, Field(gt=0, le=10)] | None = None
    hang_s: Annotated[float, Field(gt=0, le=60)] = 1.0

    @field_validator("type")
    @classmethod
    def _type(cls, v: str) -> str:
        registry.lookup(v)  # ValueError: unknown name, or a module that does not load
        return v

    @field_validator("preset")
    @classmethod
    def _preset(cls, v: str, info: ValidationInfo) -> str:
        name = info.data.get("type")
        entry = registry.lookup(name) if name is not None else None  # None: the type's own error is reported
        if entry is not None and entry.imported:  # a plug-in named only (check): its presets are unknown
            registry.check_preset(entry.cls, v, name)
        return v

    @field_validator("params")
    @classmethod
    def _params(cls, v: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        name = info.data.get("type")
        entry = registry.lookup(name) if name is not None else None
        if entry is not None and entry.imported:
            registry.check_params(entry.cls, v, name)
        return v


class Event(_Model):
    t: Annotated[float, Field(ge=0, le=MAX_MISSION_S)]
    action: Literal[
        "takeoff", "goto_start", "enable_controller", "set_target", "metrics_start", "metrics_stop", "land"
    ]
    target: Vec3 | None = None
    height: Annotated[float, Field(gt=0, le=100)] | None = None
    duration: Annotated[float, Field(gt=0, le=MAX_MOVE_S)] = 3.0

    @model_validator(mode="after")
    def _target(self) -> Event:
        if self.action == "set_target" and self.target is None:
            raise ValueError("set_target needs target: [x, y, z]")
        if self.action != "set_target" and self.target is not None:
            raise ValueError(f"target is only allowed on set_target, not on {self.action}")
        return self


class Obstacle(_Model):
    """An infinitely tall cylinder (the paper's obstacles), projected to xy."""

    x: Coord
    y: Coord
    radius: Annotated[float, Field(gt=0, le=MAX_COORD_M)] = 0.15


class Geofence(_Model):
    min: Vec3
    max: Vec3
    margin: Annotated[float, Field(ge=0, le=5)] = 0.2
    outside_tolerance: Annotated[float, Field(ge=0, le=1)] = 0.3
    on_breach: Literal["land_drone", "land_all"] = "land_drone"

    @model_validator(mode="after")
    def _order(self) -> Geofence:
        for a, lo, hi in zip("xyz", self.min, self.max, strict=True):
            if not hi - lo > 2 * self.margin:
                raise ValueError(f"max.{a} must exceed min.{a} by more than twice the margin ({self.margin} m)")
        return self


class SafetyConfig(_Model):
    r_safety: Annotated[float, Field(ge=0, le=1)] = 0.06
    comp_thr: Annotated[float, Field(gt=0, le=MAX_COORD_M)] = 4.0
    max_step: Annotated[float, Field(gt=0, le=5)] = 1.0  # m per tick a set-point may move
    # the firmware levels out after 0.5 s and cuts the motors 2 s after the last set-point: a drone silent
    # for longer than 2 s is on the floor whatever the ground station believes
    link_timeout_s: Annotated[float, Field(gt=0, le=2)] = 0.3
    max_speed: Annotated[float, Field(gt=0, le=20)] = 4.0
    max_variance: Annotated[float, Field(gt=0, le=1)] = 0.05
    # preflight: a drone's converged estimate farther than this from its initial_position is no-go (a swapped
    # address or placement, a wrong anchor position); null: not checked
    placement_m: Annotated[float, Field(gt=0, le=5)] | None = 0.3
    battery_launch_v: Annotated[float, Field(ge=2.5, le=4.5)] = 3.8
    battery_land_v: Annotated[float, Field(ge=2.5, le=4.5)] = 3.3
    battery_critical_v: Annotated[float, Field(ge=2.5, le=4.5)] = 3.1
    battery_sustain_s: Annotated[float, Field(ge=0, le=60)] = 2.0
    loop_overrun_s: Annotated[float, Field(gt=0, le=2)] = 0.3
    keepalive_hz: Annotated[float, Field(gt=1, le=20)] = 10.0  # 1 s firmware timeout: ~9 losses in a row
    land_duration_s: Annotated[float, Field(gt=0, le=MAX_MOVE_S)] = 3.0
    lost_drone_radius: Annotated[float, Field(gt=0, le=5)] = 0.25
    # the firmware's emergency-stop watchdog (a 1 s dead-man switch): off by default, it dropped every drone of a
    # link down 1 s or a ground station paused 1 s (docs/safety.md, "When a link stays down")
    watchdog: bool = False

    @model_validator(mode="after")
    def _battery(self) -> SafetyConfig:
        if not self.battery_critical_v < self.battery_land_v < self.battery_launch_v:
            raise ValueError("battery thresholds must satisfy battery_critical_v < battery_land_v < battery_launch_v")
        return self


class NoiseConfig(_Model):
    mode: Literal["paper", "lps", "none"] = "lps"
    sigma: Annotated[float, Field(ge=0, le=1)] = 0.10
    clip_sigma: Annotated[float, Field(gt=0, le=100)] = 5.0
    hold_s: Annotated[float, Field(ge=0, le=60)] = 0.0
    tau: Annotated[float, Field(gt=0, le=60)] = 0.3
    outlier_rate: Annotated[float, Field(ge=0, le=1)] = 0.007
    bias: Annotated[float, Field(ge=0, le=1)] = 0.04


class LatencyConfig(_Model):
    observation_s: Annotated[float, Field(ge=0, le=1)] = 0.02
    setpoint_s: Annotated[float, Field(ge=0, le=1)] = 0.02
    jitter_s: Annotated[float, Field(ge=0, le=0.5)] = 0.01


class SimConfig(_Model):
    llc: Literal["A", "B"] = "A"
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    dt: Annotated[float, Field(ge=1e-4, le=0.005)] = 0.005
    noise: NoiseConfig = NoiseConfig()
    latency: LatencyConfig = LatencyConfig()
    loss: Annotated[float, Field(ge=0, lt=1)] = 0.01
    accel_noise: Annotated[float, Field(ge=0, le=100)] | None = None


class RadioConfig(_Model):
    """Link settings shared by the real radio and the mocks (the mock delivers estimates at log_rate_hz)."""

    log_rate_hz: Annotated[float, Field(ge=1, le=100)] = 20.0
    connect_timeout_s: Annotated[float, Field(gt=0, le=300)] = 10.0
    positioning: Literal["tdoa3", "tdoa2", "twr", "any"] = "tdoa3"
    estimator_timeout_s: Annotated[float, Field(gt=0, le=300)] = 10.0
    cache_dir: str | None = None
    # how the flock's set-points reach the drones (docs/safety.md, "When a link stays down"): high-level go_to
    # moves of go_to_s each tick (a drone that stops hearing the ground station finishes its move and holds
    # there), or streamed position set-points (the firmware's commander watchdog drops a drone 2 s after the
    # last one; the paper's LLC models follow these)
    setpoints: Literal["go_to", "stream"] = "go_to"
    go_to_s: Annotated[float, Field(gt=0, le=10)] = 0.25


class FaultSpec(_Model):
    """One injected fault (mock radio / simulation only); interpreted by cfflock.sim.faults."""

    kind: str
    t: Annotated[float, Field(ge=0, le=MAX_MISSION_S)]
    drone: str | None = None
    duration: Annotated[float, Field(gt=0, le=MAX_MISSION_S)] | None = None
    magnitude: Annotated[float, Field(ge=0, le=100)] | None = None
    rate: Annotated[float, Field(ge=0, le=1)] | None = None


class MissionFile(_Model):
    mission: MissionInfo
    drones: Annotated[
        Annotated[Annotated[list[DroneSpec], Field(max_length=MAX_DRONES)], Tag("drone-list")]
        | Annotated[CrazyswarmDrones, Tag("drone-file")],
        Discriminator(lambda v: "drone-file" if isinstance(v, dict | CrazyswarmDrones) else "drone-list"),
    ] | None = None
    flock: FlockGenerator | None = None
    controller: ControllerConfig = ControllerConfig()
    timeline: list[Event]
    obstacles: list[Obstacle] = Field(default_factory=list)
    geofence: Geofence
    safety: SafetyConfig = SafetyConfig()
    sim: SimConfig = SimConfig()
    radio: RadioConfig = RadioConfig()
    metrics_window: tuple[Annotated[float, Field(ge=0, le=MAX_MISSION_S)],
                          Annotated[float, Field(ge=0, le=MAX_MISSION_S)]] | None = None
    faults: list[FaultSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _drones_xor_flock(self) -> MissionFile:
        if (self.drones is None) == (self.flock is None):
            raise ValueError("give exactly one of drones: (a list) or flock: (a generator)")
        if self.metrics_window is not None and not self.metrics_window[0] < self.metrics_window[1]:
            raise ValueError(f"metrics_window {list(self.metrics_window)}: expected [start, end] with start < end")
        return self

    @field_validator("drones")
    @classmethod
    def _some_drones(cls, v: list[DroneSpec] | CrazyswarmDrones | None) -> list[DroneSpec] | CrazyswarmDrones | None:
        if isinstance(v, list) and not v:
            raise ValueError("expected at least one drone")
        return v

    @field_validator("timeline")
    @classmethod
    def _some_events(cls, v: list[Event]) -> list[Event]:
        if not v:
            raise ValueError("expected at least one event (takeoff first, land last)")
        return v
