"""The words every part of cfflock shares, defined once: drone states, phases, fault kinds and the one fault
grammar, and the metric -> threshold table.

Everything here is data or a pure function of a string: no numpy, no I/O. A word used by two modules lives
here so the two can never drift apart (the dashboard once lacked `queued`; the metric directions were
written seven times).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from cfflock.errors import EXIT_ABORTED, EXIT_CRASHED, EXIT_LOST, EXIT_OK, UsageError


class DroneState(str, enum.Enum):
    """The ground station's view of one drone. Members compare and hash equal to their string values, so
    logs, JSON and dashboards carry plain strings."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    FLOCK = "flock"
    QUEUED = "queued"  # waiting to land (a flock-wide landing goes column by column)
    LANDING = "landing"
    LANDED = "landed"
    LOST = "lost"
    ESTOP = "estop"

    __str__ = str.__str__
    __format__ = str.__format__
    __hash__ = str.__hash__


GROUND, TAKEOFF, HOVER, FLOCK, QUEUED, LANDING, LANDED, LOST, ESTOP = DroneState
#: in the air, or possibly so (a lost drone is counted airborne until it is heard on the ground)
AIRBORNE_STATES = (TAKEOFF, HOVER, FLOCK, QUEUED, LANDING, LOST)
#: the ground station still commands them (set-points or HL moves)
CONTROLLED_STATES = (TAKEOFF, HOVER, FLOCK, QUEUED)
FINAL_STATES = (LANDED, ESTOP)


class Fate(str, enum.Enum):
    """What is known of a drone at the end of a flight, on evidence (its supervisor bits and estimates), never
    on what it was told: the verdict's word per drone."""

    LANDED = "landed"  # on the ground, motors stopped by a landing
    GROUND = "did not take off"
    FELL = "fell"  # its motors were cut in the air (its firmware, an emergency stop, a crash)
    STOPPED = "stopped on the ground"  # locked by its firmware or an emergency stop while on the ground
    UNKNOWN = "unknown"  # no word from it since it was in the air, or locked while out of contact

    __str__ = str.__str__
    __format__ = str.__format__
    __hash__ = str.__hash__


#: a run's outcome words, most serious first, and each one's exit code (README "Exit codes")
OUTCOMES = {"crashed": EXIT_CRASHED, "lost": EXIT_LOST, "aborted": EXIT_ABORTED, "completed": EXIT_OK}


class Phase(str, enum.Enum):
    """The mission's phase as `/phase` records it."""

    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    FLOCK = "flock"
    LAND = "land"
    LANDED = "landed"
    ABORTED = "aborted"

    __str__ = str.__str__
    __format__ = str.__format__
    __hash__ = str.__hash__


# --------------------------------------------------------------------------------------------- faults
#: Faults injected into simulated drones and the ground station: kind -> what it does.
FAULTS: dict[str, str] = {
    "link_drop": "the link dies (socket closed): LOST, no data either way",
    "silent_link": "bound but mute: the link looks up, no estimates, commands vanish",
    "estimate_freeze": "estimates keep coming with the position frozen",
    "estimate_outliers": "jumps of `magnitude` m with probability `rate` per estimate",
    "nonfinite_estimate": "NaN positions",
    "latency_spike": "`magnitude` s of extra latency both ways",
    "packet_loss": "drop with probability `rate` both ways",
    "battery_sag": "the battery reads `magnitude` V lower",
    "controller_exception": "the controller raises while active",
    "loop_stall": "the ground station freezes for `magnitude` s once",
}
FAULT_KINDS = tuple(FAULTS)
#: the faults that act on one drone (a drone fault without a drone applies to every drone)
DRONE_FAULTS = FAULT_KINDS[:8]
#: the faults the virtual Crazyflie fleet (`cfflock vcf`) can inject on its UDP links
VCF_FAULT_KINDS = ("link_drop", "silent_link", "latency_spike", "packet_loss")
FAULT_FIELDS = ("duration", "magnitude", "rate")
MAX_FAULT_S = 3600.0  # a fault time or duration (no flight is longer)
#: key -> (lowest, highest, whether the lowest is allowed)
FAULT_LIMITS: dict[str, tuple[float, float, bool]] = {
    "duration": (0.0, MAX_FAULT_S, False), "magnitude": (0.0, 100.0, True), "rate": (0.0, 1.0, True)}
FAULT_GRAMMAR = "kind@t[:drone][:key=value,...]"


@dataclass(frozen=True)
class FaultText:
    """One `--fault` option as written: `kind@t[:drone][:key=value,...]`."""

    kind: str
    t: float
    drone: str | None = None
    fields: dict[str, float] = field(default_factory=dict)


def parse_fault(spec: str, kinds: tuple[str, ...] = FAULT_KINDS, example: str = "link_drop@20:cf03:duration=2",
                option: str = "--fault") -> FaultText:
    """The one fault grammar (missions' `--fault`, `cfflock vcf --fault`); a mistake raises UsageError."""
    usage = f"{option} {spec!r}: expected {FAULT_GRAMMAR}, e.g. {example}"
    head, *rest = spec.split(":")
    if head.count("@") != 1:
        raise UsageError(usage)
    kind, t_text = head.split("@")
    if kind not in kinds:
        raise UsageError(f"{option} {spec!r}: unknown kind {kind!r}; expected one of {', '.join(kinds)}")
    try:
        t = float(t_text)
    except ValueError:
        raise UsageError(usage) from None
    if not 0.0 <= t <= MAX_FAULT_S:  # also refuses nan
        raise UsageError(f"{option} {spec!r}: the time after @ expected seconds from 0 to {MAX_FAULT_S:g}, "
                         f"got {t_text!r}")
    drone: str | None = None
    fields: dict[str, float] = {}
    for part in rest:
        if "=" in part:
            for kv in part.split(","):
                if kv.count("=") != 1:
                    raise UsageError(usage)
                k, v = kv.split("=")
                if k not in FAULT_FIELDS:
                    raise UsageError(f"{option} {spec!r}: unknown key {k!r}; expected {', '.join(FAULT_FIELDS)}")
                try:
                    x = float(v)
                except ValueError:
                    raise UsageError(f"{option} {spec!r}: {k} expected a number, got {v!r}") from None
                lo, hi, lo_ok = FAULT_LIMITS[k]
                if not ((lo <= x if lo_ok else lo < x) and x <= hi):
                    raise UsageError(f"{option} {spec!r}: {k} expected a number {'from' if lo_ok else 'above'} "
                                     f"{lo:g} {'to' if lo_ok else 'up to'} {hi:g}, got {v!r}")
                fields[k] = x
        elif part in FAULT_FIELDS:
            raise UsageError(f"{option} {spec!r}: {part} needs a value, e.g. {part}=2")
        elif part:
            if drone is not None:
                raise UsageError(f"{option} {spec!r}: two drones ({drone!r}, {part!r}); one fault names one drone")
            drone = part
    return FaultText(kind, t, drone, fields)


# --------------------------------------------------------------------------------------------- metrics
@dataclass(frozen=True)
class MetricRule:
    """One flock-quality metric and the threshold it must keep (spc-notes §5)."""

    metric: str  # dist_min | comp_max | clear_obj
    threshold: str  # the threshold's key: dist_thr | comp_thr | clear_thr
    bad_when: str  # "below" or "above" the threshold
    default: float  # the threshold's default value (m)
    label: str

    @property
    def worst_of(self) -> str:
        """How the worst value over a window is taken: min for a lower bound, max for an upper one."""
        return "min" if self.bad_when == "below" else "max"

    @property
    def summary_key(self) -> str:
        """The key of the window's worst value in `sim --json` and the bench rows, e.g. min_dist_min."""
        return f"{self.worst_of}_{self.metric}"

    @property
    def below_is_bad(self) -> bool:
        return self.bad_when == "below"

    def violated(self, value: float | None, thr: float | None) -> bool:
        """Strictly past the threshold; an undefined value (None, NaN, an infinite clearance) never is."""
        if value is None or thr is None or math.isnan(value):
            return False
        return value < thr if self.below_is_bad else value > thr

    def worse(self, a: float, b: float) -> float:
        return min(a, b) if self.below_is_bad else max(a, b)

    @property
    def best_start(self) -> float:
        """The neutral start of a running worst value."""
        return math.inf if self.below_is_bad else 0.0


METRIC_RULES: tuple[MetricRule, ...] = (
    MetricRule("dist_min", "dist_thr", "below", 0.20, "min dist_min [m]"),
    MetricRule("comp_max", "comp_thr", "above", 4.0, "max comp_max [m]"),
    MetricRule("clear_obj", "clear_thr", "below", 0.28, "min clear_obj [m]"),
)
RULE_OF: dict[str, MetricRule] = {r.metric: r for r in METRIC_RULES}
#: threshold key -> default (m)
DEFAULT_THRESHOLDS: dict[str, float] = {r.threshold: r.default for r in METRIC_RULES}


# --------------------------------------------------------------------------------------------- radio budget
#: The Kalman variance log block streams at most this fast: the mission's radio budget counts it and the cflib
#: adapter configures it (cfflock.mission.resolve, cfflock.radio.cflibradio).
VAR_RATE_HZ = 10.0
