"""The live dashboard: one frame (a plain dict) rendered with rich, shared by `fly` and `replay --watch`.

A frame is {t, phase, mission, controller, drones: [/drone/state payloads], metrics, thresholds, target,
events}, and for a live flight `loop` (ticks, missed, late: the loop's health) and `live` (the keys a live
flight answers to are shown). Building frames is the loop's (or the replayer's) job; this module only draws
them. A live frame of a large flock (`FrameSink`) carries only the drones it shows plus `counts` (drones per
state) and `n_drones`: building 1000 payloads four times a second cost more than drawing them.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from rich.console import Group
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from cfflock.vocab import METRIC_RULES, DroneState, MetricRule

STATE_STYLE: dict[str, str] = {
    DroneState.FLOCK: "green", DroneState.HOVER: "cyan", DroneState.TAKEOFF: "cyan", DroneState.QUEUED: "yellow",
    DroneState.LANDING: "yellow", DroneState.LANDED: "dim", DroneState.GROUND: "dim", DroneState.LOST: "bold red",
    DroneState.ESTOP: "bold red",
}
assert set(STATE_STYLE) == set(DroneState), "every drone state needs a style"
MAX_ROWS = 20  # a larger flock gets state counts and its worst drones
STALE_S = 0.3  # an estimate older than this is shown red (the default link timeout)
LOW_V = 3.4
URGENT_STATES = (DroneState.LOST, DroneState.ESTOP)


GROUNDED = (DroneState.LANDED, DroneState.GROUND)  # on the floor: an estimate's noise is not a speed
KEYS_HINT = "Ctrl-C: land everyone · Ctrl-C again: emergency stop (motors off)"


def _fmt_vec(v: list[float] | None) -> str:
    return "—" if v is None else " ".join(f"{x:5.2f}" for x in v)


def _loop_health(loop: dict[str, Any]) -> Text:
    """The loop's own health: a loaded ground station misses ticks, and the operator should see it."""
    ticks, missed, late = int(loop.get("ticks", 0)), int(loop.get("missed", 0)), int(loop.get("late", 0))
    share = missed / max(1, ticks + missed)
    return Text(f"loop: {ticks} ticks, {missed} missed ({share:.0%}), {late} late",
                style="bold red" if share > 0.1 else ("yellow" if missed or late else "dim"))


def _metric(rule: MetricRule, value: float | None, thr: float) -> Text:
    if value is None or not math.isfinite(value):
        return Text(f"{rule.metric} —", style="dim")
    bad = rule.violated(value, thr)
    return Text(f"{rule.metric} {value:5.2f} m ({rule.worst_of} {thr:.2f}{' VIOLATED' if bad else ''})",
                style="bold red" if bad else "green")


def state_counts(drones: list[dict[str, Any]], counts: dict[str, int] | None = None) -> Text:
    """One line for a large flock: how many drones are in each state, in the vocabulary's order."""
    counts = Counter(str(d.get("state")) for d in drones) if counts is None else Counter(counts)
    return Text("  ").join(Text(f"{s.value} {counts[s.value]}", style=STATE_STYLE[s] if counts[s.value] else "dim")
                           for s in DroneState)


def _urgency(d: dict[str, Any]) -> tuple:
    """Lower sorts first: lost or stopped drones, then stale estimates, low batteries, drones outside the flock."""
    state = str(d.get("state"))
    age, vb = d.get("age_s"), d.get("vbat")
    return (state not in URGENT_STATES, not (age is None or age > STALE_S), -(age or 0.0) if age is not None else 0.0,
            vb if vb is not None else 0.0, state == DroneState.FLOCK, str(d.get("drone")))


def worst_drones(drones: list[dict[str, Any]], k: int) -> list[dict[str, Any]]:
    """The k drones that most need the operator's eyes, in mission order (a 1000-row table helps nobody)."""
    order = {id(d): i for i, d in enumerate(drones)}
    return sorted(sorted(drones, key=_urgency)[:k], key=lambda d: order[id(d)])


def worst_indices(states: Sequence[str], age: np.ndarray, vbat: np.ndarray, ids: Sequence[str], k: int) -> np.ndarray:
    """`worst_drones` on arrays (ages and batteries NaN where unknown): the indices, ascending."""
    known_age = np.isfinite(age)
    urgent = np.fromiter((s in URGENT_STATES for s in states), bool, len(states))
    flock = np.fromiter((s == DroneState.FLOCK for s in states), bool, len(states))
    fresh = known_age & ~(age > STALE_S)
    neg_age = np.where(known_age, -np.where(known_age, age, 0.0), 0.0)
    vb = np.where(np.isfinite(vbat), vbat, 0.0)
    name_rank = np.argsort(np.argsort(np.array(ids, dtype=object), kind="stable"), kind="stable")
    order = np.lexsort((name_rank, flock, vb, neg_age, fresh, ~urgent))  # last key sorts first
    return np.sort(order[:k])


def render_frame(frame: dict[str, Any], max_rows: int = MAX_ROWS) -> Group:
    thr = frame.get("thresholds") or {}
    m = frame.get("metrics") or {}
    mission = frame.get("mission", "?")
    controller = frame.get("controller")
    if isinstance(mission, dict):  # replay frames carry the whole /mission record
        controller = controller or mission.get("controller")
        thr = thr or mission.get("thresholds") or {}
        mission = mission.get("name", "?")
    head = Text.assemble(
        (f"{mission}", "bold"), "  ",
        (f"t = {frame.get('t', 0.0):7.2f} s", "bold"), "  phase ",
        (str(frame.get("phase", "?")), "bold magenta"), "  controller ",
        str(controller or "?"), "  target ", _fmt_vec(frame.get("target")),
    )
    metrics = Text("  ").join([_metric(r, m.get(r.metric), thr.get(r.threshold, r.default)) for r in METRIC_RULES])
    drones = list(frame.get("drones", []))
    counts = frame.get("counts")  # a live frame of a large flock: its drones are already the ones to show
    n_all = int(frame.get("n_drones", len(drones)))
    shown = drones if len(drones) <= max_rows else worst_drones(drones, max_rows)
    summary = shown is not drones or n_all > len(drones)
    table = Table(expand=False, box=None, header_style="bold", pad_edge=False,
                  title=f"the {len(shown)} drones that most need a look, of {n_all}" if summary else None)
    for col, just in (("drone", "left"), ("state", "left"), ("position", "right"), ("set-point", "right"),
                      ("speed", "right"), ("battery", "right"), ("age", "right"), ("link", "left")):
        table.add_column(col, justify=just, no_wrap=True)  # type: ignore[arg-type]
    for d in shown:
        age = d.get("age_s")
        # an estimate stamped a little after the tick that shows it reads as a negative age: it is fresh
        age_txt = Text("—" if age is None else f"{max(age, 0.0) * 1000:4.0f} ms",
                       style="red" if age is None or age > STALE_S else "")
        grounded = str(d.get("state")) in GROUNDED
        vb = d.get("vbat")
        table.add_row(
            str(d.get("drone")), Text(str(d.get("state")), style=STATE_STYLE.get(str(d.get("state")), "")),
            _fmt_vec(d.get("pos")), _fmt_vec(d.get("setpoint")),
            "—" if grounded or d.get("speed") is None else f"{d['speed']:4.2f}",
            Text("—" if vb is None else f"{vb:4.2f} V", style="red" if vb is not None and vb < LOW_V else ""),
            age_txt, str(d.get("link", "")),
        )
    events = frame.get("events") or []
    ev_text = Text("\n").join(
        Text(f"{e['t']:7.2f} s  {e.get('drone') or 'flock'}: {e['kind']} → {e['action']}: {e['reason']}",
             style="yellow") for e in events[-5:]
    ) if events else Text("no safety events", style="dim")
    parts = [head, metrics] + ([state_counts(drones, counts)] if summary else [])
    if frame.get("loop"):
        parts.append(_loop_health(frame["loop"]))
    if frame.get("live"):
        parts.append(Text(KEYS_HINT, style="dim"))
    return Group(Panel(Group(*parts), padding=(0, 1)), table, Panel(ev_text, title="events", padding=(0, 1)))
