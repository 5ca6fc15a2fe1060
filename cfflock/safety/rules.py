"""Safety rules as pure functions of arrays: what may be sent, and which drones must come down.

No time, no radio: the caller passes the clock reading and the state, so every rule is testable alone.
The per-row rules that run on every tick (sanitize, clamp, fence, estimate acceptance, the fused
decisions) are small numba loops: as numpy expressions on 9×3 arrays they cost ~150 µs per tick in call
overhead, more than the controller.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_R = "float64[:, ::1]"


def _arr(a, shape: tuple[int, ...]) -> np.ndarray:
    """float64, C-contiguous, writeable (the kernels' signature), copying only when it must."""
    a = np.asarray(a, dtype=np.float64)
    if a.shape != shape:
        a = np.broadcast_to(a.reshape(-1, 3) if len(shape) == 2 else a, shape)
    if not (a.flags.c_contiguous and a.flags.writeable):
        a = a.copy()
    return a


def _rows(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return _arr(a, (a.size // 3, 3))


def _vec3(a) -> np.ndarray:
    return _arr(a, (3,))


def _finite3(a, i) -> bool:  # pragma: no cover - inlined into the kernels
    return math.isfinite(a[i, 0]) and math.isfinite(a[i, 1]) and math.isfinite(a[i, 2])


_finite3 = njit(_finite3, inline="always")


@njit(f"void({_R}, {_R}, {_R}, float64, {_R}, boolean[::1], boolean[::1])", cache=True, nogil=True)
def _sanitize(raw, est, last, max_step, out, held, long):  # pragma: no cover - compiled
    for i in range(raw.shape[0]):
        raw_ok = _finite3(raw, i)
        fb = last if _finite3(last, i) else est  # the fallback row: last safe set-point, else the estimate
        src = raw if raw_ok else fb
        base = est if _finite3(est, i) else src
        s0 = src[i, 0] - base[i, 0]
        s1 = src[i, 1] - base[i, 1]
        s2 = src[i, 2] - base[i, 2]
        norm = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)  # inf on overflow, NaN with a NaN fallback
        lg = norm > max_step
        scale = (max_step / (norm if norm > 0 else 1.0)) if lg else 1.0  # inf -> 0
        o0 = base[i, 0] + s0 * scale
        o1 = base[i, 1] + s1 * scale
        o2 = base[i, 2] + s2 * scale
        if math.isfinite(o0) and math.isfinite(o1) and math.isfinite(o2):
            out[i, 0], out[i, 1], out[i, 2] = o0, o1, o2
        else:
            out[i, 0], out[i, 1], out[i, 2] = fb[i, 0], fb[i, 1], fb[i, 2]
        held[i] = not raw_ok
        long[i] = lg


def sanitize(
    raw: np.ndarray, est: np.ndarray, last_safe: np.ndarray, max_step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Non-finite set-points hold the last safe one; steps longer than `max_step` from the estimate shrink.

    Returns (set-points, held mask, shortened mask). The step limit is measured from the estimate, not the
    last set-point, so it bounds how hard the LLC is pulled even when estimates jump. A huge finite step
    that overflows becomes the fallback too.
    """
    raw, est, last_safe = _rows(raw), _rows(est), _rows(last_safe)
    m = len(raw)
    out, held, long = np.empty((m, 3)), np.empty(m, bool), np.empty(m, bool)
    _sanitize(raw, est, last_safe, float(max_step), out, held, long)
    return out, held, long


@njit(f"void({_R}, float64[::1], float64[::1], {_R}, boolean[::1])", cache=True, nogil=True)
def _clamp(sp, lo, hi, out, changed):  # pragma: no cover - compiled
    for i in range(sp.shape[0]):
        ch = False
        for c in range(3):
            v = sp[i, c]
            w = v if v != v else min(max(v, lo[c]), hi[c])  # NaN stays NaN (and counts as changed)
            out[i, c] = w
            ch = ch or not (w == v)
        changed[i] = ch


def clamp_to_fence(sp: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Clamp set-points into the fence shrunk by `margin`; returns (clamped, mask of changed rows)."""
    sp = _rows(sp)
    out, changed = np.empty_like(sp), np.empty(len(sp), bool)
    _clamp(sp, _vec3(lo) + margin, _vec3(hi) - margin, out, changed)
    return out, changed


@njit(f"void({_R}, float64[::1], float64[::1], boolean[::1])", cache=True, nogil=True)
def _outside(est, lo, hi, out):  # pragma: no cover - compiled
    for i in range(est.shape[0]):
        inside = True
        for c in range(3):
            v = est[i, c]
            inside = inside and (v >= lo[c]) and (v <= hi[c])  # NaN compares false: outside
        out[i] = not inside


def outside_fence(est: np.ndarray, lo: np.ndarray, hi: np.ndarray, tolerance: float) -> np.ndarray:
    """Drones whose estimate is outside the fence by more than `tolerance` (non-finite counts as outside)."""
    est = _rows(est)
    out = np.empty(len(est), bool)
    _outside(est, _vec3(lo) - tolerance, _vec3(hi) + tolerance, out)
    return out


# codes of `accept_estimates`, in the order a rejection is explained
ACCEPTED, BAD_VARIANCE, NON_FINITE, JUMP = 0, 1, 2, 3


@njit("void(int64[::1], float64[:, ::1], float64[::1], float64[:, ::1], float64, float64[:, ::1], float64[::1], "
      "float64, float64, float64[:, ::1], float64[::1], float64[::1], float64[::1], float64[::1], int64[::1])",
      cache=True, nogil=True)
def _accept(idx, pos, t_recv, var, max_var, prev, prev_t, max_speed, margin, last_raw, heard_t, frozen_since,
            invalid_since, speed, code):  # pragma: no cover - compiled
    has_var = var.shape[0] > 0
    for k in range(idx.shape[0]):
        i = idx[k]
        dt = t_recv[k] - prev_t[k]
        v0 = pos[k, 0] - prev[k, 0]
        v1 = pos[k, 1] - prev[k, 1]
        v2 = pos[k, 2] - prev[k, 2]
        d = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        known = math.isfinite(dt) and _finite3(prev, k)
        limit = max_speed * max(dt if known else 0.0, 0.0) + margin
        finite = _finite3(pos, k)
        c = ACCEPTED
        if has_var and (var[k, 0] > max_var or var[k, 1] > max_var or var[k, 2] > max_var):
            c = BAD_VARIANCE
        elif not finite:
            c = NON_FINITE
        elif known and not (d <= limit):
            c = JUMP
        code[k] = c
        frozen = pos[k, 0] == last_raw[i, 0] and pos[k, 1] == last_raw[i, 1] and pos[k, 2] == last_raw[i, 2]
        last_raw[i, 0], last_raw[i, 1], last_raw[i, 2] = pos[k, 0], pos[k, 1], pos[k, 2]
        heard_t[i] = max(heard_t[i], t_recv[k])
        if not frozen:
            frozen_since[i] = math.inf
        elif not math.isfinite(frozen_since[i]):
            frozen_since[i] = t_recv[k]
        if c != ACCEPTED:
            if not math.isfinite(invalid_since[i]):
                invalid_since[i] = t_recv[k]
        else:
            invalid_since[i] = math.inf
            if dt > 1e-3 and math.isfinite(dt) and math.isfinite(d):
                speed[i] = d / dt


def accept_estimates(idx: np.ndarray, pos: np.ndarray, t_recv: np.ndarray, var: np.ndarray | None,
                     prev: np.ndarray, prev_t: np.ndarray, *, max_speed: float, margin: float, max_variance: float,
                     last_raw: np.ndarray, heard_t: np.ndarray, frozen_since: np.ndarray,
                     invalid_since: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Judge new estimates of distinct drones `idx` (codes above): a jump further than the drone could fly
    since its previous estimate (plus a noise margin; non-finite positions count, a drone without a previous
    estimate never jumps), the variance limit, a frozen-estimate timer (bit-for-bit repeats), the
    invalid-since timer and the speed, updated in place on the per-drone arrays. The tests hold this to its
    numpy formulation."""
    m = len(idx)
    code = np.empty(m, np.int64)
    v = np.zeros((0, 3)) if var is None else _rows(var)
    _accept(np.ascontiguousarray(idx, np.int64), _rows(pos), _arr(t_recv, (m,)), v, float(max_variance),
            _rows(prev), _arr(prev_t, (m,)), float(max_speed), float(margin), last_raw, heard_t, frozen_since,
            invalid_since, speed, code)
    return code


# ----------------------------------------------------------------------------- per-tick decisions, fused
# Bits of `tick_decisions`' flags: the raw per-drone conditions; the layer turns them into actions.
LOST, BACK, INVALID, FROZEN, OUTSIDE, LOW, CRITICAL = 1, 2, 4, 8, 16, 32, 64


_V, _B = "float64[::1]", "boolean[::1]"


@njit(f"boolean(float64, {_R}, {_V}, {_V}, {_V}, {_B}, {_B}, {_B}, {_B}, {_B}, {_B}, {_V}, {_V}, {_V}, {_V}, "
      f"{_V}, float64, float64, {_V}, {_V}, float64, float64, float64, float64, float64, float64, int64[::1], {_V})",
      cache=True, nogil=True)
def _tick(now, est, est_t, heard_t, vbat, ctrl, watch, air, was_lost, link_down, link_up, invalid_since,
          frozen_since, out_since, low_since, crit_since, link_timeout, invalid_hold, lo, hi, fence_hold, floor_hold,
          land_v, crit_v, sustain, crit_sustain, flags, age):  # pragma: no cover - compiled
    anything = False
    for i in range(est.shape[0]):
        f = 0
        a = now - max(est_t[i], heard_t[i])
        age[i] = a
        stale = not (a <= link_timeout)  # never heard (NaN/inf) counts as stale
        if (stale or link_down[i]) and watch[i]:
            f |= 1
        if was_lost[i] and not stale and link_up[i]:
            f |= 2
        if ctrl[i] and math.isfinite(invalid_since[i]) and now - invalid_since[i] >= invalid_hold:
            f |= 4
        if ctrl[i] and math.isfinite(frozen_since[i]) and now - frozen_since[i] >= invalid_hold:
            f |= 8
        walls = True  # inside every face but the floor
        for c in range(3):
            walls = walls and (est[i, c] >= lo[c] or c == 2) and (est[i, c] <= hi[c])
        inside = walls and est[i, 2] >= lo[2]
        # debounced conditions: the start time is kept while the condition holds, reset when it does not
        out_since[i] = min(out_since[i], now) if not inside else math.inf
        if not inside and now - out_since[i] >= (floor_hold if walls else fence_hold):
            f |= 16
        vb = vbat[i] if math.isfinite(vbat[i]) else math.inf
        low = vb < land_v
        low_since[i] = min(low_since[i], now) if low else math.inf
        if low and now - low_since[i] >= sustain:
            f |= 32
        crit = vb < crit_v
        crit_since[i] = min(crit_since[i], now) if crit else math.inf
        if crit and now - crit_since[i] >= crit_sustain:
            f |= 64
        flags[i] = f
        anything = anything or f != 0
    return anything


def tick_decisions(now: float, est: np.ndarray, est_t: np.ndarray, heard_t: np.ndarray, vbat: np.ndarray,
                   ctrl: np.ndarray, air: np.ndarray, was_lost: np.ndarray, link_down: np.ndarray,
                   link_up: np.ndarray, invalid_since: np.ndarray, frozen_since: np.ndarray,
                   timers: tuple[np.ndarray, np.ndarray, np.ndarray], *, link_timeout: float, invalid_hold: float,
                   fence_lo: np.ndarray, fence_hi: np.ndarray, fence_hold: float, land_v: float, crit_v: float,
                   sustain: float, watch: np.ndarray | None = None,
                   floor_hold: float | None = None) -> tuple[bool, np.ndarray, np.ndarray]:
    """Every per-drone condition of one tick in one pass: a stale link (no packet for `link_timeout`, never
    heard counts) of a `watch`ed drone (default: the controlled ones), `outside_fence` and the debounced fence
    and battery conditions, applied to the flock's state (fence bounds already widened by the tolerance).
    The tests hold it to the composed numpy rules.

    The floor is debounced for `floor_hold` (default `fence_hold`) when it is the only face crossed: the
    floor is the ground, which no drone flies through, so an estimate below it is positioning noise near the
    ground (LPS noise is correlated over ~0.3 s) or a broken estimator, never a drone leaving the volume.

    `timers` = (outside, battery low, battery critical) start times, updated in place. Returns
    (anything set, flags (n,) of the bits above, age of the last packet heard (n,)).
    """
    n = len(est)
    flags, age = np.empty(n, np.int64), np.empty(n)
    out_since, low_since, crit_since = timers
    watch = ctrl if watch is None else watch
    floor_hold = fence_hold if floor_hold is None else floor_hold
    anything = _tick(float(now), est, est_t, heard_t, vbat, ctrl, watch, air, was_lost, link_down, link_up,
                     invalid_since, frozen_since, out_since, low_since, crit_since, float(link_timeout),
                     float(invalid_hold), _vec3(fence_lo), _vec3(fence_hi), float(fence_hold), float(floor_hold),
                     float(land_v), float(crit_v), float(sustain), min(1.0, float(sustain)), flags, age)
    return bool(anything), flags, age


def gap_obstacles(positions: np.ndarray, radius: float) -> np.ndarray:
    """Drones that left the flock (landing, lost) become vertical cylinders the others avoid."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    ok = np.all(np.isfinite(positions), axis=-1)
    p = positions[ok]
    return np.column_stack([p[:, 0], p[:, 1], np.full(len(p), radius)]) if len(p) else np.zeros((0, 3))
