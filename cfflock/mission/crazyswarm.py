"""A lab's Crazyswarm2 `crazyflies.yaml` as a mission's drones (`drones: {crazyswarm: path}`).

The file is read as Crazyswarm2 reads it: `robots:` maps a name to `enabled`, `uri`, `initial_position` and
`type`; a key a robot lacks comes from its entry in `robot_types:`. Disabled robots are left out. Keys
cfflock does not use (firmware_params, firmware_logging, motion_capture, `all:`, ...) are accepted and
ignored, so the lab's file works unchanged; a mistake in the keys it does use names that file, its line and
the key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from cfflock.errors import MissionError
from cfflock.mission.schema import DroneSpec
from cfflock.mission.yamlfile import locate, read_yaml


class _Robot(BaseModel):
    model_config = ConfigDict(extra="allow", allow_inf_nan=False)

    enabled: bool = True
    type: str | None = None
    uri: str | None = None
    initial_position: Any = None


class _File(BaseModel):
    model_config = ConfigDict(extra="allow")

    fileversion: int | None = None
    robots: dict[str, _Robot]
    robot_types: dict[str, dict[str, Any]] = Field(default_factory=dict)


def _explain(err: dict[str, Any], key: str) -> str:
    """pydantic's error on a robot's `key`, in the words of the mission errors."""
    typ, loc = err["type"], err["loc"]
    if typ == "missing" and len(loc) == 1:
        example = "uri: radio://0/80/2M/E7E7E7E701" if key == "uri" else "initial_position: [0.0, 0.0, 0.0]"
        return f"no {key} in the robot nor in its robot_types entry; expected e.g. {example}"
    if typ == "missing":  # a short list: pydantic names the missing item
        return f"{key}: expected a list of 3 numbers [x, y, z] (item {loc[-1]} is missing)"
    if typ in ("tuple_too_short", "tuple_too_long"):
        return f"{key}: expected a list of 3 numbers [x, y, z], got {err.get('input')!r}"
    what = "robot name" if key == "id" else key
    return f"{what}: " + err["msg"].removeprefix("Value error, ").removeprefix("Input should be ")


#: the keys of a Crazyswarm2 file cfflock reads; any other is named by `check` as not used
USED_KEYS = {"fileversion", "robots", "robot_types"}


def load_robots(mission_path: Path, ref: str) -> tuple[Path, list[DroneSpec], list[str]]:
    """The enabled robots of the Crazyswarm2 file `ref` (relative to the mission) as DroneSpecs, and notes on
    what was left out (disabled robots) or is not used (the file's other sections)."""
    path = (mission_path.parent / ref) if not Path(ref).is_absolute() else Path(ref)
    _, root, data = read_yaml(path)
    if not isinstance(data, dict):
        raise MissionError(f"{path}: expected a Crazyswarm2 crazyflies.yaml with robots: and robot_types:")
    try:
        f = _File.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise MissionError(f"{locate(path, tuple(err['loc']), root)}: {err['msg'].removeprefix('Input should be ')}"
                           ) from None
    out = []
    notes = [f"{path.name}: robot {name} left out (enabled: false)" for name, r in f.robots.items() if not r.enabled]
    unused = sorted(f"{k} ({', '.join(map(str, data[k]))})" if isinstance(data[k], dict) and data[k] else str(k)
                    for k in data if k not in USED_KEYS)
    if unused:
        notes.append(f"{path.name}: not used by cfflock: {', '.join(unused)}")
    for name, robot in f.robots.items():
        if not robot.enabled:
            continue
        if robot.type is not None and robot.type not in f.robot_types:
            raise MissionError(f"{locate(path, ('robots', name, 'type'), root)}: no robot type {robot.type!r} "
                               f"in robot_types; known: {', '.join(f.robot_types) or 'none'}")
        defaults = f.robot_types.get(robot.type or "", {})
        fields = {"id": name, "uri": robot.uri or defaults.get("uri"),
                  "initial_position": robot.initial_position if robot.initial_position is not None
                  else defaults.get("initial_position")}
        try:
            out.append(DroneSpec.model_validate({k: v for k, v in fields.items() if v is not None}))
        except ValidationError as exc:
            err = exc.errors()[0]
            key = err["loc"][0] if err["loc"] else "id"
            absent = err["type"] == "missing" and len(err["loc"]) == 1
            loc = ("robots", name) if key == "id" or absent else ("robots", name, key)
            raise MissionError(f"{locate(path, loc, root)}: {_explain(err, str(key))}") from None
    if not out:
        raise MissionError(f"{locate(path, ('robots',), root)}: no enabled robot; expected at least one with "
                           "enabled: true")
    return path, out, notes
