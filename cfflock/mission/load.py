"""Loading a mission: YAML with line numbers, validation into one-line errors, command-line overrides.

Every problem is one `MissionError` line naming the file, the key path (with the line where the YAML has
one) and what was expected, so the CLI prints it and exits 2 instead of showing a traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from cfflock.controllers_registry import CodePolicy, code_policy
from cfflock.errors import MissionError
from cfflock.mission.model import Mission
from cfflock.mission.overrides import apply_overrides, override_at
from cfflock.mission.resolve import resolve
from cfflock.mission.schema import MissionFile
from cfflock.mission.yamlfile import key_path, locate, read_yaml

UNION_TAGS = ("drone-list", "drone-file")  # pydantic's names for the branches of `drones:`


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
        shown = repr(got)
        return f"expected {msg}, got {shown if len(shown) <= 80 else shown[:77] + '...'}"
    return msg


def load_mission(
    path: str | Path,
    *,
    drones: int | None = None,
    controller: str | None = None,
    llc: str | None = None,
    seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    code: CodePolicy = "import",
) -> Mission:
    """Load and validate a mission; command-line flags override the file. Raises MissionError/UsageError.
    `code`: what to do with a controller that is a module or a file (cfflock.controllers_registry.code_policy):
    a caller loading a mission it did not write passes "refuse" (or "name" to validate it without running it)."""
    with code_policy(code):
        return _load(Path(path), drones, controller, llc, seed, overrides)


def _load(path: Path, drones: int | None, controller: str | None, llc: str | None, seed: int | None,
          overrides: dict[str, Any] | None) -> Mission:
    path = Path(path)
    text, root, data = read_yaml(path)
    if not isinstance(data, dict):
        raise MissionError(f"{path}: expected a YAML mapping with mission:, timeline:, geofence: ...")
    overrides = overrides or {}
    data = apply_overrides(path, data, drones, controller, llc, seed, overrides)
    try:
        spec = MissionFile.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(k for k in err["loc"] if not (isinstance(k, str) and ("[" in k or k in UNION_TAGS)))
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            loc, err = loc[:-1], {**err, "type": "value_error", "msg": f"expected a list of more values "
                                  f"(item {loc[-1]} is missing), e.g. [x, y, z]"}
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        dotted = override_at(loc, overrides)
        if dotted is None:
            where = locate(path, loc, root)
        else:  # the key came from the command line: name the option, not a line of the file
            where = f"--set {dotted}" + ("" if [str(k) for k in loc] == dotted.split(".") else f": {key_path(loc)}")
        raise MissionError(f"{where}: {_explain(err)}{more}") from None
    return resolve(path, text, spec, root)
