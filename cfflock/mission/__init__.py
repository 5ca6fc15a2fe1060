"""Mission files: schema, loading with one-line errors, and the resolved `Mission` (see docs/architecture.md).

The names below are loaded on first use (PEP 562): `cfflock.mission.overrides` is needed by every command line
(`--set`), and importing the package must not pull in the controllers and their compiled kernels with it
(`cfflock --help` and `cfflock replay` took 1.5 s of imports they never used).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from cfflock.errors import MissionError

if TYPE_CHECKING:
    from cfflock.mission.load import load_mission
    from cfflock.mission.model import Drone, Mission
    from cfflock.mission.schema import Event, FaultSpec, MissionFile

_HOME = {"load_mission": "load", "Drone": "model", "Mission": "model", "Event": "schema", "FaultSpec": "schema",
         "MissionFile": "schema"}

__all__ = ["Drone", "Event", "FaultSpec", "Mission", "MissionError", "MissionFile", "load_mission"]


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{_HOME[name]}"), name)
    globals()[name] = value
    return value
