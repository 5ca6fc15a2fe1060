"""The safety rules one by one, and the SafetyLayer's decisions on hand-made flock states."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfflock.lab.matrix import HOVER9
from cfflock.mission import load_mission
from cfflock.radio.base import SUP_CAN_FLY, SUP_LOCKED, LinkState
from cfflock.safety import rules
from cfflock.safety.layer import FENCE_HOLD_S, FLOOR_HOLD_S, INVALID_HOLD_S, SafetyLayer, Snapshot

LO, HI = np.array([-2.5, -2.5, 0.0]), np.array([2.5, 2.5, 2.8])


# ----------------------------------------------------------------------------------------------- oracles
# The rules in their plain numpy form. The tick runs them fused into compiled kernels
# (`rules.accept_estimates`, `rules.tick_decisions`); these are what those kernels are held to.
def stale(age: np.ndarray, timeout: float) -> np.ndarray:
    """Drones whose last estimate is older than `timeout` (never heard counts as stale)."""
    age = np.asarray(age, float)
    return ~(age <= timeout)


def implausible_jump(prev: np.ndarray, new: np.ndarray, dt: np.ndarray, max_speed: float,
                     margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows (m,3) whose new estimate is further from the previous one than the drone could fly, plus a
    noise margin; non-finite new rows count as jumps, rows without a previous estimate never do.
    Returns (jump mask, distance)."""
    new, prev, dt = np.asarray(new, float), np.asarray(prev, float), np.asarray(dt, float)
    known = np.isfinite(dt) & np.isfinite(prev).all(-1)
    with np.errstate(invalid="ignore", over="ignore"):
        v = new - prev
        dist = np.sqrt((v * v).sum(-1))  # NaN without a previous estimate: never "<=", masked by `known`
        jump = known & ~(dist <= max_speed * np.maximum(np.where(known, dt, 0.0), 0.0) + margin)
    return jump | ~np.isfinite(new).all(-1), dist


def sustained(flag: np.ndarray, since: np.ndarray, t: float, hold: float) -> tuple[np.ndarray, np.ndarray]:
    """Debounce: a flag counts once it has been continuously true for `hold` s. Returns (fired, since)."""
    since = np.where(flag, np.fmin(since, t), np.inf)  # since ≤ t when set, inf when not
    return flag & (t - since >= hold), since


# ----------------------------------------------------------------------------------------------- rules
def test_sanitize_holds_non_finite_and_shortens_long_steps():
    est = np.array([[0, 0, 1.0], [0, 0, 0], [0, 0, 0]])
    last = np.array([[0.1, 0, 1], [0.2, 0, 1], [0.3, 0, 1]])
    raw = np.array([[np.nan, 0, 1], [0.2, 0, 0.1], [5.0, 0, 0]])
    sp, held, short = rules.sanitize(raw, est, last, max_step=0.5)
    assert held.tolist() == [True, False, False]
    np.testing.assert_allclose(sp[0], last[0])  # held at the last safe set-point
    np.testing.assert_allclose(sp[1], raw[1])  # short step untouched
    np.testing.assert_allclose(sp[2], [0.5, 0, 0])  # shortened to max_step along the step
    assert short.tolist() == [False, False, True]


def test_sanitize_falls_back_to_estimate_without_a_safe_setpoint():
    sp, held, _ = rules.sanitize(np.full((1, 3), np.inf), np.array([[1.0, 2.0, 1.0]]), np.full((1, 3), np.nan), 1.0)
    assert held[0]
    np.testing.assert_allclose(sp[0], [1, 2, 1])


def test_clamp_to_fence_uses_the_margin():
    sp, changed = rules.clamp_to_fence(np.array([[3.0, 0, 1], [0, 0, 1]]), LO, HI, 0.2)
    np.testing.assert_allclose(sp[0], [2.3, 0, 1])
    assert changed.tolist() == [True, False]


def test_outside_fence_tolerance_and_non_finite():
    est = np.array([[2.7, 0, 1], [2.9, 0, 1], [np.nan, 0, 1], [0, 0, -0.4]])
    assert rules.outside_fence(est, LO, HI, 0.3).tolist() == [False, True, True, True]


def test_stale_counts_never_heard():
    assert stale(np.array([0.1, 0.31, np.inf, np.nan]), 0.3).tolist() == [False, True, True, True]


def test_implausible_jump():
    prev = np.array([[0, 0, 1], [0, 0, 1], [np.nan, np.nan, np.nan], [0, 0, 1]], float)
    new = np.array([[0.3, 0, 1], [1.5, 0, 1], [9, 9, 9], [np.nan, 0, 1]], float)
    jump, dist = implausible_jump(prev, new, np.array([0.05, 0.05, 0.05, 0.05]), 4.0, 0.35)
    assert jump.tolist() == [False, True, False, True]  # 0.3 < 4·0.05 + 0.35; no previous: never a jump
    assert dist[1] == pytest.approx(1.5)


def test_sustained_debounces():
    since = np.full(2, np.inf)
    fired, since = sustained(np.array([True, False]), since, 1.0, 0.5)
    assert not fired.any()
    fired, since = sustained(np.array([True, True]), since, 1.5, 0.5)
    assert fired.tolist() == [True, False]
    fired, since = sustained(np.array([False, True]), since, 2.0, 0.5)  # a gap resets the timer
    assert fired.tolist() == [False, True] and since[0] == np.inf


def test_gap_obstacles_skip_unknown_positions():
    obs = rules.gap_obstacles(np.array([[1.0, 2.0, 1.4], [np.nan, 0, 0]]), 0.25)
    np.testing.assert_allclose(obs, [[1.0, 2.0, 0.25]])
    assert rules.gap_obstacles(np.zeros((0, 3)), 0.25).shape == (0, 3)


# ----------------------------------------------------------------------------------------------- layer
@pytest.fixture(scope="module")
def mission():
    return load_mission(HOVER9)


def snap(m, t, *, states=None, est=None, est_t=None, vbat=None, links=None) -> Snapshot:
    n = m.n
    return Snapshot(t=t, est=np.array([d.hover for d in m.drones]) if est is None else est,
                    est_t=np.full(n, t) if est_t is None else est_t, vbat=np.full(n, 3.9) if vbat is None else vbat,
                    sup=np.full(n, SUP_CAN_FLY), states=states or ["flock"] * n, links=links or [LinkState.UP] * n)


def kinds(actions):
    return [(a.kind, a.drone, a.cause) for a in actions]


def test_link_lost_after_the_timeout(mission):
    s = SafetyLayer(mission)
    est_t = np.full(mission.n, 10.0)
    est_t[2] = 10.0 - mission.spec.safety.link_timeout_s + 0.01
    assert s.check(snap(mission, 10.0, est_t=est_t)) == []
    est_t[2] = 10.0 - mission.spec.safety.link_timeout_s - 0.01
    assert kinds(s.check(snap(mission, 10.0, est_t=est_t))) == [("lost", 2, "link")]
    links = [LinkState.UP] * mission.n
    links[4] = LinkState.LOST
    assert ("lost", 4, "link") in kinds(s.check(snap(mission, 10.1, est_t=np.full(mission.n, 10.1), links=links)))


def test_lost_drone_heard_again_is_landed(mission):
    s = SafetyLayer(mission)
    states = ["flock"] * mission.n
    states[1] = "lost"
    assert kinds(s.check(snap(mission, 5.0, states=states))) == [("land", 1, "link_back")]


@pytest.mark.parametrize("on_breach,drone", [("land_drone", 3), ("land_all", None)])
def test_fence_breach_is_debounced(on_breach, drone):
    m = load_mission(HOVER9, overrides={"geofence.on_breach": on_breach})
    s = SafetyLayer(m)
    est = np.array([d.hover for d in m.drones])
    est[3] = [2.5 + m.spec.geofence.outside_tolerance + 0.1, 0, 1.2]
    assert s.check(snap(m, 1.0, est=est)) == []  # one estimate outside is not a breach
    assert s.check(snap(m, 1.0 + FENCE_HOLD_S / 2, est=est)) == []
    assert kinds(s.check(snap(m, 1.0 + FENCE_HOLD_S + 1e-6, est=est))) == [("land", drone, "geofence")]
    assert s.check(snap(m, 1.0 + 2 * FENCE_HOLD_S, est=est)) == []  # decided once


def test_an_estimate_under_the_floor_alone_needs_the_floor_hold(mission):
    """LPS z noise near the ground read 0.42 m under the floor for 0.15 s in 2 of 20 hover9 seeds."""
    s = SafetyLayer(mission)
    est = np.array([d.hover for d in mission.drones])
    est[3] = [-0.5, 0.0, -mission.spec.geofence.outside_tolerance - 0.12]
    states = ["takeoff"] * mission.n
    assert s.check(snap(mission, 1.0, est=est, states=states)) == []
    assert s.check(snap(mission, 1.0 + 5 * FENCE_HOLD_S, est=est, states=states)) == []
    assert kinds(s.check(snap(mission, 1.0 + FLOOR_HOLD_S, est=est, states=states))) == [("land", 3, "geofence")]
    s2 = SafetyLayer(mission)  # under the floor and outside a wall: the wall's short hold
    est[3, 0] = 2.5 + mission.spec.geofence.outside_tolerance + 0.1
    assert s2.check(snap(mission, 1.0, est=est, states=states)) == []
    late = snap(mission, 1.0 + FENCE_HOLD_S + 1e-6, est=est, states=states)
    assert kinds(s2.check(late)) == [("land", 3, "geofence")]


def test_a_landing_drones_link_is_watched(mission):
    s = SafetyLayer(mission)
    states = ["flock"] * mission.n
    states[2] = "landing"
    est_t = np.full(mission.n, 10.0)
    est_t[2] = 10.0 - mission.spec.safety.link_timeout_s - 0.01
    assert kinds(s.check(snap(mission, 10.0, est_t=est_t, states=states))) == [("lost", 2, "link")]
    states[2] = "landed"  # on the ground nobody waits for its link
    assert SafetyLayer(mission).check(snap(mission, 10.0, est_t=est_t, states=states)) == []


def test_a_drone_lost_twice_is_reported_twice(mission):
    s = SafetyLayer(mission)
    est_t = np.full(mission.n, 10.0)
    est_t[2] = 9.0
    assert kinds(s.check(snap(mission, 10.0, est_t=est_t))) == [("lost", 2, "link")]
    states = ["flock"] * mission.n
    states[2] = "lost"
    assert kinds(s.check(snap(mission, 11.0, states=states))) == [("land", 2, "link_back")]
    states[2] = "landing"
    est_t = np.full(mission.n, 13.0)
    est_t[2] = 12.0
    assert kinds(s.check(snap(mission, 13.0, est_t=est_t, states=states))) == [("lost", 2, "link")]


def test_fence_outlier_then_back_inside_is_no_breach(mission):
    s = SafetyLayer(mission)
    est = np.array([d.hover for d in mission.drones])
    out = est.copy()
    out[0] = [9, 9, 9]
    assert s.check(snap(mission, 1.0, est=out)) == []
    assert s.check(snap(mission, 1.05, est=est)) == []
    assert s.check(snap(mission, 1.0 + FENCE_HOLD_S + 0.01, est=out)) == []


def test_battery_low_must_be_sustained(mission):
    cfg = mission.spec.safety
    s = SafetyLayer(mission)
    vb = np.full(mission.n, 3.9)
    vb[5] = cfg.battery_land_v - 0.05
    assert s.check(snap(mission, 1.0, vbat=vb)) == []
    assert s.check(snap(mission, 1.0 + cfg.battery_sustain_s - 0.1, vbat=vb)) == []
    assert kinds(s.check(snap(mission, 1.0 + cfg.battery_sustain_s, vbat=vb))) == [("land", 5, "battery")]


def test_battery_critical_lands_everyone(mission):
    cfg = mission.spec.safety
    s = SafetyLayer(mission)
    vb = np.full(mission.n, 3.9)
    vb[0] = cfg.battery_critical_v - 0.05
    s.check(snap(mission, 1.0, vbat=vb))
    acts = kinds(s.check(snap(mission, 1.0 + min(1.0, cfg.battery_sustain_s), vbat=vb)))
    assert ("land", None, "battery_critical") in acts


def test_loop_overrun_lands_everyone(mission):
    s = SafetyLayer(mission)
    s.on_missed_ticks(mission.spec.safety.loop_overrun_s / 2)
    assert s.check(snap(mission, 1.0)) == []
    s.on_missed_ticks(mission.spec.safety.loop_overrun_s + 0.05)
    assert kinds(s.check(snap(mission, 1.1))) == [("land", None, "overrun")]
    s.on_missed_ticks(5.0)  # on the ground nothing is left to land
    assert SafetyLayer(mission).check(snap(mission, 2.0, states=["landed"] * mission.n)) == []


def _feed(s, i, t, pos, prev, prev_t):
    ok = s.on_estimates(np.array([i]), np.array([pos], float), np.array([t]), None, np.array([prev], float),
                        np.array([prev_t]))
    return bool(ok[0])


def test_one_outlier_is_rejected_without_action(mission):
    s = SafetyLayer(mission)
    p = np.array(mission.drones[0].hover, float)
    assert _feed(s, 0, 1.00, p, p, 0.95)
    assert not _feed(s, 0, 1.05, p + [2.0, 0, 0], p, 1.00)  # 2 m in 50 ms: rejected
    assert _feed(s, 0, 1.10, p + [0.01, 0, 0], p, 1.00)  # the next good one clears it
    for t in (1.1, 1.5, 2.0):
        assert s.check(snap(mission, t)) == []


@pytest.mark.parametrize("bad", [np.array([np.nan, 0, 1]), np.array([5.0, 5.0, 1.0])])
def test_invalid_estimates_sustained_land_the_drone(mission, bad):
    s = SafetyLayer(mission)
    p = np.array(mission.drones[0].hover, float)
    _feed(s, 0, 1.0, p, p, 0.95)
    fired = []
    for k in range(1, 12):
        t = 1.0 + 0.05 * k
        assert not _feed(s, 0, t, bad + 0.001 * k, p, 1.0)
        est_t = np.full(mission.n, t)
        est_t[0] = 1.0  # rejected: the last accepted estimate ages, but packets still arrive (not "lost")
        fired += [(round(t, 2), *a) for a in kinds(s.check(snap(mission, t, est_t=est_t)))]
    assert fired and fired[0][1:] == ("land", 0, "estimate") and len(fired) == 1
    assert fired[0][0] >= 1.05 + INVALID_HOLD_S - 1e-9


def test_frozen_estimate_lands_the_drone(mission):
    s = SafetyLayer(mission)
    p = np.array(mission.drones[0].hover, float)
    acts = []
    for k in range(12):
        t = 1.0 + 0.05 * k
        assert _feed(s, 0, t, p, p, t - 0.05)  # accepted (the position may be right), but repeated
        acts += kinds(s.check(snap(mission, t)))
    assert acts == [("land", 0, "estimate")]


def test_keepalives_at_keepalive_hz_only_for_drones_that_flew():
    mission = load_mission(HOVER9, overrides={"safety.watchdog": True})  # the lab flies without it (issue 20)
    s = SafetyLayer(mission)
    hz = mission.spec.safety.keepalive_hz
    states = ["flock", "ground", "landing", "lost", "landed", "estop", "takeoff", "hover", "flock"]
    sent = {}
    for k in range(int(10 * mission.rate_hz)):  # 10 s of ticks
        for i in s.keepalives_due(k / mission.rate_hz, states):
            sent[i] = sent.get(i, 0) + 1
    assert set(sent) == {0, 2, 3, 4, 6, 7, 8}  # not on the ground before take-off, not after an e-stop
    assert all(abs(c - 10 * hz) <= 1 for c in sent.values())


def test_keepalives_off_without_watchdog():
    m = load_mission(HOVER9, overrides={"safety.watchdog": False})
    assert SafetyLayer(m).keepalives_due(0.0, ["flock"] * m.n) == []


def test_obstacles_with_gaps(mission):
    s = SafetyLayer(mission)
    est = np.array([d.hover for d in mission.drones])
    states = ["flock"] * mission.n
    states[2], states[7] = "landing", "lost"
    obs = s.obstacles_with_gaps(np.zeros((0, 3)), states, est)
    np.testing.assert_allclose(obs[:, :2], est[[2, 7], :2])
    assert np.all(obs[:, 2] == mission.spec.safety.lost_drone_radius)


def test_preflight_reasons(mission):
    s = SafetyLayer(mission)
    n = mission.n
    ids = [d.id for d in mission.drones]
    est = np.array([d.spawn for d in mission.drones])
    sup = np.full(n, SUP_CAN_FLY)
    assert s.preflight(est, np.full(n, 4.1), sup, ids) is None
    vb = np.full(n, 4.1)
    vb[0], vb[1] = 3.7, np.nan
    sup[2], sup[3] = SUP_LOCKED, 0
    est[4] = [9, 0, 0]
    why = s.preflight(est, vb, sup, ids)
    for part in ("cf01 battery 3.70 V", "cf02 battery nan", "cf03 supervisor locked", "cf04 supervisor says it cannot",
                 "cf05 estimate"):
        assert part in why


# ----------------------------------------------------------------------------------------------- property
coord = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e6, 1e6))


@settings(max_examples=300, deadline=None)
@given(raw=st.lists(st.tuples(coord, coord, coord), min_size=9, max_size=9),
       est=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0, 3.2)), min_size=9, max_size=9))
def test_filter_output_is_finite_inside_the_fence_and_near_the_estimate(mission, raw, est):
    s = SafetyLayer(mission)
    raw, est = np.array(raw, float), np.array(est, float)
    last = np.clip(est, mission.fence_min + 0.2, mission.fence_max - 0.2)
    sp, _ = s.filter(0.0, np.arange(9), raw, est, last)
    margin, step = mission.spec.geofence.margin, mission.spec.safety.max_step
    assert np.all(np.isfinite(sp))
    assert np.all(sp >= mission.fence_min + margin - 1e-9) and np.all(sp <= mission.fence_max - margin + 1e-9)
    inside = np.all((est >= mission.fence_min + margin) & (est <= mission.fence_max - margin), axis=1)
    dist = np.linalg.norm(sp - est, axis=1)
    assert np.all(dist[inside] <= step + 1e-9)


# ----------------------------------------------------------------------------- compiled rules vs numpy
def _ref_sanitize(raw, est, last_safe, max_step):  # the numpy formulation the kernels replaced
    finite = np.all(np.isfinite(raw), axis=-1)
    fallback = np.where(np.all(np.isfinite(last_safe), axis=-1, keepdims=True), last_safe, est)
    out = np.where(finite[:, None], raw, fallback)
    base = np.where(np.all(np.isfinite(est), axis=-1, keepdims=True), est, out)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        step = out - base
        norm = np.linalg.norm(step, axis=-1)
        long = norm > max_step
        scale = np.where(long, max_step / np.where(norm > 0, norm, 1.0), 1.0)
        out = base + step * scale[:, None]
    out = np.where(np.all(np.isfinite(out), axis=-1, keepdims=True), out, fallback)
    return out, ~finite, long


def _messy(rng, m):
    a = rng.normal(size=(m, 3)) * rng.choice([0.1, 1.0, 10.0, 1e200], size=(m, 1))
    a[rng.random((m, 3)) < 0.08] = np.nan
    a[rng.random((m, 3)) < 0.04] = np.inf
    a[rng.random((m, 3)) < 0.04] = -np.inf
    return a


def test_compiled_rules_match_the_numpy_formulation_bit_for_bit():
    rng = np.random.default_rng(7)
    lo, hi = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.5])
    for _ in range(400):
        m = int(rng.integers(1, 12))
        raw, est, last = _messy(rng, m), _messy(rng, m), _messy(rng, m)
        for got, ref in zip(rules.sanitize(raw, est, last, 0.5), _ref_sanitize(raw, est, last, 0.5), strict=True):
            np.testing.assert_array_equal(got, ref)
        sp = rules.sanitize(raw, est, last, 0.5)[0]
        out, changed = rules.clamp_to_fence(sp, lo, hi, 0.2)
        ref = np.clip(sp, lo + 0.2, hi - 0.2)
        np.testing.assert_array_equal(out, ref)
        np.testing.assert_array_equal(changed, np.any(ref != sp, axis=-1))
        bad = np.any(est < lo - 0.3, axis=-1) | np.any(est > hi + 0.3, axis=-1) | ~np.all(np.isfinite(est), -1)
        np.testing.assert_array_equal(rules.outside_fence(est, lo, hi, 0.3), bad)


def test_fused_tick_decisions_equal_the_composed_rules():
    rng = np.random.default_rng(11)
    lo, hi = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.5])
    n = 7
    timers = [np.full(n, np.inf) for _ in range(3)]
    ref_timers = [t.copy() for t in timers]
    fired = floor_only = 0
    for k in range(300):
        now = 10.0 + 0.02 * k
        est = _messy(rng, n) * 0.3
        est_t = now - rng.choice([0.01, 0.2, 0.5, np.inf], size=n)
        heard = now - rng.choice([0.01, 0.4, np.inf], size=n)
        vbat = rng.choice([3.9, 3.3, 3.0, np.nan], size=n)
        ctrl, air, was_lost, down, up = (rng.random(n) < 0.7 for _ in range(5))
        watch = ctrl | (rng.random(n) < 0.3)  # the link rule also watches landing drones
        est[rng.random(n) < 0.2, 2] = -0.4  # under the floor (only, or with another face)
        est[0] = [0.0, 0.0, -0.4] if k < 150 else [2.5, 0.0, -0.4]  # the floor alone for 3 s, then a wall too
        inv = np.where(rng.random(n) < 0.3, now - rng.uniform(0, 0.6, n), np.inf)
        frz = np.where(rng.random(n) < 0.3, now - rng.uniform(0, 0.6, n), np.inf)
        anything, flags, age = rules.tick_decisions(
            now, est, est_t, heard, vbat, ctrl, air, was_lost, down, up, inv, frz, tuple(timers),
            link_timeout=0.3, invalid_hold=0.3, fence_lo=lo - 0.3, fence_hi=hi + 0.3, fence_hold=0.15,
            land_v=3.4, crit_v=3.1, sustain=2.0, watch=watch, floor_hold=1.0)
        # the same decisions from the rules one by one
        ref_age = now - np.maximum(est_t, heard)
        old = stale(ref_age, 0.3)
        outside = rules.outside_fence(est, lo, hi, 0.3)
        walls = rules.outside_fence(np.column_stack([est[:, :2], np.maximum(est[:, 2], lo[2])]), lo, hi, 0.3)
        _, ref_timers[0] = sustained(outside, ref_timers[0], now, 0.0)
        out = outside & (now - ref_timers[0] >= np.where(walls, 0.15, 1.0))  # the floor alone: 1 s
        vb = np.where(np.isfinite(vbat), vbat, np.inf)
        low, ref_timers[1] = sustained(vb < 3.4, ref_timers[1], now, 2.0)
        crit, ref_timers[2] = sustained(vb < 3.1, ref_timers[2], now, 1.0)
        expect = {
            rules.LOST: (old | down) & watch, rules.BACK: was_lost & ~old & up,
            rules.INVALID: ctrl & np.isfinite(inv) & (now - inv >= 0.3),
            rules.FROZEN: ctrl & np.isfinite(frz) & (now - frz >= 0.3),
            rules.OUTSIDE: out, rules.LOW: low, rules.CRITICAL: crit,
        }
        for bit, mask in expect.items():
            np.testing.assert_array_equal((flags & bit) != 0, mask, err_msg=f"bit {bit} at tick {k}")
        floor_only += int((out & ~walls).sum())
        np.testing.assert_array_equal(age, ref_age)
        for got, ref in zip(timers, ref_timers, strict=True):
            np.testing.assert_array_equal(got, ref)
        assert anything == bool(flags.any())
        fired += int(flags.any())
    assert fired > 100  # the random states exercise the bits, not just the quiet path
    assert floor_only > 5  # and the floor's own, longer debounce


def _ref_accept(idx, pos, t_recv, var, prev, prev_t, st, max_speed=4.0, margin=0.35, max_var=0.01):
    """The numpy formulation of the estimate acceptance that `accept_estimates` compiles."""
    dt = t_recv - prev_t
    jump, dist = implausible_jump(prev, pos, dt, max_speed, margin)
    var_bad = (var > max_var).any(-1) if var is not None else np.zeros(len(idx), bool)
    bad = jump | var_bad
    frozen = np.all(pos == st["last_raw"][idx], axis=1)
    st["last_raw"][idx] = pos
    st["heard"][idx] = np.maximum(st["heard"][idx], t_recv)
    st["frozen"][idx[~frozen]] = np.inf
    start = frozen & ~np.isfinite(st["frozen"][idx])
    st["frozen"][idx[start]] = t_recv[start]
    finite = np.all(np.isfinite(pos), axis=1)
    code = np.where(var_bad, rules.BAD_VARIANCE, np.where(~finite, rules.NON_FINITE,
                                                          np.where(jump, rules.JUMP, rules.ACCEPTED)))
    newly = bad & ~np.isfinite(st["invalid"][idx])
    st["invalid"][idx[newly]] = t_recv[newly]
    st["invalid"][idx[~bad]] = np.inf
    known = np.isfinite(dt) & np.all(np.isfinite(prev), axis=1)
    moving = ~bad & known & (dt > 1e-3)
    st["speed"][idx[moving]] = dist[moving] / dt[moving]
    return code


def test_compiled_estimate_acceptance_equals_the_numpy_formulation():
    rng = np.random.default_rng(5)
    n = 6
    mk = lambda: {"last_raw": np.full((n, 3), np.nan), "heard": np.full(n, -np.inf), "frozen": np.full(n, np.inf),  # noqa: E731
                  "invalid": np.full(n, np.inf), "speed": np.zeros(n)}
    got_st, ref_st = mk(), mk()
    codes = set()
    for k in range(400):
        m = int(rng.integers(1, n + 1))
        idx = np.sort(rng.choice(n, m, replace=False)).astype(np.intp)
        pos = _messy(rng, m) * 0.2
        repeat = rng.random(m) < 0.2  # bit-for-bit repeats: frozen estimates
        pos[repeat] = got_st["last_raw"][idx[repeat]]
        t_recv = 0.02 * k + rng.uniform(0, 0.01, m)
        prev, prev_t = _messy(rng, m) * 0.2, t_recv - rng.choice([0.02, 0.0005, np.inf], size=m)
        var = rng.uniform(0, 0.02, (m, 3)) if k % 3 == 0 else None
        code = rules.accept_estimates(idx, pos, t_recv, var, prev, prev_t, max_speed=4.0, margin=0.35,
                                      max_variance=0.01, last_raw=got_st["last_raw"], heard_t=got_st["heard"],
                                      frozen_since=got_st["frozen"], invalid_since=got_st["invalid"],
                                      speed=got_st["speed"])
        np.testing.assert_array_equal(code, _ref_accept(idx, pos, t_recv, var, prev, prev_t, ref_st))
        for key in got_st:
            np.testing.assert_array_equal(got_st[key], ref_st[key], err_msg=f"{key} at step {k}")
        codes.update(code.tolist())
    assert codes == {rules.ACCEPTED, rules.BAD_VARIANCE, rules.NON_FINITE, rules.JUMP}
