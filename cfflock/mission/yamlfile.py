"""Reading a mission's YAML safely, and finding where a key sits in it.

A mission file is refused before parsing when it is too big or not UTF-8, and after parsing when it
repeats a key (YAML would silently keep the last value: a second `geofence:` block would win) or when its
aliases expand to more nodes than any mission has (a "billion laughs" file). Every error names the line.
"""

from __future__ import annotations

import copy
import os
import stat
from pathlib import Path
from typing import Any

import yaml

from cfflock.errors import MissionError

MAX_FILE_BYTES = 1_000_000
MAX_NODES = 200_000  # scalars and collections after alias expansion; a 1000-drone list is ~10k


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a repeated key in one mapping, naming both lines."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        first: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                seen = first.get(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, "a mapping key must be a plain value", key_node.start_mark) from None
            if seen is not None:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first at line {seen})", key_node.start_mark)
            first[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _expanded_size(node: yaml.Node, memo: dict[int, int]) -> int:
    if id(node) in memo:
        return memo[id(node)]
    memo[id(node)] = 1  # a recursive alias counts once, then the sum below replaces it
    if isinstance(node, yaml.MappingNode):
        size = 1 + sum(_expanded_size(k, memo) + _expanded_size(v, memo) for k, v in node.value)
    elif isinstance(node, yaml.SequenceNode):
        size = 1 + sum(_expanded_size(v, memo) for v in node.value)
    else:
        size = 1
    memo[id(node)] = min(size, MAX_NODES + 1)
    return memo[id(node)]


#: the last files read, by (device, inode, size, mtime): a batch or a test suite loads the same mission hundreds
#: of times, and parsing it is most of a load (pure-Python YAML, ~25 ms for hover9). Data goes out deep-copied.
_CACHE: dict[tuple[int, int, int, int], tuple[str, yaml.Node | None, Any]] = {}
_CACHE_FILES = 32


def read_yaml(path: Path) -> tuple[str, yaml.Node | None, Any]:
    """(text, composed root node for line numbers, data); raises MissionError naming the file and line."""
    try:
        mode = path.stat().st_mode if path.exists() else 0
        if mode and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):  # a FIFO or a device would block in open()
            raise MissionError(f"{path}: not a regular file (a pipe or a device); expected a YAML file")
        with path.open("rb") as fh:
            st = os.fstat(fh.fileno())
            key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
            if key in _CACHE:
                text, root, data = _CACHE[key]
                return text, root, copy.deepcopy(data)
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise MissionError(f"{path}: cannot read mission file ({exc.strerror or exc})") from None
    text, root, data = _parse(path, raw)
    if len(_CACHE) >= _CACHE_FILES:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (text, root, data)
    return text, root, copy.deepcopy(data)


def _parse(path: Path, raw: bytes) -> tuple[str, yaml.Node | None, Any]:
    if len(raw) > MAX_FILE_BYTES:
        raise MissionError(f"{path}: mission file is over {MAX_FILE_BYTES // 1_000_000} MB; expected a mission "
                           "of a few kB (is this the right file?)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise MissionError(f"{path}:{line}: not UTF-8 text (byte 0x{raw[exc.start]:02x}); save the file as "
                           "UTF-8") from None
    try:
        loader = _UniqueKeyLoader(text)  # composed once: the node tree gives line numbers and the data
        try:
            root = loader.get_single_node()
            if root is not None and _expanded_size(root, {}) > MAX_NODES:
                raise MissionError(f"{path}: its aliases expand to more than {MAX_NODES} YAML nodes; expected a "
                                   "mission of a few thousand")
            data = loader.construct_document(root) if root is not None else None
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionError(f"{where}: not valid YAML ({problem})") from None
    except RecursionError:
        raise MissionError(f"{path}: nested too deeply to be a mission") from None
    return text, root, data


def line_of(root: yaml.Node | None, loc: tuple[Any, ...]) -> int | None:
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


def key_path(loc: tuple[Any, ...]) -> str:
    """('drones', 2, 'uri') -> 'drones[2].uri'."""
    return ".".join(f"[{k}]" if isinstance(k, int) else str(k) for k in loc).replace(".[", "[")


def locate(path: Path, loc: tuple[Any, ...], root: yaml.Node | None) -> str:
    line = line_of(root, loc)
    return f"{path}:{line}: {key_path(loc)}" if line else f"{path}: {key_path(loc)}"
