"""Compiled SPC/PFC tick (numba): the hot path of `spc.controller_batch` for well-posed inputs.

Two front ends share one per-drone planner (`_plan`):

* `dense_tick(V, ...)`: small flocks, views `(n,n,3)` per observer or `(1,n,3)` shared; the neighbourhood
  of observer i is every j != i of its view with distance strictly < r_neigh (r_neigh = inf: everyone).
* `edges_tick(P, pairs, ...)`: large shared flocks; `pairs` are the grid's candidate pairs (a < b, radius
  slightly inflated), kept with the same strict `< r_neigh` distance test as `neighbours.sparse_edges` and
  visited per drone in index order.

`_plan` evaluates the formulas of the numpy general path (`spc._dense_rows` / `spc._edges_rows`) in the same
order: neighbour sums, gradient (cohesion, separation, target on the local centroid, obstacles in xy),
then PFC or the SPC descent candidates x_c = p - (c eps) u, their costs, argmin (lowest c on ties) and the
deadband. Sums run sequentially over the neighbours in index order, so results agree with the numpy paths
to rounding (~1e-16 relative), not necessarily bitwise.

The kernels cover only the common case and return False (out is then partly written, discard it) when the
numpy path must decide: a non-finite position, a coincident pair (distance < hat0) in any observer's view,
a drone less than hat0 from an obstacle axis, or (SPC) an undefined descent direction (||g|| < g_min or
non-finite).

Both are compiled eagerly for one signature each when this module is imported, with `cache=True` (later
processes load the machine code from `__pycache__`), so no control tick ever waits for the JIT. Array
arguments are typed read-only with layout "A": writable, read-only, sliced and broadcast arrays all match.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

__all__ = ["dense_tick", "edges_tick"]

_f8, _i8, _b1 = types.float64, types.int64, types.boolean
_COMMON = (
    types.Array(_f8, 1, "A", readonly=True),  # target (3,) (ignored without has_target)
    _b1,  # has_target
    types.Array(_f8, 2, "A", readonly=True),  # obstacles (k, 3) [x, y, radius]
    _b1,  # pfc (else spc)
    types.Array(_f8, 2, "C"),  # out (n, 3)
    _f8, _f8, _f8, _f8,  # w_coh, w_sep, w_tar, w_obs
    _b1,  # normalize_obstacles
    _f8, _f8, _f8,  # r_drone, r_neigh, eps
    _i8,  # n_star
    _f8,  # hat0
    _b1, _b1, _b1, _b1,  # include_current, deadband, dyn_n_from == "own", dynamic_n
    _f8, _f8,  # pfc_gain, pfc_max_step
    _f8,  # g_min
)
DENSE_SIGNATURE = _b1(types.Array(_f8, 3, "A", readonly=True), *_COMMON)  # V (r, n, 3), r = n or 1
EDGES_SIGNATURE = _b1(types.Array(_f8, 2, "A", readonly=True), types.Array(_i8, 2, "A", readonly=True), *_COMMON)


@njit(cache=True, nogil=True, error_model="numpy")
def _plan(i, px, py, pz, qx, qy, qz, m, buf, sx, sy, sz, vx, vy, vz, target, has_target, obs, pfc, out, w_coh, w_sep,
          w_tar, w_obs, normalize_obstacles, r_drone, eps, n_star, hat0, include_current, deadband, dyn_own,
          dynamic_n, pfc_gain, pfc_max_step, g_min):  # pragma: no cover - compiled
    """Set-point of drone i at p with m neighbours q[:m], sums s = sum q, v = sum separation vectors.

    buf: (6, >= 3 N* + 1) scratch for the candidates.
    """
    h = hat0
    k = obs.shape[0]
    obs_on = k > 0 and w_obs != 0.0
    w_o = w_obs / k if (normalize_obstacles and k > 0) else w_obs
    tx = target[0]
    ty = target[1]
    tz = target[2]
    # --- gradient
    mf = float(m)
    ms = max(mf, 1.0)
    m1 = mf + 1.0
    gx = gy = gz = 0.0
    if m > 0:
        cw = 2.0 * w_coh
        sw = (2.0 * w_sep) / ms
        gx = cw * (px - sx / ms) + sw * vx
        gy = cw * (py - sy / ms) + sw * vy
        gz = cw * (pz - sz / ms) + sw * vz
    cx = (px + sx) / m1  # local observed centroid
    cy = (py + sy) / m1
    cz = (pz + sz) / m1
    if has_target:
        tw = (2.0 * w_tar) / m1
        gx += tw * (cx - tx)
        gy += tw * (cy - ty)
        gz += tw * (cz - tz)
    if obs_on:
        ogx = ogy = 0.0
        for o in range(k):
            ux = obs[o, 0] - px
            uy = obs[o, 1] - py
            D = math.sqrt(ux * ux + uy * uy)
            if D < h:  # on an obstacle axis: the numpy path picks the direction
                return False
            t = D - obs[o, 2] - r_drone
            f = 1.0 / (max(t * t * t, h) * max(D, h))
            ogx += ux * f
            ogy += uy * f
        gx += ogx * (2.0 * w_o)
        gy += ogy * (2.0 * w_o)
    if pfc:
        stx = pfc_gain * gx
        sty = pfc_gain * gy
        stz = pfc_gain * gz
        L = math.sqrt(stx * stx + sty * sty + stz * stz)
        if math.isfinite(L):
            sc = pfc_max_step / L if L > pfc_max_step else 1.0
            out[i, 0] = px - stx * sc
            out[i, 1] = py - sty * sc
            out[i, 2] = pz - stz * sc
        else:  # hold
            out[i, 0] = px
            out[i, 1] = py
            out[i, 2] = pz
        return True
    # --- SPC: descent direction, horizon, candidates x_c = p - (c eps) u, c = 0..N
    gn = math.sqrt(gx * gx + gy * gy + gz * gz)
    if not (gn >= g_min and gn < math.inf):  # hold rule: the numpy path applies it
        return False
    ux = gx / gn
    uy = gy / gn
    uz = gz / gn
    N = n_star
    if has_target and dynamic_n:
        if dyn_own:
            ex = px - tx
            ey = py - ty
            ez = pz - tz
        else:
            ex = cx - tx
            ey = cy - ty
            ez = cz - tz
        dist = math.sqrt(ex * ex + ey * ey + ez * ez)
        ns = float(n_star)
        N = int(math.ceil(max(ns, min(3.0 * ns, 1.5 * ns * (dist + 0.5)))))
        if not n_star <= N <= 3 * n_star:  # unreachable (dist is finite here); guards the scratch size
            return False
    # candidate loops innermost (independent per candidate, so they vectorise); each candidate's sums
    # still run over the neighbours / obstacles in index order
    two_r = 2.0 * r_drone
    nc = N + 1
    xs, ys, zs, coh, sep, oc = buf[0], buf[1], buf[2], buf[3], buf[4], buf[5]
    for c in range(nc):
        st = c * eps
        xs[c] = px - st * ux
        ys[c] = py - st * uy
        zs[c] = pz - st * uz
        coh[c] = 0.0
        sep[c] = 0.0
        oc[c] = 0.0
    for j in range(m):
        ax = qx[j]
        ay = qy[j]
        az = qz[j]
        for c in range(nc):
            dx = xs[c] - ax
            dy = ys[c] - ay
            dz = zs[c] - az
            d2 = dx * dx + dy * dy + dz * dz
            coh[c] += d2
            s = max(math.sqrt(d2) - two_r, h)
            sep[c] += 1.0 / (s * s)
    if obs_on:
        for o in range(k):
            ox = obs[o, 0]
            oy = obs[o, 1]
            orr = obs[o, 2]
            for c in range(nc):
                dx = xs[c] - ox
                dy = ys[c] - oy
                t = max(math.sqrt(dx * dx + dy * dy) - orr - r_drone, h)
                oc[c] += 1.0 / (t * t)
    wc = w_coh / ms
    ws = w_sep / ms
    best = 0
    best_c = math.inf
    for c in range(0 if include_current else 1, nc):
        C = wc * coh[c]
        C += ws * sep[c]
        if has_target:
            ex = tx - (xs[c] + sx) / m1
            ey = ty - (ys[c] + sy) / m1
            ez = tz - (zs[c] + sz) / m1
            C += w_tar * (ex * ex + ey * ey + ez * ez)
        if obs_on:
            C += oc[c] * w_o
        if C < best_c:  # strict: lowest c on ties; NaN never wins; all inf -> 0 (as numpy's argmin)
            best = c
            best_c = C
    if include_current and deadband and best == 1:
        best = 0
    out[i, 0] = xs[best]
    out[i, 1] = ys[best]
    out[i, 2] = zs[best]
    return True


@njit(DENSE_SIGNATURE, cache=True, nogil=True, error_model="numpy")
def dense_tick(V, target, has_target, obs, pfc, out, w_coh, w_sep, w_tar, w_obs, normalize_obstacles, r_drone,
               r_neigh, eps, n_star, hat0, include_current, deadband, dyn_own, dynamic_n, pfc_gain, pfc_max_step,
               g_min):  # pragma: no cover - compiled
    """Set-points of every observer into out (n,3); V (n,n,3) per observer or (1,n,3) shared; False -> numpy."""
    n = V.shape[1]
    h = hat0
    two_r = 2.0 * r_drone
    qx = np.empty(n)  # this observer's neighbour positions, packed
    qy = np.empty(n)
    qz = np.empty(n)
    buf = np.empty((6, 3 * n_star + 1))  # per-candidate scratch (N <= 3 N*)
    for i in range(n):
        r = i if V.shape[0] == n else 0
        px = V[r, i, 0]
        py = V[r, i, 1]
        pz = V[r, i, 2]
        tot = 0.0
        m = 0
        sx = sy = sz = 0.0
        vx = vy = vz = 0.0
        for j in range(n):
            ax = V[r, j, 0]
            ay = V[r, j, 1]
            az = V[r, j, 2]
            dx = ax - px
            dy = ay - py
            dz = az - pz
            d2 = dx * dx + dy * dy + dz * dz
            tot += d2
            if j == i:
                continue
            d = math.sqrt(d2)
            if d < h:  # coincident pair: needs the deterministic direction of the numpy path
                return False
            if d < r_neigh:
                qx[m] = ax
                qy[m] = ay
                qz[m] = az
                m += 1
                sx += ax
                sy += ay
                sz += az
                s = d - two_r
                f = 1.0 / (max(s * s * s, h) * max(d, h))
                vx += dx * f
                vy += dy * f
                vz += dz * f
        if not math.isfinite(tot):  # some view non-finite: the numpy path masks it out
            return False
        if not _plan(i, px, py, pz, qx, qy, qz, m, buf, sx, sy, sz, vx, vy, vz, target, has_target, obs, pfc, out,
                     w_coh, w_sep, w_tar, w_obs, normalize_obstacles, r_drone, eps, n_star, hat0, include_current,
                     deadband, dyn_own, dynamic_n, pfc_gain, pfc_max_step, g_min):
            return False
    return True


@njit(EDGES_SIGNATURE, cache=True, nogil=True, error_model="numpy")
def edges_tick(P, pairs, target, has_target, obs, pfc, out, w_coh, w_sep, w_tar, w_obs, normalize_obstacles,
               r_drone, r_neigh, eps, n_star, hat0, include_current, deadband, dyn_own, dynamic_n, pfc_gain,
               pfc_max_step, g_min):  # pragma: no cover - compiled
    """Set-points of every drone into out (n,3); shared P (n,3), candidate pairs (E,2) a < b; False -> numpy."""
    n = P.shape[0]
    h = hat0
    two_r = 2.0 * r_drone
    for i in range(n):
        if not (math.isfinite(P[i, 0]) and math.isfinite(P[i, 1]) and math.isfinite(P[i, 2])):
            return False
    # neighbour lists (CSR): strict distance test, then each drone's list in index order
    E = pairs.shape[0]
    keep = np.zeros(E, dtype=np.bool_)
    start = np.zeros(n + 1, dtype=np.int64)
    for e in range(E):
        a = pairs[e, 0]
        b = pairs[e, 1]
        dx = P[b, 0] - P[a, 0]
        dy = P[b, 1] - P[a, 1]
        dz = P[b, 2] - P[a, 2]
        if math.sqrt(dx * dx + dy * dy + dz * dz) < r_neigh:
            keep[e] = True
            start[a + 1] += 1
            start[b + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    # each drone's neighbours in index order without comparisons: bucket the directed edges by
    # destination, then stably by source (a two-pass counting sort; degrees are symmetric)
    by_dst = np.empty(start[n], dtype=np.int64)  # the source of each edge, grouped by destination
    fill = start[:n].copy()
    for e in range(E):
        if keep[e]:
            a = pairs[e, 0]
            b = pairs[e, 1]
            by_dst[fill[b]] = a
            fill[b] += 1
            by_dst[fill[a]] = b
            fill[a] += 1
    nbr = np.empty(start[n], dtype=np.int64)
    fill[:] = start[:n]
    m_max = 0
    for j in range(n):
        m_max = max(m_max, start[j + 1] - start[j])
        for u in range(start[j], start[j + 1]):
            src = by_dst[u]
            nbr[fill[src]] = j
            fill[src] += 1
    qx = np.empty(m_max)
    qy = np.empty(m_max)
    qz = np.empty(m_max)
    buf = np.empty((6, 3 * n_star + 1))  # per-candidate scratch (N <= 3 N*)
    for i in range(n):
        px = P[i, 0]
        py = P[i, 1]
        pz = P[i, 2]
        lo = start[i]
        m = start[i + 1] - lo
        sx = sy = sz = 0.0
        vx = vy = vz = 0.0
        for u in range(m):
            j = nbr[lo + u]
            ax = P[j, 0]
            ay = P[j, 1]
            az = P[j, 2]
            dx = ax - px
            dy = ay - py
            dz = az - pz
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d < h:  # coincident pair: needs the deterministic direction of the numpy path
                return False
            qx[u] = ax
            qy[u] = ay
            qz[u] = az
            sx += ax
            sy += ay
            sz += az
            s = d - two_r
            f = 1.0 / (max(s * s * s, h) * max(d, h))
            vx += dx * f
            vy += dy * f
            vz += dz * f
        if not _plan(i, px, py, pz, qx, qy, qz, m, buf, sx, sy, sz, vx, vy, vz, target, has_target, obs, pfc, out,
                     w_coh, w_sep, w_tar, w_obs, normalize_obstacles, r_drone, eps, n_star, hat0, include_current,
                     deadband, dyn_own, dynamic_n, pfc_gain, pfc_max_step, g_min):
            return False
    return True
