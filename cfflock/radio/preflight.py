"""Preflight go/no-go for the whole fleet: one table before take-off, any no-go refuses take-off.

Per drone: the link is up; the battery (median over the listening time, so one bad sample does not decide)
is at or above `safety.battery_launch_v` and the drone is not on the charger; the estimator converged after
a reset (`kalman.resetEstimation` 1 -> 0, then the Kalman position variance kalman.varX/Y/Z must settle:
every axis spans less than `VAR_SPAN` over a `VAR_WINDOW_S` window and stays below `safety.max_variance`,
within `radio.estimator_timeout_s` - cflib's own `reset_estimators` waits forever, and watches the velocity
variances); the supervisor says can-fly and is not locked, crashed or tumbled; the Loco deck runs the mode
`radio.positioning` asks for (TDoA3 for a fleet).

`loco.mode` is two things in firmware 2026.08 (locodeck.c): the parameter is the *requested* mode (0 auto,
the default, not persistent) and the log variable the *running* one. The parameter may be 0 or the wanted
mode; any other request is rewritten to the wanted mode before the estimator reset. The logged mode must
be the wanted one (auto finds TDoA3 within about two seconds of power-on).

Placement: once the estimator has settled, each drone's median position estimate must lie within
`safety.placement_m` of its mission `initial_position`, horizontally (on the floor the height says little, and
LPS is noisiest in z). A converged TDoA3 estimate only says that packets
arrive, not that the drone is the one the mission put there: a swapped address or placement, or a wrong anchor
position, passes every other check. Two drones each estimated at the other's place are named together.

Works with any `Radio`. The estimator reset, parameter reads, the logged positioning mode and the power
state are optional capabilities, each its own Protocol in `cfflock.radio.base` (`EstimatorReset`,
`ParamAccess`, `PositioningMode`, `PowerState`, `Arming`: `CflibRadio` has them all); a check a radio cannot
make is shown as n/a and does not block.

Arming comes last and only when every other check is go (an armed CF2.1 Brushless spins its propellers at
idle): a platform whose supervisor.info shows neither armed nor auto-armed gets the arming request, and must
report armed and can-fly within `ARM_TIMEOUT_S`. The supervisor disarms it again if it does not take off
within 30 s (PREFLIGHT_TIMEOUT_MS) and 3 s after it lands (LANDING_TIMEOUT_MS).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from cfflock.radio.base import (
    SUP_ARMED,
    SUP_AUTO_ARMED,
    SUP_CAN_BE_ARMED,
    SUP_CAN_FLY,
    SUP_CRASHED,
    SUP_LOCKED,
    SUP_TUMBLED,
    Arming,
    EstimatorReset,
    LinkState,
    ParamAccess,
    PositioningMode,
    PowerState,
)
from cfflock.radio.placement import median_estimate, placement, swaps

if TYPE_CHECKING:
    from rich.table import Table

    from cfflock.clock import Clock
    from cfflock.mission import Mission
    from cfflock.radio.base import Radio

#: loco.mode values (firmware locodeck.c): 0 auto, 1 TWR, 2 TDoA2, 3 TDoA3.
LOCO_MODES = {"twr": 1, "tdoa2": 2, "tdoa3": 3}
LOCO_NAMES = {0: "auto", 1: "twr", 2: "tdoa2", 3: "tdoa3"}
#: Convergence: the span of each variance over the window (cflib's reset_estimators uses 0.001 over 5 s).
VAR_SPAN = 0.001
VAR_WINDOW_S = 1.0
VAR_MIN_SAMPLES = 5
#: Variance samples received this soon after the reset request may still predate it.
RESET_SETTLE_S = 0.3
#: Listen at least this long for battery and supervisor bits.
MIN_LISTEN_S = 0.5
PM_STATES = {0: "battery", 1: "charging", 2: "charged", 3: "low power", 4: "shutdown"}
#: The supervisor moves PreFlChecksPassed -> Arming -> ReadyToFly on its 25 Hz ticks: a few ticks, plus the link.
ARM_TIMEOUT_S = 1.5
CHECKS = ("link", "battery", "estimator", "placement", "supervisor", "positioning", "arming")
PLACEMENT_SAMPLES = 20  # the newest position estimates whose median judges the placement


@dataclass(frozen=True)
class Check:
    ok: bool | None  # None: not applicable on this radio, does not block
    value: str
    reason: str = ""


@dataclass
class DroneReport:
    id: str
    uri: str
    checks: dict[str, Check] = field(default_factory=dict)

    @property
    def go(self) -> bool:
        return all(c.ok is not False for c in self.checks.values())

    @property
    def reasons(self) -> list[str]:
        return [c.reason or f"{k} {c.value}" for k, c in self.checks.items() if c.ok is False]


@dataclass
class PreflightReport:
    drones: list[DroneReport]
    elapsed_s: float

    @property
    def go(self) -> bool:
        return all(d.go for d in self.drones)

    @property
    def reason(self) -> str | None:
        """One line naming every no-go drone and why; None when the fleet is go."""
        bad = [f"{d.id}: {', '.join(d.reasons)}" for d in self.drones if not d.go]
        return "; ".join(bad) or None


def _converged(samples: list[tuple[float, np.ndarray]], max_var: float) -> tuple[bool, np.ndarray | None]:
    """Settled when the trailing window is full, every axis spans < VAR_SPAN and stays under max_var."""
    if not samples:
        return False, None
    t_last, last = samples[-1]
    if t_last - samples[0][0] < VAR_WINDOW_S:
        return False, last
    win = np.array([v for t, v in samples if t >= t_last - VAR_WINDOW_S])
    if len(win) < VAR_MIN_SAMPLES:
        return False, last
    span = win.max(axis=0) - win.min(axis=0)
    return bool(np.all(span < VAR_SPAN) and np.all(win < max_var)), last


def preflight(radio: Radio, mission: Mission, clock: Clock, timeout: float) -> PreflightReport:
    """Judge every drone; returns within `timeout` s (the estimator wait is also capped by
    `radio.estimator_timeout_s`). Consumes the radio's estimates while it listens."""
    t0 = clock.now()
    n = mission.n
    safety, rcfg = mission.spec.safety, mission.spec.radio
    t_end = t0 + timeout
    t_est_end = min(t_end, t0 + rcfg.estimator_timeout_s + RESET_SETTLE_S)
    resets = radio if isinstance(radio, EstimatorReset) else None
    params = radio if isinstance(radio, ParamAccess) else None
    power = radio if isinstance(radio, PowerState) else None
    modes = radio if isinstance(radio, PositioningMode) else None
    want = LOCO_MODES.get(rcfg.positioning)  # None: positioning "any"

    up = [radio.link(i).state is LinkState.UP for i in range(n)]
    was: list[str | None] = [None] * n  # a requested mode preflight rewrote
    if want is not None and params is not None:
        for i in range(n):
            req = _mode_number(params.param(i, "loco.mode")) if up[i] else None
            if req is not None and req not in (0, want):
                params.set_param(i, "loco.mode", want)  # queued before the reset: the filter starts over with it
                was[i] = LOCO_NAMES.get(req, str(req))
    t_reset = np.full(n, np.nan)
    for i in range(n):
        if up[i] and resets is not None and resets.has_variance(i):
            resets.reset_estimator(i)
            t_reset[i] = clock.now()
    vbat: list[list[float]] = [[] for _ in range(n)]
    sup = [None] * n
    var_samples: list[list[tuple[float, np.ndarray]]] = [[] for _ in range(n)]
    pos_samples: list[list[np.ndarray]] = [[] for _ in range(n)]  # after the reset settled
    last_var: list[Any] = [None] * n
    conv = [False] * n

    while True:
        for e in radio.poll():
            i = e.drone
            vbat[i].append(e.vbat)
            sup[i] = e.supervisor
            if np.isnan(t_reset[i]) or e.t_recv >= t_reset[i] + RESET_SETTLE_S:
                pos_samples[i].append(np.asarray(e.pos, float))
                del pos_samples[i][:-PLACEMENT_SAMPLES]
            if e.var is not None and e.var is not last_var[i]:
                last_var[i] = e.var
                if np.isnan(t_reset[i]) or e.t_recv >= t_reset[i] + RESET_SETTLE_S:
                    var_samples[i].append((e.t_recv, np.asarray(e.var, float)))
        now = clock.now()
        for i in range(n):
            if up[i] and not np.isnan(t_reset[i]) and not conv[i]:
                conv[i] = _converged(var_samples[i], safety.max_variance)[0]
        waiting_est = any(up[i] and not np.isnan(t_reset[i]) and not conv[i] for i in range(n)) and now < t_est_end
        if want is not None and modes is not None and now < t_est_end:
            waiting_est = waiting_est or any(up[i] and modes.loco_mode(i) != want for i in range(n))
        heard = all(sup[i] is not None for i in range(n) if up[i])
        if now >= t_end or (not waiting_est and heard and now - t0 >= MIN_LISTEN_S):
            break
        clock.sleep_until(now + 0.01)

    est = [median_estimate(p) for p in pos_samples]  # where each drone settled (placement)
    drones = []
    for i, d in enumerate(mission.drones):
        rep = DroneReport(d.id, d.uri)
        info = radio.link(i)
        if info.state is not LinkState.UP:
            rep.checks["link"] = Check(False, info.state.value, f"link {info.state.value} {info.detail}".strip())
            for k in CHECKS[1:]:
                rep.checks[k] = Check(None, "—")
            drones.append(rep)
            continue
        rep.checks["link"] = Check(True, "up")
        rep.checks["battery"] = _battery(vbat[i], power.pm_state(i) if power is not None else None,
                                         safety.battery_launch_v)
        rep.checks["estimator"] = _estimator(i, t_reset[i], conv[i], var_samples[i], last_var[i],
                                             safety.max_variance, rcfg.estimator_timeout_s)
        rep.checks["placement"] = Check(*placement(est[i], d.spawn, safety.placement_m))
        rep.checks["supervisor"] = _supervisor(sup[i])
        rep.checks["positioning"] = _positioning(params.param(i, "loco.mode") if params is not None else "n/a",
                                                 modes.loco_mode(i) if modes is not None else "n/a",
                                                 rcfg.positioning, was[i])
        rep.checks["arming"] = Check(None, "—")
        drones.append(rep)
    if safety.placement_m is not None:  # two misplaced drones at each other's places: one line naming both
        bad = [i for i, r in enumerate(drones) if r.checks.get("placement", Check(None, "")).ok is False]
        for i, v in swaps([d.id for d in drones], est, [d.spawn for d in mission.drones], bad,
                          safety.placement_m).items():
            drones[i].checks["placement"] = Check(*v)
    report = PreflightReport(drones, clock.now() - t0)
    if report.go:
        _arm(radio, report, sup, clock)
        report.elapsed_s = clock.now() - t0
    return report


def _needs_arming(bits: int | None) -> bool:
    return bits is not None and not bits & (SUP_ARMED | SUP_AUTO_ARMED)


def _arm(radio: Radio, report: PreflightReport, sup: list[int | None], clock: Clock) -> None:
    """Arm every drone whose platform needs it (all other checks are go) and wait for the supervisor's word."""
    arming = radio if isinstance(radio, Arming) else None
    need = [i for i in range(len(report.drones)) if _needs_arming(sup[i])]
    for i, d in enumerate(report.drones):
        if i not in need:
            auto = sup[i] is not None and sup[i] & SUP_AUTO_ARMED
            d.checks["arming"] = Check(True, "auto" if auto else "armed")
        elif arming is None:
            d.checks["arming"] = Check(False, "cannot arm", "the platform needs arming and this radio cannot arm")
        else:
            arming.arm(i)
    if arming is None or not need:
        return
    t_end = clock.now() + ARM_TIMEOUT_S
    done: set[int] = set()
    while True:
        for e in radio.poll():
            sup[e.drone] = e.supervisor
            if e.drone in need and e.supervisor & SUP_ARMED and e.supervisor & SUP_CAN_FLY:
                done.add(e.drone)
        if len(done) == len(need) or clock.now() >= t_end:
            break
        clock.sleep_until(clock.now() + 0.01)
    for i in need:
        bits = sup[i] if sup[i] is not None else 0
        refused = "" if bits & SUP_CAN_BE_ARMED else ", the supervisor cannot arm it"
        report.drones[i].checks["arming"] = (
            Check(True, "armed") if i in done else
            Check(False, f"not armed 0x{bits:03x}", f"arming not confirmed within {ARM_TIMEOUT_S:g} s "
                  f"(supervisor.info 0x{bits:03x}{refused})"))


def _battery(samples: list[float], pm_state: int | None, launch_v: float) -> Check:
    good = [v for v in samples if np.isfinite(v)]
    if not good:
        return Check(False, "—", "no battery reading")
    v = float(np.median(good))
    why, value = [], f"{v:.2f} V"
    if pm_state in (1, 2, 3, 4):
        what = PM_STATES[pm_state]
        value += f" {what}"
        why.append(f"power state {what}" + (" (on the charger)" if pm_state in (1, 2) else ""))
    if v < launch_v:
        why.append(f"battery {v:.2f} V < launch threshold {launch_v:g} V")
    return Check(not why, value, ", ".join(why))


def _estimator(i: int, t_reset: float, converged: bool, samples: list, last_var: Any, max_var: float,
               timeout_s: float) -> Check:
    if np.isnan(t_reset):  # this radio cannot reset: judge the variance it reports, if any
        if last_var is None:
            return Check(None, "n/a")
        worst = float(np.max(last_var))
        if worst >= max_var:
            return Check(False, f"var {worst:.2g}", f"estimator variance {worst:.2g} >= {max_var:g}")
        return Check(True, f"var {worst:.2g}")
    if converged:
        return Check(True, f"converged (var {float(np.max(samples[-1][1])):.1e})")
    if not samples:
        return Check(False, "no variance", f"estimator: no variance data within {timeout_s:g} s of the reset")
    worst = float(np.max(samples[-1][1]))
    return Check(False, f"var {worst:.1e}", f"estimator not converged within {timeout_s:g} s (var {worst:.1e})")


def _supervisor(bits: int | None) -> Check:
    if bits is None:
        return Check(False, "—", "no supervisor.info received")
    value = f"0x{bits:03x}"
    if bits & SUP_LOCKED:
        return Check(False, f"locked {value}", "supervisor locked (reboot needed)")
    if bits & SUP_CRASHED:
        return Check(False, f"crashed {value}", "supervisor reports a crash")
    if bits & SUP_TUMBLED:
        return Check(False, f"tumbled {value}", "supervisor reports tumbled (upside down?)")
    if not bits & SUP_CAN_FLY:
        if bits & SUP_CAN_BE_ARMED and not bits & SUP_AUTO_ARMED:
            return Check(True, f"to arm {value}")  # CF2.1 Brushless / Bolt before its arming request
        return Check(False, f"cannot fly {value}", f"supervisor says it cannot fly (supervisor.info {value})")
    return Check(True, f"can fly {value}")


def _mode_number(raw: str | None) -> int | None:
    try:
        return None if raw is None else int(float(raw))
    except ValueError:
        return None


def _positioning(raw: str | None, running: int | str | None, wanted: str, was: str | None) -> Check:
    """The requested mode (parameter) may be auto or the wanted one; the running mode (log) must be it."""
    if wanted == "any":
        return Check(None, "any")
    if raw == "n/a":
        return Check(None, "n/a")
    if raw is None:
        return Check(False, "no loco.mode", "loco.mode not in the param TOC (no Loco deck?)")
    req = _mode_number(raw)
    if req is None:
        return Check(False, raw, f"loco.mode {raw!r} unreadable")
    want = LOCO_MODES[wanted]
    set_note = f" (set, was {was})" if was is not None else ""
    if req not in (0, want):
        return Check(False, LOCO_NAMES.get(req, str(req)),
                     f"loco.mode parameter {req} ({LOCO_NAMES.get(req, req)}) could not be set to {want}")
    if running == "n/a":  # this radio does not report the running mode: the request is all there is
        return Check(True, LOCO_NAMES.get(req, str(req)) + set_note)
    if running is None:
        return Check(False, "no loco.mode log", f"no loco.mode log received (requested {LOCO_NAMES.get(req, req)})")
    name = LOCO_NAMES.get(int(running), str(running))
    if running != want:
        return Check(False, f"running {name}", f"loco.mode log {running} ({name}): the deck does not run {wanted} "
                     f"({want}) - anchors not in {wanted}, or not in view?")
    return Check(True, name + set_note)


def render(report: PreflightReport) -> Table:
    """The report as one rich table (green go, red no-go, dim n/a)."""
    from rich.table import Table

    verdict = "[bold green]GO[/]" if report.go else "[bold red]NO-GO[/]"
    tab = Table(title=f"preflight: {verdict} ({len(report.drones)} drones, {report.elapsed_s:.1f} s)")
    tab.add_column("drone")
    tab.add_column("URI", overflow="fold")
    for k in CHECKS:
        tab.add_column(k)
    tab.add_column("verdict")
    for d in report.drones:
        cells = []
        for k in CHECKS:
            c = d.checks.get(k, Check(None, "—"))
            style = "green" if c.ok else ("dim" if c.ok is None else "red")
            cells.append(f"[{style}]{c.value}[/]")
        tab.add_row(d.id, d.uri, *cells, "[green]go[/]" if d.go else f"[red]no-go: {'; '.join(d.reasons)}[/]")
    return tab
