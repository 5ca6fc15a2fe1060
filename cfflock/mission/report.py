"""What `cfflock check` says about a mission: enough to see, before a flight, that the file means what its
author meant (the drones and where they start, the radios, the controller by name, what was left out)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from cfflock.mission.model import Mission
from cfflock.mission.schema import RADIO_URI

CHECK_ROWS = 30  # drones listed by `check`; a larger flock is summarised after them


def _xyz(p: Any) -> str:
    return "(" + ", ".join(f"{float(v):.2f}" for v in p) + ")"


def print_check(m: Mission, con: Console) -> None:
    """Everything `check` says: the controller, each drone, the radios, what was left out, fence, timeline."""
    p = m.params
    detail = (f"preset eps={p.eps} N*={p.n_star} r_H={p.r_neigh}" if hasattr(p, "n_star") else
              f"preset {m.controller_preset or 'defaults'}")
    if m.controller_source.startswith("not imported"):  # a plug-in the mission names, checked by name only
        detail = (f"{m.controller_source}; its parameters are checked when it is imported: "
                  "cfflock check --allow-code")
    con.print(f"[bold]{escape(m.name)}[/bold] ({escape(str(m.path))}): OK — {m.n} drones, controller "
              f"{escape(m.controller)} at {m.rate_hz:g} Hz, {escape(detail)}")
    radios: dict[str, int] = {}
    dt = Table("drone", "URI", "radio", escape("initial position [m]"), escape("start [m]"), box=None)
    for i, d in enumerate(m.drones):
        r = RADIO_URI.match(d.uri)
        key = f"Crazyradio {r['dongle']}" if r else d.uri.split("://")[0]
        radios[key] = radios.get(key, 0) + 1
        if i < CHECK_ROWS or m.n <= CHECK_ROWS + 2:
            dt.add_row(escape(d.id), escape(d.uri), escape(key), _xyz(d.spawn), _xyz(d.hover))
    if m.n > CHECK_ROWS + 2:
        dt.caption = f"the first {CHECK_ROWS} of {m.n} drones"
    con.print(dt)
    con.print(escape("radios: " + ", ".join(f"{k}: {v} drones" for k, v in radios.items())))
    for note in m.notes:
        con.print(escape(note))
    thr = m.thresholds
    con.print(escape(f"geofence: min {m.fence_min.tolist()} max {m.fence_max.tolist()} margin "
                     f"{m.spec.geofence.margin} m; {len(m.obstacles)} obstacles; thresholds dist "
                     f"{thr.dist_thr:.2f} clear {thr.clear_thr:.2f} comp {thr.comp_thr:.1f} m"))
    t = Table(escape("t [s]"), "action", "detail", box=None)
    for e in m.timeline:
        detail = f"target {list(e.target)}" if e.target else (f"{e.duration:g} s" if e.action in (
            "takeoff", "goto_start", "land") else "")
        t.add_row(f"{e.t:g}", e.action, escape(detail))
    con.print(t)
