"""The mission file's schema (pydantic v2): every key, its type, bounds and default.

Unknown keys are errors (`extra="forbid"`); models are frozen. Cross-checks that need more than one key
(geometry, the timeline's order, radio budgets) live in `cfflock.mission.resolve`.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from cfflock.controller import SPCParams

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]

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
