"""The live dashboard: one frame (a plain dict) rendered with rich, shared by `fly` and `replay --watch`.

A frame is {t, phase, mission, controller, drones: [/drone/state payloads], metrics, thresholds, target,
events}. Building frames is the loop's (or the replayer's) job; this module only draws them.
"""

from __future__ import annotations

import math
from typing import Any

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


def _fmt_vec(v: list[float] | None) -> str:
    return "—" if v is None else " ".join(f"{x:6.2f}" for x in v)


def _metric(rule: MetricRule, value: float | None, thr: float) -> Text:
    if value is None or not math.isfinite(value):
        return Text(f"{rule.metric} —", style="dim")
    bad = rule.violated(value, thr)
    return Text(f"{rule.metric} {value:5.2f} m ({rule.worst_of} {thr:.2f}{' VIOLATED' if bad else ''})",
                style="bold red" if bad else "green")


def render_frame(frame: dict[str, Any]) -> Group:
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
    table = Table(expand=False, box=None, header_style="bold", pad_edge=False)
    for col, just in (("drone", "left"), ("state", "left"), ("position", "right"), ("set-point", "right"),
                      ("speed", "right"), ("battery", "right"), ("age", "right"), ("link", "left")):
        table.add_column(col, justify=just)  # type: ignore[arg-type]
    for d in frame.get("drones", []):
        age = d.get("age_s")
        age_txt = Text("—" if age is None else f"{age * 1000:4.0f} ms",
                       style="red" if age is None or age > 0.3 else "")
        vb = d.get("vbat")
        table.add_row(
            str(d.get("drone")), Text(str(d.get("state")), style=STATE_STYLE.get(str(d.get("state")), "")),
            _fmt_vec(d.get("pos")), _fmt_vec(d.get("setpoint")), f"{d.get('speed') or 0.0:4.2f}",
            Text("—" if vb is None else f"{vb:4.2f} V", style="red" if vb is not None and vb < 3.4 else ""),
            age_txt, str(d.get("link", "")),
        )
    events = frame.get("events") or []
    ev_text = Text("\n").join(
        Text(f"{e['t']:7.2f} s  {e.get('drone') or 'flock'}: {e['kind']} → {e['action']}: {e['reason']}",
             style="yellow") for e in events[-5:]
    ) if events else Text("no safety events", style="dim")
    return Group(Panel(Group(head, metrics), padding=(0, 1)), table, Panel(ev_text, title="events", padding=(0, 1)))
