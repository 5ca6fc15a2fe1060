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


def test_worst_indices_are_worst_drones_on_arrays() -> None:
    import numpy as np

    from cfflock.dashboard import worst_indices

    rng = np.random.default_rng(3)
    states = ["ground", "takeoff", "hover", "flock", "queued", "landing", "landed", "lost", "estop"]
    for _ in range(50):
        n = int(rng.integers(1, 300))
        st = [str(s) for s in rng.choice(states, n, p=[0.02, 0.02, 0.02, 0.8, 0.05, 0.04, 0.02, 0.02, 0.01])]
        age = np.where(rng.random(n) < 0.1, np.nan, rng.choice([0.05, 0.2, 0.31, 0.31, 1.5], n))
        vb = np.where(rng.random(n) < 0.05, np.nan, rng.choice([3.1, 3.5, 3.9, 3.9], n))
        drones = [_drone(i, st[i], None if np.isnan(age[i]) else float(age[i]), None if np.isnan(vb[i]) else
                         float(vb[i])) for i in range(n)]
        k = int(rng.integers(1, 30))
        want = [int(d["drone"][2:]) for d in worst_drones(drones, k)]
        assert worst_indices(st, age, vb, [d["drone"] for d in drones], k).tolist() == want


def test_the_live_frame_of_a_large_flock_carries_only_its_shown_drones() -> None:
    from pathlib import Path

    from cfflock.flight.observers import FrameSink
    from cfflock.flight.session import RunOptions, run_mission
    from cfflock.mission import load_mission

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "swarm.yaml", drones=60, overrides={
        "timeline": [{"t": 0.0, "action": "takeoff", "height": 2.0, "duration": 3.0},
                     {"t": 4.0, "action": "land", "duration": 3.0}]})
    frames: list[dict] = []
    run_mission(m, RunOptions(log_dir=None, on_frame=frames.append))
    big = [f for f in frames if f.get("n_drones") == 60]
    assert big and all(len(f["drones"]) == MAX_ROWS and sum(f["counts"].values()) == 60 for f in big)
    out = _text(big[-1])
    assert "of 60" in out and len([ln for ln in out.splitlines() if ln.strip().startswith("cf")]) == MAX_ROWS
    frames.clear()
    run_mission(m, RunOptions(log_dir=None, observers=[FrameSink(frames.append, m, max_rows=100)]))
    assert frames and all(len(f["drones"]) == 60 and "counts" not in f for f in frames)


def test_a_live_frame_fits_80_columns_and_says_what_the_operator_needs() -> None:
    """Issue 26: at 80 columns each drone's x y z wrapped onto two lines; nothing said what Ctrl-C does; the loop's
    health was not shown; landed drones showed their estimate noise as speed, and fresh estimates read -1 ms."""
    drones = [{"drone": f"cf0{i}", "state": "flock", "pos": [-1.23, 0.45, 1.4], "setpoint": [-1.2, 0.5, 1.4],
               "speed": 0.31, "vbat": 3.87, "age_s": 0.012, "link": "up"} for i in range(1, 9)]
    drones.append({"drone": "cf09", "state": "landed", "pos": [0.1, 0.2, 0.01], "setpoint": None, "speed": 0.55,
                   "vbat": 4.0, "age_s": -0.001, "link": "up"})
    frame = {"t": 12.5, "phase": "flock", "drones": drones, "live": True,
             "loop": {"ticks": 250, "missed": 30, "late": 41}}
    con = Console(width=80, record=True)
    con.print(render_frame(frame))
    lines = con.export_text().splitlines()
    rows = [ln for ln in lines if ln.strip().startswith("cf0")]
    assert len(rows) == 9 and all("-1.23  0.45  1.40" in r for r in rows[:8]), "\n".join(lines)
    assert max(len(x) for x in lines) <= 80
    landed = rows[8].split()
    assert "—" in landed and "0.55" not in rows[8] and "-1 ms" not in rows[8] and "0 ms" in rows[8]
    text = " ".join(lines)
    assert "Ctrl-C: land everyone" in text and "emergency stop" in text
    assert "loop: 250 ticks, 30 missed (11%), 41 late" in text
