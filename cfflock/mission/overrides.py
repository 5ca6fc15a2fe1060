"""Command-line changes to a mission: `--set dotted.key=value` and the flags (--drones, --controller, --llc,
--seed) that edit the parsed YAML before validation, so they meet exactly the checks a file meets."""

from __future__ import annotations

from typing import Any

import yaml

from cfflock.errors import MissionError, UsageError
from cfflock.mission.yamlfile import _expanded_size

MAX_VALUE_CHARS = 100_000  # a --set value: a timeline of a few hundred events fits
MAX_VALUE_NODES = 20_000  # YAML nodes after alias expansion (the mission file's own cap is 200 000)


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """`--set KEY=VALUE` options as {dotted key: YAML value} (safe YAML: tags such as !!python are refused)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key or any(not part for part in key.split(".")):
            raise UsageError(f"--set {item!r}: expected KEY=VALUE with a dotted key, e.g. --set controller.rate_hz=50")
        if len(value) > MAX_VALUE_CHARS:
            raise UsageError(f"--set {key}=...: the value is {len(value)} characters; expected at most "
                             f"{MAX_VALUE_CHARS} (put a long value in the mission file)")
        try:
            root = yaml.compose(value, Loader=yaml.SafeLoader)
            if root is not None and _expanded_size(root, {}) > MAX_VALUE_NODES:  # an alias bomb
                raise UsageError(f"--set {key}=...: its aliases expand to more than {MAX_VALUE_NODES} YAML nodes; "
                                 "expected a value of a few")
            out[key] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise UsageError(f"--set {item!r}: the value is not valid YAML ({problem}); quote text, e.g. "
                             f"--set '{key}=\"...\"'") from None
    return out


def _step(node: Any, part: str, dotted: str, create: bool) -> Any:
    """The child `part` of a mapping (created when missing) or a list (by index)."""
    if isinstance(node, dict):
        child = node.get(part)
        if child is None and create:
            child = node[part] = {}
        elif isinstance(child, dict):
            child = node[part] = dict(child)
        elif isinstance(child, list):
            child = node[part] = list(child)
        return child
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise UsageError(f"--set {dotted}: {part!r} is not an index of a list of {len(node)}")
        child = node[int(part)]
        if isinstance(child, dict):
            child = node[int(part)] = dict(child)
        return child
    raise UsageError(f"--set {dotted}: cannot go into {part!r}, the key above it holds a value, not a section")


def apply_overrides(path: Any, data: dict[str, Any], drones: int | None, controller: str | None,
                    llc: str | None, seed: int | None, overrides: dict[str, Any]) -> dict[str, Any]:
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
        node: Any = data
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = _step(node, p, dotted, create=True)
        if isinstance(node, dict):
            node[leaf] = value
        elif isinstance(node, list) and leaf.isdigit() and int(leaf) < len(node):
            node[int(leaf)] = value
        else:
            _step(node, leaf, dotted, create=False)  # raises the right message
    return data


def override_at(loc: tuple[Any, ...], overrides: dict[str, Any]) -> str | None:
    """The --set key an error location comes from, if any (the YAML has no line for it)."""
    parts = tuple(str(k) for k in loc)
    for dotted in overrides:
        key = tuple(dotted.split("."))
        if parts[: len(key)] == key or key[: len(parts)] == parts:
            return dotted
    return None
