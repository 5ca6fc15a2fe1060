"""Staggered landing: the lowest drone of each column lands first; separate columns land together."""

from __future__ import annotations

import numpy as np
import pytest

from cfflock.landing import (
    KEEP_APART_M,
    SIDESTEP_LAYER_M,
    SIDESTEP_SEP_M,
    SPOT_CLEARANCE_M,
    keep_apart,
    landing_spots,
    may_descend,
)


def test_stacked_drones_land_lowest_first():
    pos = np.array([[0.0, 0.0, 2.0], [0.1, 0.0, 1.0], [3.0, 0.0, 1.5]])
    waiting = np.ones(3, bool)
    airborne = np.ones(3, bool)
    assert may_descend(pos, waiting, airborne).tolist() == [False, True, True]
    airborne[1] = False  # the lower one has landed: the column is free
    assert may_descend(pos, waiting & airborne, airborne).tolist() == [True, False, True]


def test_a_descending_drone_below_blocks_but_not_one_beside():
    pos = np.array([[0.0, 0.0, 2.0], [0.3, 0.0, 0.5], [0.6, 0.0, 0.4]])
    waiting = np.array([True, False, False])
    airborne = np.array([True, True, False])  # drone 1 is still descending, drone 2 is down
    assert not may_descend(pos, waiting, airborne)[0]
    pos[1, :2] = [0.6, 0.0]  # 0.6 m away in xy: another column
    assert may_descend(pos, waiting, airborne)[0]


def test_equal_heights_release_one_of_the_pair_and_no_deadlock():
    rng = np.random.default_rng(0)
    pos = np.column_stack([rng.uniform(-0.3, 0.3, (12, 2)), np.full(12, 1.0)])
    waiting = np.ones(12, bool)
    airborne = np.ones(12, bool)
    released = 0
    for _ in range(12):  # landing one column-minimum at a time empties the flock
        ok = may_descend(pos, waiting, airborne)
        assert ok.any()
        i = int(np.flatnonzero(ok)[0])
        waiting[i] = airborne[i] = False
        released += 1
    assert released == 12 and not waiting.any()


def test_no_drones_and_nan_positions_are_harmless():
    assert may_descend(np.zeros((0, 3)), np.zeros(0, bool), np.zeros(0, bool)).shape == (0,)
    pos = np.array([[np.nan, np.nan, np.nan], [0.0, 0.0, 1.0]])
    assert may_descend(pos, np.ones(2, bool), np.ones(2, bool)).tolist() == [True, True]


def test_landing_spot_is_own_xy_when_clear_and_side_steps_otherwise():
    from cfflock.landing import SPOT_CLEARANCE_M, landing_spots

    pos = np.array([[0.0, 0.0, 1.5], [2.0, 0.0, 1.5]])
    waiting = np.array([True, True])
    airborne = np.array([True, True])
    grounded = np.array([[0.1, 0.0]])  # a drone already down right under drone 0
    spots = landing_spots(pos, waiting, grounded, airborne)
    assert np.allclose(spots[1], pos[1, :2])  # clear: lands where it is
    assert np.linalg.norm(spots[0] - grounded[0]) >= SPOT_CLEARANCE_M  # side-steps clear of the landed one
    assert np.linalg.norm(spots[0] - pos[1, :2]) >= 0.45  # and not onto the neighbour at its height
    assert np.linalg.norm(spots[0] - pos[0, :2]) <= 1.0


def test_landing_spots_are_mutually_clear_and_none_means_wait():
    from cfflock.landing import SPOT_CLEARANCE_M, landing_spots

    pos = np.array([[0.0, 0.0, 1.0], [0.05, 0.0, 1.6]])
    spots = landing_spots(pos, np.array([True, True]), np.zeros((0, 2)), np.array([True, True]))
    assert np.linalg.norm(spots[0] - spots[1]) >= SPOT_CLEARANCE_M  # the higher one gives way
    # boxed in at its height on every side: no clear spot, so it waits (NaN)
    ring = [[r * np.cos(a), r * np.sin(a), 1.0] for r in (0.5, 1.0) for a in np.linspace(0, 2 * np.pi, 16, False)]
    crowd = np.array([[0.0, 0.0, 1.0], *ring])
    air = np.ones(len(crowd), bool)
    wait = np.zeros(len(crowd), bool)
    wait[0] = True
    spots = landing_spots(crowd, wait, np.array([[0.0, 0.1]]), air)
    assert np.all(np.isnan(spots[0]))


def test_spots_keep_their_clearances_on_random_flocks():
    rng = np.random.default_rng(4)
    lo, hi = np.array([-2.5, -2.5]), np.array([2.5, 2.5])
    moved = 0
    for _ in range(300):
        n = int(rng.integers(2, 31))
        pos = rng.uniform([-2, -2, 0.3], [2, 2, 2.5], size=(n, 3))
        waiting = rng.random(n) < 0.6
        airborne = np.ones(n, bool)
        grounded = rng.uniform(-2, 2, size=(int(rng.integers(0, 6)), 2))
        spots = landing_spots(pos, waiting, grounded, airborne, bounds=(lo, hi))
        given = [i for i in range(n) if waiting[i] and np.isfinite(spots[i]).all()]
        for i in range(n):
            if not waiting[i]:
                assert np.array_equal(spots[i], pos[i, :2])  # only waiting drones get a spot
        for i in given:
            s = spots[i]
            if not np.array_equal(s, pos[i, :2]):
                moved += 1
                assert np.all(s >= lo) and np.all(s <= hi)
                others = [j for j in range(n) if j != i and abs(pos[j, 2] - pos[i, 2]) < SIDESTEP_LAYER_M]
                assert all(np.linalg.norm(s - pos[j, :2]) >= SIDESTEP_SEP_M for j in others)
            assert all(np.linalg.norm(s - g) >= SPOT_CLEARANCE_M - 1e-12 for g in grounded)
            for j in given:  # spots keep clear of each other (whichever chose first)
                if j != i:
                    assert np.linalg.norm(s - spots[j]) >= SPOT_CLEARANCE_M - 1e-12
    assert moved > 50  # side-steps were exercised, not only drones already clear


def _dist_to_segment(q, a, b):
    v = b - a
    u = 0.0 if not v.any() else float(np.clip(np.dot(q - a, v) / np.dot(v, v), 0.0, 1.0))
    return float(np.linalg.norm(a + u * v - q))


def test_a_free_target_from_last_tick_is_kept():
    pos = np.array([[0.0, 0.0, 2.0]])
    grounded = np.array([[0.0, 0.0]])
    first = landing_spots(pos, np.array([True]), grounded, np.array([True]))[0]
    assert np.allclose(first, [0.5, 0.0])  # the first ring point
    kept = landing_spots(pos, np.array([True]), grounded, np.array([True]), prefer=np.array([[0.0, 0.75]]))[0]
    assert np.allclose(kept, [0.0, 0.75])
    taken = landing_spots(pos, np.array([True]), np.vstack([grounded, [[0.0, 0.9]]]), np.array([True]),
                          prefer=np.array([[0.0, 0.75]]))[0]
    assert not np.allclose(taken, [0.0, 0.75])  # no longer free: a new one is chosen


def test_the_way_to_a_side_step_target_keeps_clear_of_drones_at_that_height():
    pos = np.array([[0.0, 0.0, 2.0], [0.6, 0.0, 2.0], [0.6, 0.0, 0.5]])
    waiting = np.array([True, False, False])
    airborne = np.ones(3, bool)
    spot = landing_spots(pos, waiting, np.array([[0.0, 0.0]]), airborne)[0]
    assert np.isfinite(spot).all()
    assert _dist_to_segment(pos[1, :2], pos[0, :2], spot) >= SIDESTEP_SEP_M  # not through drone 1
    # a drone 1.5 m below (another layer, not descending) constrains neither the spot nor the way
    low = landing_spots(pos[[0, 2]], waiting[[0, 2]], np.array([[0.0, 0.0]]), airborne[[0, 2]])[0]
    assert np.allclose(low, [0.5, 0.0])


def test_a_lone_drone_finds_a_spot_beside_a_dense_landed_field():
    g = np.stack(np.meshgrid(np.arange(-3, 4) * 0.5, np.arange(-3, 4) * 0.5), -1).reshape(-1, 2)  # 7 x 7, 0.5 m
    spot = landing_spots(np.array([[0.1, 0.1, 2.0]]), np.array([True]), g, np.array([True]))[0]
    assert np.isfinite(spot).all()
    assert np.min(np.linalg.norm(g - spot, axis=1)) >= SPOT_CLEARANCE_M
    assert np.linalg.norm(spot - [0.1, 0.1]) > 1.25  # beyond the rings the old search stopped at


def _ref_keep_apart(pos, hold, active, others, radius, floor):
    """The numpy formulation `keep_apart` compiles."""
    out = hold.copy()
    n = len(pos)
    for i in range(n):
        if not active[i] or not np.isfinite(pos[i]).all() or not np.isfinite(hold[i]).all():
            continue
        push = np.zeros(3)
        for j in range(n):
            if j == i or not others[j] or not np.isfinite(pos[j]).all():
                continue
            v = pos[i] - pos[j]
            d = float(np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
            if d < radius:
                push = push + ((radius - d) / d * v if d > 1e-9 else np.array([0.0, 0.0, radius if i > j else -radius]))
        m = float(np.sqrt(push[0] * push[0] + push[1] * push[1] + push[2] * push[2]))
        if m > radius:
            push = push * radius / m
        out[i, :2] = hold[i, :2] + push[:2]
        out[i, 2] = max(hold[i, 2] + push[2], min(hold[i, 2], floor))
    return out


def test_keep_apart_equals_its_numpy_formulation():
    rng = np.random.default_rng(12)
    pushed = 0
    for _ in range(300):
        n = int(rng.integers(1, 20))
        pos = rng.uniform([-1, -1, 0.2], [1, 1, 2.0], size=(n, 3))
        pos[rng.random(n) < 0.05] = np.nan
        if n > 1 and rng.random() < 0.1:
            pos[1] = pos[0]  # on top of each other
        hold = pos + rng.normal(0, 0.2, size=(n, 3))
        active, others = rng.random(n) < 0.6, rng.random(n) < 0.8
        got = keep_apart(pos, hold, active, others, 0.45, 0.5)
        ref = _ref_keep_apart(pos, hold, active, others, 0.45, 0.5)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        pushed += int(np.any(np.abs(got - hold) > 1e-12))
    assert pushed > 50


def test_two_queued_drones_with_one_hold_settle_apart():
    """The vertical case of docs/safety.md: both hold the same point; the spring parts them by 2/3 radius."""
    pos = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 1.9]])
    hold = np.array([[0.0, 0.0, 1.7], [0.0, 0.0, 1.7]])
    both = np.ones(2, bool)
    for _ in range(300):  # the drones follow their set-points with a lag, as the LLC does
        pos = pos + 0.2 * (keep_apart(pos, hold, both, both) - pos)
    assert np.linalg.norm(pos[0] - pos[1]) == pytest.approx(2 / 3 * KEEP_APART_M, abs=1e-6)
    assert pos[1, 2] > pos[0, 2]


def test_keep_apart_leaves_distant_and_inactive_drones_on_their_hold():
    pos = np.array([[0.0, 0.0, 1.5], [1.0, 0.0, 1.5], [0.1, 0.0, 1.5]])
    hold = pos.copy()
    out = keep_apart(pos, hold, np.array([False, True, False]), np.ones(3, bool))
    np.testing.assert_array_equal(out, hold)  # drone 1 is 0.9 m from the others; 0 and 2 are not queued
    low = keep_apart(np.array([[0.0, 0.0, 0.6], [0.0, 0.0, 0.9]]), np.array([[0.0, 0.0, 0.6], [0, 0, 0.9]]),
                     np.array([True, False]), np.ones(2, bool))
    assert low[0, 2] == pytest.approx(0.5)  # pushed down, but never below the floor


def test_the_way_to_a_side_step_keeps_clear_of_a_descending_drone_at_any_height():
    """The loop_stall@1 near miss: a side-step 0.55 m toward a neighbour coming down through its height."""
    pos = np.array([[0.0, 0.0, 0.6], [0.55, 0.0, 0.3], [0.0, 0.1, 0.0]])
    waiting = np.array([True, False, False])
    airborne = np.array([True, False, False])  # drone 1 is below NEAR_GROUND: not airborne, but descending
    descending = np.array([False, True, False])
    spot = landing_spots(pos, waiting, pos[[1, 2], :2], airborne, descending=descending)[0]
    assert np.isfinite(spot).all()
    assert _dist_to_segment(pos[1, :2], pos[0, :2], spot) >= SIDESTEP_SEP_M - 1e-12


def test_a_lost_drone_is_avoided_at_every_height():
    pos = np.array([[0.0, 0.0, 2.0], [0.6, 0.0, 0.5]])  # drone 1 lost: last seen 1.5 m lower
    args = (pos, np.array([True, False]), np.array([[0.0, 0.1]]), np.array([True, False]))
    free = landing_spots(*args)[0]
    assert np.allclose(free, [0.5, 0.0])  # another height: the first ring point, right over it
    spot = landing_spots(*args, everywhere=np.array([False, True]))[0]
    assert np.linalg.norm(spot - pos[1, :2]) >= SIDESTEP_SEP_M
    assert _dist_to_segment(pos[1, :2], pos[0, :2], spot) >= SIDESTEP_SEP_M - 1e-12


def _ref_may_descend(pos, waiting, airborne, r_xy=0.6, z_margin=0.05):
    """The all-pairs numpy form may_descend had before issue 15 (an n x n matrix a tick)."""
    n = len(pos)
    dxy = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=-1)
    dz = pos[:, 2][:, None] - pos[:, 2][None, :]
    idx = np.arange(n)
    below = (dz > z_margin) | ((np.abs(dz) <= z_margin) & (idx[None, :] < idx[:, None]))
    blocks = (dxy < r_xy) & below & airborne[None, :] & (idx[None, :] != idx[:, None])
    return waiting & ~blocks.any(axis=1)


def _dense_flock(rng, n):
    """A landing queue of n drones: a 3-D blob at about flock density, with NaN rows, twins and equal heights."""
    side = 0.45 * n ** (1 / 3)
    pos = rng.uniform([-side, -side, 0.3], [side, side, 0.3 + side], size=(n, 3))
    pos[rng.random(n) < 0.02] = np.nan
    pos[1] = pos[0]
    pos[3, 2] = pos[2, 2] + 0.05  # on the margin of "equal height"
    pos[5, :2] = pos[4, :2] + [0.6, 0.0]  # on the column radius
    return pos


@pytest.mark.parametrize("n", [8, 60, 129, 300, 1000])
def test_large_flock_column_and_keep_apart_are_the_all_pairs_answers(n, monkeypatch):
    import cfflock.landing as landing

    rng = np.random.default_rng(n)
    for _ in range(5):
        pos = _dense_flock(rng, n)
        waiting, airborne = rng.random(n) < 0.5, rng.random(n) < 0.8
        got = may_descend(pos, waiting, airborne)
        assert got.tolist() == _ref_may_descend(pos, waiting, airborne).tolist()
        hold = pos + rng.normal(0, 0.2, size=(n, 3))
        fast = keep_apart(pos, hold, waiting, airborne)
        with monkeypatch.context() as mp:
            mp.setattr(landing, "DENSE_MAX", 10**9)  # the all-pairs loop at any size
            dense = keep_apart(pos, hold, waiting, airborne)
            assert may_descend(pos, waiting, airborne).tolist() == got.tolist()
        np.testing.assert_array_equal(fast, dense)
        assert 0 < got.sum() < waiting.sum() or n < 10


@pytest.mark.parametrize("n", [9, 30, 200, 1000])
def test_the_grid_spot_search_is_the_all_pairs_search(n):
    from landing_reference import landing_spots_all_pairs

    rng = np.random.default_rng(100 + n)
    searched = 0
    for trial in range(6 if n < 1000 else 3):
        pos = _dense_flock(rng, n)
        state = rng.choice(4, size=n, p=[0.5, 0.2, 0.1, 0.2])  # waiting, descending, lost, landed
        waiting, desc, lost = state == 0, state == 1, state == 2
        grounded = np.concatenate([pos[state == 3, :2] + rng.normal(0, 0.2, ((state == 3).sum(), 2)),
                                   pos[desc | lost, :2]])
        airborne = state != 3
        prefer = np.where((rng.random(n) < 0.3)[:, None], pos[:, :2] + rng.normal(0, 0.6, (n, 2)), np.nan)
        side = np.nanmax(np.abs(pos[:, :2]))
        bounds = None if trial % 2 else (np.array([-side, -side]), np.array([side, side]) * 0.9)
        args = (pos, waiting, grounded, airborne)
        kw = dict(descending=desc, bounds=bounds, prefer=prefer, everywhere=lost)
        got, want = landing_spots(*args, **kw), landing_spots_all_pairs(*args, **kw)
        np.testing.assert_array_equal(got, want)
        moved = np.isfinite(got).all(axis=1) & (np.abs(got - pos[:, :2]) > 0).any(axis=1)
        searched += int(moved.sum() + (~np.isfinite(got[waiting])).any(axis=1).sum())
    assert searched > 0  # side-steps were searched, not only own spots kept


def test_a_queued_flock_drone_holds_where_it_is_not_at_its_last_set_point():
    """Two drones 0.6 m apart whose last SPC set-points lie 0.1 m apart must not fly there when the flock
    queues to land (missions/swarm.yaml, 300 drones: two such drones crossed at 0.062 m in ground truth)."""
    from pathlib import Path

    from cfflock.clock import SimClock
    from cfflock.flight.session import RunOptions, wire
    from cfflock.mission import load_mission
    from cfflock.vocab import FLOCK

    m = load_mission(Path(__file__).resolve().parents[1] / "missions" / "paper_obs3.yaml", drones=4)
    run = wire(m, RunOptions(log_dir=None, clock=SimClock()))
    f = run.loop.fleet
    f.state[:] = [FLOCK] * 4
    f.est_smooth[:] = [[0.0, 0.0, 2.0], [0.6, 0.0, 2.0], [3.0, 0.0, 2.0], [3.0, 3.0, 2.0]]
    f.last_sent[:] = [[0.25, 0.0, 2.0], [0.35, 0.0, 2.0], [3.1, 0.0, 2.0], [3.0, 3.0, 2.1]]
    f.queue_landing("timeline", "timeline")
    assert all(s != FLOCK for s in f.state)
    held = f.last_sent.copy()
    np.testing.assert_array_equal(held[[0, 1]], [[0.0, 0.0, 2.0], [0.6, 0.0, 2.0]])
    assert np.linalg.norm(held[0] - held[1]) == pytest.approx(0.6)
