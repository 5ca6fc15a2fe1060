"""`cfflock replay` of a 1000-drone log stays readable: the drones table shows the worst drones, the events
table its first rows and a count per kind (cfflock/log/render.py)."""

from __future__ import annotations

from rich.console import Console

from cfflock.log.render import MAX_DRONE_ROWS, MAX_EVENTS, render_summary


def test_a_thousand_drone_summary_fits_a_screenful_of_tables():
    stats = {f"cf{i:04d}": {"vbat_min": 3.8, "vbat_mean": 4.0, "estimate_rate_hz": 20.0, "age_max_s": 0.08}
             for i in range(1000)}
    stats["cf0500"]["vbat_min"] = 3.2  # low battery
    stats["cf0700"]["estimate_rate_hz"] = 12.0  # a quiet link
    stats["cf0900"]["age_max_s"] = 0.9  # one old estimate
    events = [{"t": 5.0 + k * 0.01, "drone": f"cf{k:04d}", "kind": "geofence", "action": "clamp",
               "reason": "set-point clamped inside the fence"} for k in range(500)]
    events.append({"t": 90.0, "drone": "cf0500", "kind": "battery", "action": "land", "reason": "battery low"})
    s = {"mission": "swarm", "controller": "spc", "mode": "sim", "drones": list(stats), "duration_s": 200.0,
         "outcome": "completed", "log_complete": True, "phases": [], "events": events, "metrics": {},
         "drone_stats": stats, "timing": {"ticks": 4000, "missed": 0, "late": 0}}
    con = Console(width=100, record=True)
    con.print(render_summary(s))
    out = con.export_text()
    drone_rows = [ln for ln in out.splitlines() if ln.startswith("│ cf")]
    assert len(drone_rows) == MAX_DRONE_ROWS
    assert all(any(name in ln for ln in drone_rows) for name in ("cf0500", "cf0700", "cf0900"))
    assert len([ln for ln in out.splitlines() if "│ geofence │" in ln]) == MAX_EVENTS
    assert "geofence clamp 500, battery land 1" in out and "the first 50" in out
    assert len(out.splitlines()) < 120
