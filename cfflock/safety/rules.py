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
    finite = np.isfinite(raw).all(-1)
    fallback = np.where(np.isfinite(last_safe).all(-1)[:, None], last_safe, est)
    out = raw if finite.all() else np.where(finite[:, None], raw, fallback)
    est_ok = np.isfinite(est).all(-1)
    base = est if est_ok.all() else np.where(est_ok[:, None], est, out)
    step = out - base
    if np.abs(step).max(initial=0.0) < 1e100:  # the usual case: finite, nothing can overflow
        norm = np.sqrt((step * step).sum(-1))
        long = norm > max_step
        if not long.any():
            return out, ~finite, long
        out = base + step * (max_step / np.where(long, norm, max_step))[:, None]
    else:
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # huge steps overflow: scale 0
            norm = np.sqrt((step * step).sum(-1))
            long = norm > max_step
            out = base + step * np.where(long, max_step / np.where(norm > 0, norm, 1.0), 1.0)[:, None]
    out = np.where(np.isfinite(out).all(-1)[:, None], out, fallback)
    return out, ~finite, long


def clamp_to_fence(sp: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Clamp set-points into the fence shrunk by `margin`; returns (clamped, mask of changed rows)."""
    out = np.minimum(np.maximum(sp, lo + margin), hi - margin)  # np.clip's result, without its wrapper cost
    changed = (out != sp).any(-1)
    return out, changed


def outside_fence(est: np.ndarray, lo: np.ndarray, hi: np.ndarray, tolerance: float) -> np.ndarray:
    """Drones whose estimate is outside the fence by more than `tolerance` (non-finite counts as outside)."""
    est = np.asarray(est, float)
    inside = (est >= lo - tolerance) & (est <= hi + tolerance)  # NaN compares false: outside
    return ~inside.all(-1)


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
    v = new - prev
    dist = np.sqrt((v * v).sum(-1))  # NaN where either side is unknown: never "<=", masked by `known`
    jump = known & ~(dist <= max_speed * np.maximum(np.where(known, dt, 0.0), 0.0) + margin)
    return jump | ~np.isfinite(new).all(-1), dist


def sustained(flag: np.ndarray, since: np.ndarray, t: float, hold: float) -> tuple[np.ndarray, np.ndarray]:
    """Debounce: a flag counts once it has been continuously true for `hold` s. Returns (fired, since)."""
    since = np.where(flag, np.fmin(since, t), np.inf)  # since ≤ t when set, inf when not
    return flag & (t - since >= hold), since


def gap_obstacles(positions: np.ndarray, radius: float) -> np.ndarray:
    """Drones that left the flock (landing, lost) become vertical cylinders the others avoid."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    ok = np.all(np.isfinite(positions), axis=-1)
    p = positions[ok]
    return np.column_stack([p[:, 0], p[:, 1], np.full(len(p), radius)]) if len(p) else np.zeros((0, 3))
