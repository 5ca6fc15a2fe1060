"""SimFleet: HL and streaming flight, the firmware's watchdogs and latches, determinism, battery."""

import math

import numpy as np
import pytest

from cfflock.sim.fleet import BatteryModel, DroneMode, SimFleet
from cfflock.sim.llc import LLC_MODELS
from cfflock.sim.noise import LpsNoise

B_HL_ACTIVE, B_HL_DONE, B_FLYING = 1 << 8, 1 << 9, 1 << 4
B_LOCKED, B_CRASHED, B_CAN_FLY = 1 << 6, 1 << 7, 1 << 3


def make(n=1, llc="A", seed=0, z0=0.0, noise=True, **kw) -> SimFleet:
    starts = np.array([[float(i), 0.0, z0] for i in range(n)])
    model = LLC_MODELS[llc] if noise else LLC_MODELS[llc].without_noise()
    return SimFleet(starts, model, np.random.default_rng(seed), **kw)


def stream(f: SimFleet, i: int, xyz, until: float, rate: float = 50.0) -> None:
    """Stream a constant set-point to drone i at ``rate`` until ``until``."""
    while f.t < until - 1e-9:
        f.position_setpoint(i, xyz, 0.0)
        f.advance_to(min(f.t + 1.0 / rate, until))


def hover_by_stream(f: SimFleet, i: int = 0, z: float = 1.0, until: float = 4.0) -> np.ndarray:
    target = np.array([f.pos[i, 0], f.pos[i, 1], z])
    stream(f, i, target, until)
    return target


def test_takeoff_goto_land_sequence():
    f = make()
    assert f.mode[0] == DroneMode.LANDED and not f.airborne()[0]
    f.hl_takeoff(0, 1.0, 2.0)
    assert f.mode[0] == DroneMode.HL
    f.advance_to(1.0)
    info = f.supervisor_info(0)
    assert info & B_HL_ACTIVE and info & B_FLYING and not info & B_HL_DONE
    f.advance_to(4.0)
    assert f.supervisor_info(0) & B_HL_DONE
    np.testing.assert_allclose(f.pos[0], [0, 0, 1.0], atol=0.05)
    f.hl_goto(0, [1.0, 2.0, 1.5], 3.0)
    f.advance_to(9.0)
    np.testing.assert_allclose(f.pos[0], [1.0, 2.0, 1.5], atol=0.05)
    f.hl_land(0, 0.0, 3.0)
    f.advance_to(14.0)
    assert f.mode[0] == DroneMode.LANDED
    assert f.crashes[0] == 0 and not f.locked[0]
    np.testing.assert_allclose(f.pos[0], [1.0, 2.0, 0.0], atol=0.05)
    assert f.pos[0, 2] == 0.0 and np.all(f.vel[0] == 0.0)
    # supervisor.c: "flying" until 2 s without thrust over idle; HL active (bit 8) clears with the land, the
    # trajectory-finished bit 9 is set
    t_down = f.t
    info = f.supervisor_info(0)
    assert info & B_FLYING and info & B_HL_DONE and not info & B_HL_ACTIVE
    touchdown = f._fly_until[0] - 2.0
    assert 9.0 + 3.0 - 0.1 < touchdown <= t_down
    f.advance_to(touchdown + 1.99)
    assert f.supervisor_info(0) & B_FLYING
    f.advance_to(touchdown + 2.01)
    assert not f.supervisor_info(0) & B_FLYING


def test_hl_trajectory_is_smooth():
    f = make(noise=False)
    f.hl_takeoff(0, 1.0, 2.0)
    zs, vs = [], []
    while f.t < 3.0:
        f.advance_to(f.t + 0.01)
        zs.append(f.pos[0, 2])
        vs.append(f.vel[0, 2])
    assert max(vs) < 1.0  # min-jerk peak 1.875·h/T = 0.94 m/s, the LLC lags slightly
    assert max(zs) < 1.02


def test_streaming_tracks_setpoint():
    f = make(llc="B")
    target = hover_by_stream(f, z=1.2, until=4.0)
    assert f.mode[0] == DroneMode.STREAM
    np.testing.assert_allclose(f.pos[0], target, atol=0.03)
    assert f.supervisor_info(0) & B_FLYING and not f.supervisor_info(0) & B_HL_ACTIVE
    # a moving set-point is followed with the LLC's lag
    for k in range(150):
        f.position_setpoint(0, target + [0.005 * k, 0, 0], 0.0)
        f.advance_to(f.t + 0.02)
    assert f.pos[0, 0] == pytest.approx(0.745, abs=0.1)


def test_stream_matches_llc_model():
    f = make(noise=False)
    f.position_setpoint(0, [1.0, 0.5, 1.0], 0.0)
    p, v = np.zeros((1, 3)), np.zeros((1, 3))
    ref = np.array([[1.0, 0.5, 1.0]])
    for _ in range(80):
        p, v = LLC_MODELS["A"].without_noise().step(p, v, ref, 0.005)
    f.advance_to(0.4)
    np.testing.assert_allclose(f.pos[0], p[0], atol=1e-9)


def test_watchdog_level_out_then_fall_then_lock():
    f = make()
    target = hover_by_stream(f, z=1.0, until=4.0)
    # fly at 0.4 m/s in x, then stop streaming
    for k in range(1, 51):
        f.position_setpoint(0, target + [0.008 * k, 0, 0], 0.0)
        f.advance_to(f.t + 0.02)
    t_last = f.t - 0.02
    f.advance_to(t_last + 0.49)
    assert f.mode[0] == DroneMode.STREAM
    f.advance_to(t_last + 0.52)
    assert f.mode[0] == DroneMode.LEVEL_OUT
    x0, z_cmd = f.pos[0, 0], target[2]
    zs = []
    while f.t < t_last + 1.99:
        f.advance_to(f.t + 0.01)
        zs.append(f.pos[0, 2])
    assert f.mode[0] == DroneMode.LEVEL_OUT
    assert np.max(np.abs(np.array(zs) - z_cmd)) < 0.05
    assert f.pos[0, 0] - x0 > 0.1  # xy uncontrolled: keeps drifting
    cut = math.ceil((t_last + 2.0) / 0.04 - 1e-9) * 0.04  # seen at the supervisor's 25 Hz tick
    f.advance_to(cut - 0.006)
    assert f.mode[0] == DroneMode.LEVEL_OUT
    f.advance_to(cut + 0.006)
    assert f.mode[0] == DroneMode.FALLING
    assert not f.supervisor_info(0) & B_FLYING
    f.position_setpoint(0, target, 0.0)  # too late: the free fall is latched
    assert f.mode[0] == DroneMode.FALLING
    f.advance_to(t_last + 3.0)
    assert f.mode[0] == DroneMode.LOCKED and f.locked[0]
    assert f.pos[0, 2] == 0.0
    assert f.crashes[0] == 1
    info = f.supervisor_info(0)
    assert info & B_LOCKED and info & B_CRASHED and not info & B_CAN_FLY and not info & 1
    f.hl_takeoff(0, 1.0, 2.0)
    f.position_setpoint(0, target, 0.0)
    f.advance_to(f.t + 1.0)
    assert f.mode[0] == DroneMode.LOCKED and f.pos[0, 2] == 0.0
    f.reboot(0)
    assert f.mode[0] == DroneMode.LANDED and f.supervisor_info(0) & B_CAN_FLY
    assert not f.supervisor_info(0) & B_CRASHED and f.crashes[0] == 1
    f.hl_takeoff(0, 1.0, 2.0)
    f.advance_to(f.t + 3.0)
    assert f.pos[0, 2] == pytest.approx(1.0, abs=0.05)


def test_fresh_setpoint_recovers_from_level_out():
    f = make()
    target = hover_by_stream(f, z=1.0, until=4.0)
    f.advance_to(5.5)
    assert f.mode[0] == DroneMode.LEVEL_OUT
    stream(f, 0, target, 8.0)
    assert f.mode[0] == DroneMode.STREAM
    np.testing.assert_allclose(f.pos[0], target, atol=0.05)
    f.advance_to(9.0)  # a second gap starts a new watchdog period
    assert f.mode[0] == DroneMode.LEVEL_OUT


def test_notify_stop_then_land_lands_gently():
    f = make()
    target = hover_by_stream(f, z=1.0, until=4.0)
    f.notify_setpoint_stop(0)
    f.hl_land(0, 0.0, 2.5)
    assert f.mode[0] == DroneMode.HL
    f.advance_to(8.0)
    assert f.mode[0] == DroneMode.LANDED
    assert f.crashes[0] == 0 and not f.locked[0]
    np.testing.assert_allclose(f.pos[0, :2], target[:2], atol=0.05)
    f.advance_to(12.0)  # no commander watchdog after handing over to HL
    assert f.mode[0] == DroneMode.LANDED


def test_notify_stop_land_within_grace_after_a_substep():
    f = make()
    hover_by_stream(f, z=1.0, until=4.0)
    f.notify_setpoint_stop(0)
    f.advance_to(f.t + 0.01)
    assert f.mode[0] == DroneMode.STREAM
    f.hl_land(0, 0.0, 2.5)
    f.advance_to(f.t + 4.0)
    assert f.mode[0] == DroneMode.LANDED and f.crashes[0] == 0


def test_notify_stop_without_hl_command_falls():
    f = make()
    hover_by_stream(f, z=1.0, until=4.0)
    f.notify_setpoint_stop(0)
    f.advance_to(f.t + 0.015)
    assert f.mode[0] == DroneMode.STREAM
    f.advance_to(f.t + 0.015)
    assert f.mode[0] == DroneMode.FALLING
    f.advance_to(f.t + 1.0)
    assert f.pos[0, 2] == 0.0 and f.crashes[0] == 1 and f.locked[0]


def test_hl_ignored_while_streaming():
    f = make()
    target = hover_by_stream(f, z=1.0, until=4.0)
    f.hl_land(0, 0.0, 2.0)
    f.hl_goto(0, [3.0, 3.0, 1.0], 2.0)
    f.hl_stop(0)
    assert f.mode[0] == DroneMode.STREAM
    stream(f, 0, target, 7.0)
    np.testing.assert_allclose(f.pos[0], target, atol=0.05)


def test_setpoint_during_hl_takes_over():
    f = make()
    f.hl_takeoff(0, 1.0, 2.0)
    f.advance_to(3.0)
    f.position_setpoint(0, [0.5, 0.0, 1.0], 0.0)
    assert f.mode[0] == DroneMode.STREAM and not f.supervisor_info(0) & B_HL_ACTIVE
    stream(f, 0, [0.5, 0.0, 1.0], 6.0)
    np.testing.assert_allclose(f.pos[0], [0.5, 0, 1.0], atol=0.05)


def test_hl_mode_has_no_commander_watchdog():
    f = make()
    f.hl_takeoff(0, 1.0, 2.0)
    f.advance_to(10.0)  # no set-points for 10 s: HL keeps flying its plan
    assert f.mode[0] == DroneMode.HL and f.pos[0, 2] == pytest.approx(1.0, abs=0.05)


def test_hl_stop_and_stop_setpoint_cut_motors():
    f = make(n=2)
    f.hl_takeoff(0, 1.0, 2.0)
    f.hl_takeoff(1, 1.0, 2.0)
    f.advance_to(3.0)
    f.hl_stop(0)
    f.position_setpoint(1, [1.0, 0.0, 1.0], 0.0)
    f.stop_setpoint(1)
    assert f.mode[0] == DroneMode.FALLING and f.mode[1] == DroneMode.FALLING
    f.advance_to(4.0)
    assert np.all(f.pos[:, 2] == 0.0) and np.all(f.crashes == 1) and np.all(f.locked)
    # on the ground the stop set-point just keeps the motors off and latches nothing
    g = make()
    g.stop_setpoint(0)
    assert g.mode[0] == DroneMode.LANDED
    g.hl_stop(0)
    assert g.mode[0] == DroneMode.LANDED
    stream(g, 0, [0.0, 0.0, 1.0], 3.0)
    assert g.mode[0] == DroneMode.STREAM and g.pos[0, 2] == pytest.approx(1.0, abs=0.05)


def test_emergency_stop_latches_until_reboot():
    f = make()
    target = hover_by_stream(f, z=1.0, until=4.0)
    f.emergency_stop(0)
    assert f.mode[0] == DroneMode.FALLING
    f.position_setpoint(0, target, 0.0)
    f.notify_setpoint_stop(0)
    f.hl_land(0, 0.0, 1.0)
    f.advance_to(5.0)
    assert f.mode[0] == DroneMode.LOCKED and f.pos[0, 2] == 0.0
    stream(f, 0, target, 6.0)
    f.hl_takeoff(0, 1.0, 1.0)
    f.advance_to(7.0)
    assert f.mode[0] == DroneMode.LOCKED and f.pos[0, 2] == 0.0
    f.reboot(0)
    assert f.mode[0] == DroneMode.LANDED
    f.hl_takeoff(0, 1.0, 2.0)
    f.advance_to(10.0)
    assert f.pos[0, 2] == pytest.approx(1.0, abs=0.05)
    # an emergency stop on the ground locks at once
    g = make()
    g.emergency_stop(0)
    assert g.mode[0] == DroneMode.LOCKED and g.crashes[0] == 0


def test_estop_watchdog_fires_one_second_after_last_keepalive():
    f = make()
    f.hl_takeoff(0, 1.0, 2.0)
    while f.t < 5.0 - 1e-9:
        f.estop_watchdog(0)
        f.advance_to(f.t + 0.25)
    assert f.mode[0] == DroneMode.HL
    t_last = f.t - 0.25
    f.advance_to(t_last + 0.99)
    assert f.mode[0] == DroneMode.HL
    cut = math.ceil((t_last + 1.0) / 0.04 - 1e-9) * 0.04  # the supervisor's tick at or after the deadline
    f.advance_to(cut - 0.006)
    assert f.mode[0] == DroneMode.HL
    f.advance_to(cut + 0.006)
    assert f.mode[0] == DroneMode.FALLING and not f.supervisor_info(0) & B_LOCKED
    f.advance_to(cut + 0.04 + 0.006)  # Locked one supervisor tick after the cut, while still falling
    assert f.mode[0] == DroneMode.FALLING and f.supervisor_info(0) & B_LOCKED
    f.advance_to(t_last + 2.5)
    assert f.mode[0] == DroneMode.LOCKED
    f.estop_watchdog(0)
    f.hl_takeoff(0, 1.0, 1.0)
    assert f.mode[0] == DroneMode.LOCKED
    # armed on the ground too (the firmware arms it regardless)
    g = make()
    g.estop_watchdog(0)
    g.advance_to(1.5)
    assert g.mode[0] == DroneMode.LOCKED


@pytest.mark.parametrize("stop", ["watchdog", "request"])
def test_a_landed_drone_locks_only_at_the_landing_timeouts_reset(stop):
    """supervisor_state_machine.c: Flying lasts 2 s after the motors stop (thrust hysteresis), then Landed,
    which ignores an emergency-stop condition, until the landing timeout's Reset (3 s): it locks there."""
    f = make()
    f.hl_takeoff(0, 1.0, 1.5)
    f.estop_watchdog(0)
    for _ in range(50):
        f.advance_to(f.t + 0.1)
        f.estop_watchdog(0)
    f.hl_land(0, 0.0, 1.5)
    while f.mode[0] != DroneMode.LANDED:
        f.advance_to(f.t + 0.005)
        f.estop_watchdog(0)
    off = f.t  # the motors stopped here (within one substep)
    while f.t < off + 2.1:  # keep-alives through the hysteresis: in the Landed state now
        f.advance_to(f.t + 0.1)
        f.estop_watchdog(0)
    assert not f.supervisor_info(0) & B_FLYING
    if stop == "request":
        f.emergency_stop(0)
    else:
        f.advance_to(off + 3.2)  # the watchdog expires at off + 3.1 s: ignored while Landed
    f.advance_to(off + 4.95)
    assert f.mode[0] == DroneMode.LANDED and not f.supervisor_info(0) & B_LOCKED
    f.advance_to(off + 5.05)
    assert f.mode[0] == DroneMode.LOCKED and f.supervisor_info(0) & B_LOCKED and f.crashes[0] == 0
    # a keep-alive that came back before the Reset keeps it unlocked (the watchdog is not latched)
    g = make()
    g.hl_takeoff(0, 1.0, 1.5)
    g.estop_watchdog(0)
    g.advance_to(0.5)
    g.estop_watchdog(0)
    g.advance_to(1.4)
    g.estop_watchdog(0)
    g.hl_land(0, 0.0, 1.0)
    while g.mode[0] != DroneMode.LANDED:
        g.advance_to(g.t + 0.005)
        g.estop_watchdog(0)
    off = g.t
    g.advance_to(off + 3.5)  # expired at off + 1 s, during the hysteresis: Flying acts on it at once
    assert g.mode[0] == DroneMode.LOCKED


def scripted(chunks, seed=42, sensor=False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A fixed command script with ``chunks`` extra advance_to points in between."""
    f = make(n=4, llc="B", seed=seed)
    if sensor:
        f.sensor = LpsNoise(4, rng=np.random.default_rng(seed + 1))
    commands = {
        0.0: lambda: [f.hl_takeoff(i, 1.0 + 0.1 * i, 2.0) for i in range(4)],
        3.0: lambda: [f.position_setpoint(i, [i, 1.0, 1.0], 0.0) for i in range(4)],
        3.3: lambda: [f.position_setpoint(i, [i, 1.5, 1.0], 0.0) for i in range(3)],
        5.0: lambda: [f.notify_setpoint_stop(0), f.hl_land(0, 0.0, 2.0), f.emergency_stop(1)],
    }
    times = sorted(set(commands) | set(chunks) | {8.0})
    for t in times:
        f.advance_to(t)
        if sensor:
            f.estimates()  # own generator: sensing does not perturb the dynamics
        if t in commands:
            commands[t]()
    return f.pos.copy(), f.vel.copy(), f.mode.copy()


def test_deterministic_and_independent_of_chunking():
    a = scripted([])
    b = scripted([])
    c = scripted(list(np.round(np.arange(0.0, 8.0, 0.0173), 6)))
    d = scripted([0.0025, 1.0001, 2.99999, 4.2], sensor=True)
    for other in (b, c, d):
        for x, y in zip(a, other, strict=True):
            np.testing.assert_array_equal(x, y)
    e = scripted([], seed=43)
    assert not np.array_equal(a[0], e[0])
    # 0 landed via HL, 1 e-stopped, 2 and 3 stopped streaming for > 2 s
    assert list(a[2]) == [DroneMode.LANDED, DroneMode.LOCKED, DroneMode.LOCKED, DroneMode.LOCKED]


def test_advance_to_never_passes_t_and_rejects_going_back():
    f = make()
    f.advance_to(0.0123)
    assert f.t == 0.0123 and f._k == 2
    f.advance_to(0.0123)
    with pytest.raises(ValueError):
        f.advance_to(0.01)


def test_battery_drains_faster_when_flying():
    f = make(n=2, battery=BatteryModel())
    v0 = [f.vbat(0), f.vbat(1)]
    assert v0[0] == pytest.approx(4.15)
    f.hl_takeoff(0, 1.0, 2.0)
    f.advance_to(3.0)
    v1 = f.vbat(0)
    assert v1 < v0[0] - 0.2  # load sag
    f.advance_to(60.0)
    assert f.vbat(0) < v1 - 0.1
    assert v0[1] - f.vbat(1) < 0.01
    f.battery_offset[0] = 0.3
    assert f.vbats()[0] == pytest.approx(f.vbat(0))
    assert f.vbat(0) < v1 - 0.4


def test_estimates_and_supervisor_on_ground():
    f = make(n=3, z0=0.0)
    np.testing.assert_array_equal(f.estimates(), f.pos)
    f.sensor = LpsNoise(3, rng=np.random.default_rng(5))
    e = f.estimates()
    assert np.all(np.abs(e - f.pos) < 1.5) and not np.array_equal(e, f.pos)
    np.testing.assert_array_equal(f.estimate(1), e[1])  # same t: same shared error
    assert f.yaw_deg(0) == 0.0
    info = f.supervisor_info(0)
    assert info == 0x20E  # armed, auto-armed, can fly, HL trajectory finished (a CF2.1 at rest, supervisor.c)
    assert not info & (B_FLYING | B_LOCKED | B_CRASHED | B_HL_ACTIVE)
    assert not f.airborne().any()


def test_compiled_telemetry_matches_the_per_drone_fields_in_every_mode():
    f = make(n=4, z0=0.0)
    for i in range(4):
        f.hl_takeoff(i, 1.0, 1.0)
    seen_bits = set()
    for k in range(300):
        if k == 80:
            f.position_setpoint(1, [0.0, 0.0, 1.0])
            f.emergency_stop(2)  # falls, then locked
            f.battery_offset[3] = 0.3
        f.advance_to(0.02 * (k + 1))
        vb, sup = f.telemetry()
        assert vb.tolist() == [f.vbat(i) for i in range(4)]
        assert sup.tolist() == [f.supervisor_info(i) for i in range(4)]
        seen_bits.update(sup.tolist())
    assert len(seen_bits) >= 4  # landed, HL flying, streaming, locked all showed up


# ---------------------------------------------------------------------- firmware 2026.08 rules (docs/vcf.md)
def test_streaming_priority_lasts_until_notify_setpoint_stop():
    """commander.c: no timeout lowers a streamed set-point's priority; close_link's zero thrust holds it too."""
    f = make(noise=False)
    f.stop_setpoint(0)  # what cflib's close_link() sends, on the ground
    f.advance_to(10.0)  # far past any watchdog
    assert f.hl_takeoff(0, 1.0, 1.0) == 0  # the planner accepts it ...
    f.advance_to(12.0)
    assert f.mode[0] == DroneMode.LANDED and f.pos[0, 2] == 0.0  # ... but its set-points are ignored
    info = f.supervisor_info(0)
    assert info & B_HL_ACTIVE and not info & B_FLYING
    assert f.hl_takeoff(0, 1.0, 1.0) == 1  # planner.c: not idle any more
    f.position_setpoint(0, [0.0, 0.0, 0.0])  # a streamed set-point stops the planner: the hidden plan is gone
    f.stop_setpoint(0)
    f.notify_setpoint_stop(0)  # relaxed: the next take-off flies
    assert f.hl_takeoff(0, 1.0, 1.0) == 0
    f.advance_to(14.0)
    assert f.mode[0] == DroneMode.HL and f.pos[0, 2] == pytest.approx(1.0, abs=0.05)


def test_notify_setpoint_stop_hands_over_to_a_hidden_plan():
    f = make(noise=False)
    f.stop_setpoint(0)
    f.hl_takeoff(0, 1.0, 1.0)
    f.advance_to(3.0)
    f.notify_setpoint_stop(0)  # the planner's finished take-off now drives the drone
    f.advance_to(5.0)
    assert f.mode[0] == DroneMode.HL and f.pos[0, 2] == pytest.approx(1.0, abs=0.05)


def test_planner_refuses_takeoff_in_flight_and_land_while_landing():
    f = make(noise=False)
    assert f.hl_takeoff(0, 1.0, 1.0) == 0
    f.advance_to(2.0)
    assert f.hl_takeoff(0, 1.5, 1.0) == 1  # planner.c: take-off only from an idle planner
    assert f.hl_land(0, 0.0, 2.0) == 0
    assert f.hl_land(0, 0.0, 1.0) == 1  # already landing
    f.advance_to(5.0)
    assert f.mode[0] == DroneMode.LANDED
    assert f.hl_takeoff(0, 1.0, 1.0) == 0  # idle again after the land


def test_emergency_stop_shows_locked_within_a_supervisor_tick_while_falling():
    f = make(noise=False)
    f.hl_takeoff(0, 1.0, 1.0)
    f.advance_to(2.0)
    f.emergency_stop(0)
    assert f.hl_takeoff(0, 1.0, 1.0) == 16  # EBUSY: the supervisor blocks the planner
    f.advance_to(2.1)  # free fall from 1 m lasts 0.45 s
    assert f.mode[0] == DroneMode.FALLING and f.supervisor_info(0) & B_LOCKED
    assert not f.supervisor_info(0) & B_CAN_FLY
    _, sup = f.telemetry()
    assert sup[0] == f.supervisor_info(0)


def test_arming_required_platform():
    """CF2.1 Brushless / Bolt (CONFIG_MOTORS_REQUIRE_ARMING): nothing flies before an arming request."""
    f = make(n=2, noise=False, arming_required=True)
    assert f.supervisor_info(0) == 0x201  # can be armed, not armed, not auto-armed, trajectory finished
    assert f.hl_takeoff(0, 1.0, 1.0) == 16
    f.position_setpoint(0, [0.0, 0.0, 1.0])
    f.advance_to(1.0)
    assert f.mode[0] == DroneMode.LANDED
    assert f.arm(0, True) == (True, True) and f.supervisor_info(0) == 0x20A
    assert f.hl_takeoff(0, 1.0, 1.0) == 0
    f.advance_to(3.0)
    assert f.pos[0, 2] == pytest.approx(1.0, abs=0.05) and f.arm(0, True) == (True, True)
    f.hl_land(0, 0.0, 1.0)
    f.advance_to(5.2)
    assert f.mode[0] == DroneMode.LANDED and f.armed[0]
    f.advance_to(8.5)
    assert f.armed[0]  # Flying for 2 s after the motors stop (hysteresis), then Landed
    f.advance_to(10.5)  # disarmed at the Reset: LANDING_TIMEOUT_MS (3 s) after the Landed state began
    assert not f.armed[0]
    assert f.arm(1, True) == (True, True)
    f.advance_to(f.t + 30.5)  # PREFLIGHT_TIMEOUT_MS: armed but not flying for 30 s
    assert not f.armed[1] and f.supervisor_info(1) & 1
    g = make(noise=False)
    assert g.arm(0, True) == (True, True)  # a brushed CF2.1 is armed already
