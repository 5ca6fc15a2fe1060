"""Safety rules as pure functions of arrays: what may be sent, and which drones must come down.

No time, no radio: the caller passes the clock reading and the state, so every rule is testable alone.
"""

from __future__ import annotations

import numpy as np


def sanitize(
    raw: np.ndarray, est: np.ndarray, last_safe: np.ndarray, max_step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Non-finite set-points hold the last safe one; steps longer than `max_step` from the estimate shrink.

    Returns (set-points, held mask, shortened mask). The step limit is measured from the estimate, not the
    last set-point, so it bounds how hard the LLC is pulled even when estimates jump.
    """
    raw = np.asarray(raw, float)
    finite = np.all(np.isfinite(raw), axis=-1)
    fallback = np.where(np.all(np.isfinite(last_safe), axis=-1, keepdims=True), last_safe, est)
    out = np.where(finite[:, None], raw, fallback)
    base = np.where(np.all(np.isfinite(est), axis=-1, keepdims=True), est, out)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # huge steps overflow to inf: scale 0
        step = out - base
        norm = np.linalg.norm(step, axis=-1)
        long = norm > max_step
        scale = np.where(long, max_step / np.where(norm > 0, norm, 1.0), 1.0)
    out = base + step * scale[:, None]
    out = np.where(np.all(np.isfinite(out), axis=-1, keepdims=True), out, fallback)
    return out, ~finite, long


def clamp_to_fence(sp: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Clamp set-points into the fence shrunk by `margin`; returns (clamped, mask of changed rows)."""
    inner_lo, inner_hi = lo + margin, hi - margin
    out = np.clip(sp, inner_lo, inner_hi)
    changed = np.any(out != sp, axis=-1)
    return out, changed


def outside_fence(est: np.ndarray, lo: np.ndarray, hi: np.ndarray, tolerance: float) -> np.ndarray:
    """Drones whose estimate is outside the fence by more than `tolerance` (non-finite counts as outside)."""
    est = np.asarray(est, float)
    bad = np.any(est < lo - tolerance, axis=-1) | np.any(est > hi + tolerance, axis=-1)
    return bad | ~np.all(np.isfinite(est), axis=-1)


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
    known = np.isfinite(dt) & np.all(np.isfinite(prev), axis=-1)
    with np.errstate(invalid="ignore"):
        dist = np.linalg.norm(new - prev, axis=-1)
        jump = known & ~(dist <= max_speed * np.maximum(np.where(known, dt, 0.0), 0.0) + margin)
    return jump | ~np.all(np.isfinite(new), axis=-1), dist


def sustained(flag: np.ndarray, since: np.ndarray, t: float, hold: float) -> tuple[np.ndarray, np.ndarray]:
    """Debounce: a flag counts once it has been continuously true for `hold` s. Returns (fired, since)."""
    since = np.where(flag, np.where(np.isfinite(since), since, t), np.inf)
    return flag & (t - since >= hold), since


def gap_obstacles(positions: np.ndarray, radius: float) -> np.ndarray:
    """Drones that left the flock (landing, lost) become vertical cylinders the others avoid."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    ok = np.all(np.isfinite(positions), axis=-1)
    p = positions[ok]
    return np.column_stack([p[:, 0], p[:, 1], np.full(len(p), radius)]) if len(p) else np.zeros((0, 3))
