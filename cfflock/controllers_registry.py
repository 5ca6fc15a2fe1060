"""Controllers by name: the built-ins, installed packages (entry-point group ``cfflock.controllers``) and
``package.module:Name`` or ``path/to/file.py:Name``.

Why here and not in `cfflock.controller`: finding installed packages reads their metadata and importing a
user's module runs its code, which the pure controller package must not do (tests/test_house.py). The mission
schema validates ``controller.type`` and ``controller.params`` through `lookup` and `check_params`, so a bad name
or parameter is the same one-line error as every other mission key.

Resolution order: a built-in name, then an installed entry point, then a ``module:Name`` spec. Built-in names
are reserved: an installed entry point with a built-in's name is never used (`available` reports it).

A ``module:Name`` or ``file.py:Name`` runs that code when it is imported. What `lookup` does with one is the
caller's `code_policy`: ``import`` it (the Python API's default: the caller chose the file), check its ``name``
only (`cfflock check`), or ``refuse`` it (`cfflock sim`/`fly` when only the mission file names it: a mission from
someone else must not run code without the user saying so). Built-ins and installed entry points are trusted.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import hashlib
import importlib
import importlib.util
import math
import re
import sys
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

from cfflock.controller import PFC, SPC, OlfatiSaber, Reynolds

__all__ = ["GROUP", "BUILTINS", "Entry", "lookup", "available", "check_params", "make_params", "describe",
           "code_policy", "CodePolicy"]

GROUP = "cfflock.controllers"
BUILTINS: Mapping[str, type] = types.MappingProxyType(
    {"spc": SPC, "pfc": PFC, "reynolds": Reynolds, "olfati": OlfatiSaber})
_SPEC = re.compile(r"^(?P<module>[^:]+):(?P<attr>[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*)$")
_MODULE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


CodePolicy = Literal["import", "name", "refuse"]
_POLICY: contextvars.ContextVar[str] = contextvars.ContextVar("cfflock_code_policy", default="import")


@contextlib.contextmanager
def code_policy(policy: CodePolicy):
    """What `lookup` does, inside this block, with a controller that is a module or a file (see the docstring)."""
    if policy not in ("import", "name", "refuse"):
        raise ValueError(f"code policy {policy!r}: expected import, name or refuse")
    token = _POLICY.set(policy)
    try:
        yield
    finally:
        _POLICY.reset(token)


@dataclass(frozen=True)
class Entry:
    """A resolved controller: the name the mission uses, its class and where it came from (for the log)."""

    name: str
    cls: type
    source: str  # "builtin", "entry point <dist> <version>", "module <file>", "not imported: ..."
    imported: bool = True  # False: named only (code_policy "name"); `cls` is then SPC, standing in


def describe() -> str:
    """The accepted names, for error messages and --help."""
    names = [*BUILTINS, *(n for n in _entry_points() if n not in BUILTINS)]
    quoted = [repr(n) for n in names]
    listed = ", ".join(quoted[:-1]) + f" or {quoted[-1]}" if len(quoted) > 1 else quoted[0]
    return f"{listed}, or package.module:Name / path/to/file.py:Name"


def available() -> dict[str, str]:
    """name -> source, without importing anything (installed entry points named like a built-in are shown as
    ignored)."""
    out = {n: "builtin" for n in BUILTINS}
    for name, ep in _entry_points().items():
        out[name if name not in BUILTINS else f"{name} (ignored)"] = f"entry point {ep.value} ({_dist(ep)})"
    return out


def lookup(name: str) -> Entry:
    """The controller `name` refers to; ValueError (one line) if there is none or it is not a controller."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"expected a controller name ({describe()}), got {name!r}")
    if name in BUILTINS:
        return Entry(name, BUILTINS[name], "builtin")
    eps = _entry_points()
    if name in eps:
        ep = eps[name]
        try:
            cls = ep.load()
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - any import failure of a plug-in is one line
            raise ValueError(f"controller {name!r} (entry point {ep.value}) cannot be loaded: "
                             f"{type(exc).__name__}: {exc}") from None
        return Entry(name, _checked(cls, name), f"entry point {_dist(ep)}")
    m = _SPEC.match(name)
    if m is None:
        raise ValueError(f"unknown controller {name!r}; expected {describe()}")
    policy = _POLICY.get()
    if policy == "refuse":
        raise ValueError(f"controller {name!r} is code that the mission file names; cfflock imports it only when "
                         f"you say so: add --allow-code (or name it yourself: --controller {name})")
    if policy == "name":
        return Entry(name, SPC, f"not imported: {_findable(m['module'], name)}", imported=False)
    cls, where = _load_spec(m["module"], m["attr"], name)
    return Entry(name, _checked(cls, name), where)


def _findable(module: str, spec: str) -> str:
    """Where `module` would be imported from, found without running any of its code (ValueError if nowhere)."""
    if module.endswith(".py"):
        if not Path(module).is_file():
            raise ValueError(f"controller {spec!r}: no file {module!r}")
        return f"file {module}"
    if not _MODULE.match(module):
        raise ValueError(f"controller {spec!r}: {module!r} is neither a module name nor a .py file")
    top = module.split(".")[0]  # finding a submodule would import its package: only the top is looked up
    found = importlib.util.find_spec(top) is not None or Path(top + ".py").exists() or Path(top).is_dir()
    if not found:
        raise ValueError(f"controller {spec!r}: no module {top!r} on the path")
    return f"module {module}"


def _entry_points() -> dict[str, metadata.EntryPoint]:
    """Installed entry points of the group by name; two distributions claiming one name is an error."""
    found: dict[str, metadata.EntryPoint] = {}
    for ep in sorted(metadata.entry_points(group=GROUP), key=lambda e: (e.name, e.value)):
        if ep.name in BUILTINS and ep.value.split(".")[0].split(":")[0] == "cfflock":
            continue  # cfflock's own declaration of its built-ins (pyproject.toml)
        prev = found.get(ep.name)
        if prev is not None and prev.value != ep.value:
            raise ValueError(f"controller {ep.name!r} is registered twice in {GROUP}: {prev.value} "
                             f"({_dist(prev)}) and {ep.value} ({_dist(ep)})")
        found[ep.name] = ep
    return found


def _dist(ep: metadata.EntryPoint) -> str:
    d = getattr(ep, "dist", None)
    return f"{d.metadata['Name']} {d.version}" if d is not None else "unknown distribution"


def _load_spec(module: str, attr: str, spec: str) -> tuple[Any, str]:
    try:
        if module.endswith(".py"):
            mod = _load_file(Path(module))
        elif _MODULE.match(module):
            mod = _import(module)
        else:
            raise ValueError(f"{module!r} is neither a module name nor a .py file")
        obj: Any = mod
        for part in attr.split("."):
            obj = getattr(obj, part)
    except ValueError as exc:
        raise ValueError(f"controller {spec!r}: {exc}") from None
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a failing (or exiting) import is one line
        raise ValueError(f"controller {spec!r} cannot be loaded: {type(exc).__name__}: {exc}") from None
    return obj, f"module {getattr(mod, '__file__', None) or module}"


def _import(module: str) -> types.ModuleType:
    """import_module; a module in the current directory is found even from the `cfflock` console script
    (whose sys.path starts at its bin directory), the way `python -m` would find it, but never in front of an
    installed package of the same name (the directory is appended, not prepended)."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        top = module.split(".")[0]
        cwd = str(Path.cwd())
        if exc.name != top or cwd in sys.path or not (Path(top + ".py").exists() or Path(top).is_dir()):
            raise
        sys.path.append(cwd)
        return importlib.import_module(module)


def _load_file(path: Path) -> types.ModuleType:
    """A module from a file, once per absolute path, registered in sys.modules (dataclasses and pickling
    look classes up there; forked bench workers inherit it)."""
    if not path.is_file():
        raise ValueError(f"no file {str(path)!r}")
    full = path.resolve()
    name = f"cfflock_user_{re.sub(r'[^A-Za-z0-9_]', '_', full.stem)}_{hashlib.sha1(str(full).encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, full)
    if spec is None or spec.loader is None:
        raise ValueError(f"cannot load {str(path)!r} as a Python module")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]
        raise
    return mod


def _checked(cls: Any, name: str) -> type:
    """A controller is a class with a frozen-dataclass `Params` (or none) and a `step` method."""
    if not isinstance(cls, type) or not callable(getattr(cls, "step", None)):
        raise ValueError(f"controller {name!r} is {cls!r}, not a class with a step(obs) method "
                         "(docs/controllers.md)")
    params = getattr(cls, "Params", None)
    if params is not None and not (isinstance(params, type) and dataclasses.is_dataclass(params)):
        raise ValueError(f"controller {name!r}: Params must be a dataclass, got {params!r}")
    return cls


# --------------------------------------------------------------------------------------------- parameters
def _params_cls(cls: type) -> type | None:
    return getattr(cls, "Params", None)


def _field_types(pcls: type) -> dict[str, Any]:
    try:
        hints = typing.get_type_hints(pcls)
    except Exception:  # noqa: BLE001 - an unresolvable annotation: the dataclass itself will judge the value
        hints = {}
    return {f.name: hints.get(f.name, f.type) for f in dataclasses.fields(pcls)}


def check_params(cls: type, params: Mapping[str, Any], name: str) -> None:
    """Each key of the mission's controller.params against the field's type and the class's limits."""
    pcls = _params_cls(cls)
    types_ = _field_types(pcls) if pcls is not None else {}
    limits: Mapping[str, tuple[float, float]] = getattr(cls, "param_limits", {}) or {}
    inf_ok: frozenset[str] = frozenset(getattr(cls, "param_inf", ()) or ())
    for key, value in params.items():
        if key not in types_:
            known = ", ".join(sorted(types_)) or "none"
            raise ValueError(f"unknown controller parameter {key!r} for {name}; known: {known}")
        _check_value(key, value, types_[key], limits.get(key), key in inf_ok)


def _check_value(key: str, value: Any, typ: Any, limits: tuple[float, float] | None, inf_ok: bool) -> None:
    if typ is bool or typ == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true or false, got {value!r}")
        return
    if typing.get_origin(typ) is Literal:
        choices = typing.get_args(typ)
        if value not in choices:
            raise ValueError(f"{key}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
        return
    if typ is str:
        if not isinstance(value, str):
            raise ValueError(f"{key}: expected text, got {value!r}")
        return
    if typ not in (float, int, "float", "int"):
        return  # anything else: the Params dataclass decides
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{key}: expected a number, got {value!r}")
    if inf_ok and value == math.inf:
        return
    lo, hi = limits if limits is not None else (-1000.0, 1000.0)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{key}: expected a number from {lo:g} to {hi:g}, got {value!r}")
    if typ in (int, "int") and int(value) != value:
        raise ValueError(f"{key}: expected a whole number, got {value!r}")


def preset_names(cls: type) -> list[str]:
    return [*getattr(cls, "presets", {}), "auto"]


def check_preset(cls: type, preset: str, name: str) -> None:
    names = preset_names(cls)
    if preset not in names:
        listed = ", ".join(map(repr, names[:-1])) + f" or {names[-1]!r}" if len(names) > 1 else repr(names[0])
        raise ValueError(f"expected {listed} (the presets of {name}), got {preset!r}")


def make_params(cls: type, preset: str, llc: str, params: Mapping[str, Any]) -> tuple[Any, str | None]:
    """The controller's parameters: the preset (`auto`: the class's choice for the LLC, or the Params
    defaults) with the mission's params on top; returns (params, the preset actually used)."""
    pcls = _params_cls(cls)
    presets: Mapping[str, Any] = getattr(cls, "presets", {}) or {}
    if preset == "auto":
        auto = getattr(cls, "auto_preset", None)
        used = auto(llc) if auto is not None else None
    else:
        used = preset
    if pcls is None:
        if params:
            raise ValueError(f"the controller takes no parameters, got {', '.join(params)}")
        return None, used
    if used is not None and used not in presets:
        raise ValueError(f"no preset {used!r}; expected one of {', '.join(presets) or 'none'}")
    base = presets[used] if used is not None else pcls()
    try:
        return dataclasses.replace(base, **params), used
    except TypeError as exc:
        raise ValueError(str(exc)) from None
