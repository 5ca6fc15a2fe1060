"""Loading a mission: YAML with line numbers, validation into one-line errors, command-line overrides.

Every problem is one `MissionError` line naming the file, the key path (with the line where the YAML has
one) and what was expected, so the CLI prints it and exits 2 instead of showing a traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from cfflock.errors import MissionError, UsageError
from cfflock.mission.location import locate
from cfflock.mission.model import Mission
from cfflock.mission.resolve import resolve
from cfflock.mission.schema import MissionFile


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
        raise MissionError(f"{locate(path, loc, root)}: {_explain(err)}{more}") from None
    return resolve(path, text, spec, root)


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


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """`--set KEY=VALUE` options as {dotted key: YAML value}; applied by `load_mission(overrides=...)`."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. --set controller.rate_hz=50")
        key, value = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(value)
    return out
