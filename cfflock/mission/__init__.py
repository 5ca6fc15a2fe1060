"""Mission files: schema, loading with one-line errors, and the resolved `Mission` (see docs/architecture.md)."""

from cfflock.errors import MissionError
from cfflock.mission.load import load_mission
from cfflock.mission.model import Drone, Mission
from cfflock.mission.schema import Event, FaultSpec, MissionFile

__all__ = ["Drone", "Event", "FaultSpec", "Mission", "MissionError", "MissionFile", "load_mission"]
