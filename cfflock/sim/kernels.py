"""The mock fleet's per-substep and per-log-packet arithmetic, compiled with numba.

At 50 Hz control and a 5 ms grid the fleet takes four substeps per tick; as numpy calls on (n,3) arrays
each substep cost ~25 µs of call overhead at 9 drones, as much as the physics of a whole second, and the
telemetry of one log sample (battery, supervisor bits) another ~30 µs. The kernels run the same
element-wise operations in the same order as the numpy code they replaced (results are bit-identical),
and `integrate` stops where Python has work to do: a timer deadline or a ground contact.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_F2 = "float64[:, ::1]"
_SIG = (f"int64(int64, int64, float64, float64, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, "
        f"boolean, {_F2}, {_F2}, {_F2}, {_F2}, float64[:, :, ::1], int64, float64[::1], float64[::1], float64)")


@njit(_SIG, cache=True, nogil=True)
def integrate(k: int, k_end: int, dt: float, next_event: float, pos, vel, ref, kp_dt, kd_dt, amax_dt, namax_dt,
              bias_on: bool, bias_dt, nstd_dt, vmax, nvmax, noise, noise_at: int, charge, drain_dt,
              ground_z: float) -> int:  # pragma: no cover - compiled
    """Substeps k → at most k_end; returns the new k.

    Stops before a later substep whose grid time k·dt has reached `next_event` (Python handles the timers),
    and after a substep that left some drone below the ground (Python handles the contact). `noise`
    holds pre-drawn standard normals, consumed from row `noise_at` on, one (n,3) row per substep; an
    empty noise array means no process noise.
    """
    n = pos.shape[0]
    use_noise = noise.shape[0] > 0
    row = noise_at
    k0 = k
    while k < k_end:
        if k > k0 and k * dt >= next_event:
            break
        if use_noise and row >= noise.shape[0]:
            break
        below = False
        for i in range(n):
            for c in range(3):
                a = (ref[i, c] - pos[i, c]) * kp_dt[i, c]
                a = a - kd_dt[i, c] * vel[i, c]
                a = min(a, amax_dt[i, c])
                a = max(a, namax_dt[i, c])
                if bias_on:
                    a = a + bias_dt[i, c]
                if use_noise:
                    a = a + noise[row, i, c] * nstd_dt[i, c]
                v = vel[i, c] + a
                v = min(v, vmax[i, c])
                v = max(v, nvmax[i, c])
                vel[i, c] = v
                pos[i, c] = pos[i, c] + v * dt
            charge[i] = charge[i] - drain_dt[i]
            if pos[i, 2] < ground_z:
                below = True
        k += 1
        if use_noise:
            row += 1
        if below:
            break
    return k


_HSIG = (f"int64(int64, int64, float64, float64, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, "
         f"boolean, {_F2}, {_F2}, {_F2}, {_F2}, float64[:, :, ::1], int64, float64[::1], float64[::1], float64, "
         f"int64[::1], float64[::1], float64[::1], {_F2}, {_F2}, boolean[::1], float64[:, :, ::1])")


@njit(_HSIG, cache=True, nogil=True)
def integrate_hl(k: int, k_end: int, dt: float, next_event: float, pos, vel, ref, kp_dt, kd_dt, amax_dt, namax_dt,
                 bias_on: bool, bias_dt, nstd_dt, vmax, nvmax, noise, noise_at: int, charge, drain_dt, ground_z: float,
                 hl_idx, t0, T, p0, dp, carry, coef) -> int:  # pragma: no cover - compiled
    """`integrate` while HL plans fly drones `hl_idx`: each substep first moves their reference along the plan
    (HLPlanner._update_hl_ref's arithmetic: the quintic from rest, or Σ c_k s^k from a moving reference), then
    integrates it. The same stops as `integrate`: a timer deadline, a ground contact, the noise rows used up."""
    k0 = k
    while k < k_end:
        if k > k0 and k * dt >= next_event:
            break
        tk = k * dt
        for j in range(hl_idx.shape[0]):
            i = hl_idx[j]
            s = min(max((tk - t0[i]) / T[i], 0.0), 1.0)
            if carry[i]:
                for c in range(3):
                    ref[i, c] = p0[i, c] + s * (coef[i, 0, c] + s * (coef[i, 1, c] + s * (coef[i, 2, c] + s * (
                        coef[i, 3, c] + s * coef[i, 4, c]))))
            else:
                q = s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
                for c in range(3):
                    ref[i, c] = p0[i, c] + dp[i, c] * q
        k1 = integrate(k, k + 1, dt, next_event, pos, vel, ref, kp_dt, kd_dt, amax_dt, namax_dt, bias_on, bias_dt,
                       nstd_dt, vmax, nvmax, noise, noise_at + (k - k0), charge, drain_dt, ground_z)
        if k1 == k:  # the pre-drawn noise rows are used up: Python draws more
            break
        k = k1
        below = False
        for i in range(pos.shape[0]):
            below = below or pos[i, 2] < ground_z
        if below:
            break
    return k


_TSIG = ("void(int64[::1], boolean[::1], float64[::1], boolean[::1], boolean[::1], boolean[::1], "
         "boolean[::1], float64[::1], boolean[::1], float64, boolean, float64[::1], float64[::1], float64, float64, "
         "float64, float64[::1], int64[::1])")


@njit(_TSIG, cache=True, nogil=True)
def telemetry(mode, on, fly_until, crashed, hl_running, hl_hidden, doomed, lock_t, armed, t, arming_required,
              charge, offset, v_empty, v_full, sag, vbat_out, sup_out) -> None:  # pragma: no cover - compiled
    """Battery voltage and supervisor.info bits of every drone (supervisor.c `updateLogData`).

    Flying (bit 4) is the supervisor's state Flying: thrust over idle within the last 2 s, so it stays set
    for 2 s after the motors stop on the ground (`fly_until`); a cut (free fall, locked) clears it at once."""
    for i in range(mode.shape[0]):
        q = min(max(charge[i], 0.0), 1.0)
        vbat_out[i] = v_empty + (v_full - v_empty) * q - sag * (1.0 if on[i] else 0.0) - offset[i]
        m = mode[i]
        bits = 0 if arming_required else (1 << 2)  # auto-armed platform
        if m == 5 or (doomed[i] and t >= lock_t[i]):  # LOCKED, or locked one supervisor tick into a free fall
            bits |= 1 << 6
        elif not doomed[i]:
            bits |= ((1 << 1) | (1 << 3)) if armed[i] else (1 << 0)  # armed + can fly, else can be armed
        if m != 5 and not doomed[i] and (on[i] or t < fly_until[i]):
            bits |= 1 << 4
        if crashed[i]:
            bits |= 1 << 7
        if m == 1 or hl_hidden[i]:  # HL flying, or a plan the streaming priority holds back
            bits |= 1 << 8
        if not hl_running[i]:
            bits |= 1 << 9
        sup_out[i] = bits



_GSIG = (f"void(int64[::1], float64[::1], float64[::1], {_F2}, {_F2}, float64[::1], float64[::1], "
         f"float64[:, :, ::1], {_F2}, {_F2}, boolean[::1], boolean[::1])")


@njit(_GSIG, cache=True, nogil=True)
def plan_gotos(idx, t, T, goal, ref, t0, hl_T, coef, p0, dp, carry, running) -> None:  # pragma: no cover - compiled
    """go_tos received at times `t` by drones `idx` that HL flies (HLPlanner.hl_gotos_at, HLPlanner._plan): each
    new plan starts at the reference with the running plan's velocity and acceleration there, as the firmware's
    plan_go_to does. Those are the plan's first and second derivatives at s = (t - t0) / T, over T and T²: from
    rest, dp·30s²(1-s)² and dp·60s(1-s)(1-2s); from a moving start, Σ k·c_k s^(k-1) and Σ k(k-1)·c_k s^(k-2).
    The new quintic Σ c_k s^k reaches the goal at rest: c1 = v0·T, c2 = a0·T²/2, c3..c5 from dp (the numpy code
    this replaced did the same operations in the same order: scripts/behaviour_check.py is bit-identical)."""
    v0 = np.empty(3)
    a0 = np.empty(3)
    for k in range(idx.shape[0]):
        i = idx[k]
        Ti = hl_T[i]
        s = min(1.0, max(0.0, (t[k] - t0[i]) / hl_T[i]))
        on = running[i]  # the drone flies HL (the fast path's condition): its rates count while the plan runs
        for c in range(3):
            if carry[i]:
                d1 = coef[i, 0, c] + s * (2.0 * coef[i, 1, c] + s * (3.0 * coef[i, 2, c] + s * (
                    4.0 * coef[i, 3, c] + s * 5.0 * coef[i, 4, c])))
                d2 = 2.0 * coef[i, 1, c] + s * (6.0 * coef[i, 2, c] + s * (12.0 * coef[i, 3, c] + s * 20.0 * coef[
                    i, 4, c]))
            else:
                d1 = dp[i, c] * (30.0 * s * s * ((1.0 - s) * (1.0 - s)))
                d2 = dp[i, c] * (60.0 * s * (1.0 - s) * (1.0 - 2.0 * s))
            v0[c] = d1 / Ti if on else 0.0
            a0[c] = d2 / (Ti * Ti) if on else 0.0
        Tk = T[k]
        moving = False
        for c in range(3):
            p0[i, c] = ref[i, c]
            dp[i, c] = goal[k, c] - ref[i, c]
            moving = moving or v0[c] != 0.0 or a0[c] != 0.0
        t0[i] = t[k]
        hl_T[i] = Tk
        carry[i] = moving
        if moving:
            for c in range(3):
                c1 = v0[c] * Tk
                c2 = 0.5 * a0[c] * Tk * Tk
                coef[i, 0, c] = c1
                coef[i, 1, c] = c2
                coef[i, 2, c] = 10.0 * dp[i, c] - 6.0 * c1 - 3.0 * c2
                coef[i, 3, c] = -15.0 * dp[i, c] + 8.0 * c1 + 3.0 * c2
                coef[i, 4, c] = 6.0 * dp[i, c] - 3.0 * c1 - c2
        running[i] = True
