"""The dashboard draws any flock: every drone up to MAX_ROWS, beyond that state counts and the worst drones."""

from __future__ import annotations

from rich.console import Console

from cfflock.dashboard import MAX_ROWS, render_frame, state_counts, worst_drones


def _drone(i: int, state: str = "flock", age: float | None = 0.05, vbat: float | None = 3.9) -> dict:
    return {"drone": f"cf{i:04d}", "state": state, "pos": [0.0, 0.0, 1.0], "setpoint": None, "speed": 0.1,
            "vbat": vbat, "age_s": age, "link": "up"}


def _text(frame: dict) -> str:
    con = Console(width=120, record=True)
    con.print(render_frame(frame))
    return con.export_text()


def test_small_flock_lists_every_drone() -> None:
    out = _text({"t": 1.0, "phase": "flock", "drones": [_drone(i) for i in range(9)]})
    assert all(f"cf{i:04d}" in out for i in range(9))


def test_large_flock_shows_counts_and_the_worst_drones_first() -> None:
    drones = [_drone(i) for i in range(1000)]
    drones[500] = _drone(500, "lost", age=2.0)
    drones[7] = _drone(7, "estop")
    drones[900] = _drone(900, vbat=3.2)
    drones[42] = _drone(42, "queued")
    out = _text({"t": 1.0, "phase": "flock", "drones": drones})
    rows = [ln for ln in out.splitlines() if ln.strip().startswith("cf")]
    assert len(rows) == MAX_ROWS
    for must in ("cf0500", "cf0007", "cf0900", "cf0042"):
        assert must in out
    assert "flock 997" in out and "lost 1" in out and "estop 1" in out and "queued 1" in out
    shown = [int(r.split()[0][2:]) for r in rows]
    assert shown == sorted(shown)  # mission order among the chosen


def test_worst_drones_orders_by_urgency() -> None:
    drones = [_drone(0), _drone(1, age=None), _drone(2, "lost"), _drone(3, vbat=3.0), _drone(4, "landing")]
    assert [d["drone"] for d in worst_drones(drones, 3)] == ["cf0001", "cf0002", "cf0003"]
    assert str(state_counts(drones)).startswith("ground 0")
