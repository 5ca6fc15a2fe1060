"""Time one SPC tick for the whole flock: `spc_batch` vs a plain per-drone Python translation.

`spc_batch` runs the compiled numba kernels (`cfflock.controller.kernel`) for these inputs; they are
compiled (or loaded from numba's cache) when `cfflock.controller` is imported, and `main` warms them up
before timing.

Run: python benchmarks/controller.py   (script, not a test; about 10 s on one core)
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

_t0 = time.perf_counter()
from cfflock.controller import pfc_batch, preset, spc_batch  # noqa: E402

IMPORT_S = time.perf_counter() - _t0  # includes compiling or loading the numba kernels

OBSTACLES = [(2.0, 1.5, 0.15), (3.5, 3.5, 0.15), (0.0, 3.0, 0.15)]
TARGET = (0.0, 5.0, 2.0)
SIZES = (9, 30, 100, 1000)
EDGES_WARMUP = 200  # > DENSE_MAX: the sparse edge kernel
VIEW_SIZES = (9, 30)


def flock(n: int, rng: np.random.Generator) -> np.ndarray:
    """Jittered 3-D lattice (0.5 m spacing, +-0.1 m), like the paper's start grids but for any n."""
    side = math.ceil(n ** (1 / 3))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n] * 0.5
    return g + rng.uniform(-0.1, 0.1, size=g.shape) + np.array([-0.5, -0.5, 2.0])


# ----------------------------------------------------------------------------- pure-Python baseline
def _cost(x, nb, tgt, obs, p):
    """Cost of candidate x (tuple) with neighbours nb (list of tuples), plain math."""
    m = len(nb)
    coh = sep = 0.0
    sx, sy, sz = x
    for q in nb:
        dx, dy, dz = x[0] - q[0], x[1] - q[1], x[2] - q[2]
        d2 = dx * dx + dy * dy + dz * dz
        coh += d2
        s = max(math.sqrt(d2) - 2.0 * p.r_drone, p.hat0)
        sep += 1.0 / (s * s)
        sx += q[0]
        sy += q[1]
        sz += q[2]
    c = 0.0
    if m:
        c += p.w_coh * coh / m + p.w_sep * sep / m
    k = m + 1
    ex, ey, ez = tgt[0] - sx / k, tgt[1] - sy / k, tgt[2] - sz / k
    c += p.w_tar * (ex * ex + ey * ey + ez * ez)
    for ox, oy, r in obs:
        t = max(math.hypot(x[0] - ox, x[1] - oy) - r - p.r_drone, p.hat0)
        c += p.w_obs / (t * t)
    return c


def baseline_tick(pos, tgt, obs, p):
    """Per-drone loops over drones, neighbours and candidates (spc-notes §2.4), no numpy."""
    return [baseline_drone(i, pos, tgt, obs, p) for i in range(len(pos))]


def baseline_views_tick(views, tgt, obs, p):
    """Per-observer views (n,n,3) as nested lists: drone i plans on views[i] (its own row)."""
    return [baseline_drone(i, views[i], tgt, obs, p) for i in range(len(views))]


def baseline_drone(i, pos, tgt, obs, p):
    """SPC set-point of drone i seeing the flock at pos (list of 3-tuples), plain math."""
    h = p.hat0
    pi = pos[i]
    nb = [q for j, q in enumerate(pos) if j != i and math.dist(q, pi) < p.r_neigh]
    m = len(nb)
    gx = gy = gz = 0.0
    sx = sy = sz = 0.0
    for q in nb:
        dx, dy, dz = q[0] - pi[0], q[1] - pi[1], q[2] - pi[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        s = d - 2.0 * p.r_drone
        f = 2.0 * p.w_sep / m / (max(s * s * s, h) * max(d, h))
        gx, gy, gz = gx + f * dx, gy + f * dy, gz + f * dz
        sx, sy, sz = sx + q[0], sy + q[1], sz + q[2]
    if m:
        gx += 2.0 * p.w_coh * (pi[0] - sx / m)
        gy += 2.0 * p.w_coh * (pi[1] - sy / m)
        gz += 2.0 * p.w_coh * (pi[2] - sz / m)
    k = m + 1
    cx, cy, cz = (pi[0] + sx) / k, (pi[1] + sy) / k, (pi[2] + sz) / k
    gx += 2.0 * p.w_tar / k * (cx - tgt[0])
    gy += 2.0 * p.w_tar / k * (cy - tgt[1])
    gz += 2.0 * p.w_tar / k * (cz - tgt[2])
    for ox, oy, r in obs:
        vx, vy = ox - pi[0], oy - pi[1]
        D = math.hypot(vx, vy)
        t = D - r - p.r_drone
        f = 2.0 * p.w_obs / (max(t * t * t, h) * max(D, h))
        gx, gy = gx + f * vx, gy + f * vy
    gn = math.sqrt(gx * gx + gy * gy + gz * gz)
    if not gn >= 1e-9:
        return pi
    ux, uy, uz = gx / gn, gy / gn, gz / gn
    d = math.dist((cx, cy, cz), tgt)
    N = math.ceil(max(p.n_star, min(3 * p.n_star, 1.5 * p.n_star * (d + 0.5))))
    best, best_c, best_x = 0, math.inf, pi
    for n in range(N + 1):
        x = (pi[0] - n * p.eps * ux, pi[1] - n * p.eps * uy, pi[2] - n * p.eps * uz)
        c = _cost(x, nb, tgt, obs, p)
        if c < best_c:
            best, best_c, best_x = n, c, x
    if best == 1:
        best_x = pi
    return best_x


def timeit(f, reps: int) -> float:
    f()
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    rng = np.random.default_rng(1)
    p = preset("A")  # r_neigh 0.9
    obs = np.array(OBSTACLES)
    tgt = np.array(TARGET)
    # warm-up: every kernel (dense shared / per observer, sparse edges; SPC and PFC) runs once untimed
    t0 = time.perf_counter()
    for n in (9, EDGES_WARMUP):
        P = flock(n, rng)
        for views in (P, P[None] + np.zeros((n, 1, 1))) if n == 9 else (P,):
            spc_batch(views, tgt, obs, p)
            pfc_batch(views, tgt, obs, p)
    warm = time.perf_counter() - t0
    print(f"import cfflock.controller {IMPORT_S:.2f} s (numba kernels compiled or loaded from cache), "
          f"first calls {warm * 1e3:.1f} ms")
    rng = np.random.default_rng(1)
    rows = []
    for n in SIZES:
        P = flock(n, rng)
        Pl = [tuple(map(float, r)) for r in P]
        ref = np.array(baseline_tick(Pl, TARGET, OBSTACLES, p))
        got = spc_batch(P, tgt, obs, p)
        assert np.allclose(got, ref, rtol=1e-9, atol=1e-12), "baseline and batched disagree"
        tb = timeit(lambda P=P: spc_batch(P, tgt, obs, p), reps=max(50, 3000 // n))  # best of >= 50 at every size
        tp = timeit(lambda Pl=Pl: baseline_tick(Pl, TARGET, OBSTACLES, p), reps=1 if n >= 1000 else 5)
        rows.append((n, tb, tp))
    print(f"SPC tick, preset A (r_neigh 0.9, eps 0.06, N* 5), 3 obstacles, target {TARGET}, (n,3) views")
    print(f"{'drones':>7} {'batched ms':>11} {'baseline ms':>12} {'speed-up':>9}")
    for n, tb, tp in rows:
        print(f"{n:>7} {tb * 1e3:>11.4f} {tp * 1e3:>12.2f} {tp / tb:>8.1f}x")
    t100 = next(tb for n, tb, _ in rows if n == 100)
    t1000 = next(tb for n, tb, _ in rows if n == 1000)
    print(f"growth 100 -> 1000 drones: batched {t1000 / t100:.1f}x")

    # the simulator's case: per-observer views (n,n,3), sigma 0.1 m (PaperObserver -> PaperNoise.views)
    print("\nsame, per-observer (n,n,3) views (paper noise, sigma 0.1 m), as `cfflock sim` runs it")
    print(f"{'drones':>7} {'batched ms':>11} {'baseline ms':>12} {'speed-up':>9}")
    for n in VIEW_SIZES:
        P = flock(n, rng)
        V = P[None] + np.clip(0.1 * rng.standard_normal((n, n, 3)), -0.5, 0.5)
        Vl = [[tuple(map(float, r)) for r in row] for row in V]
        ref = np.array(baseline_views_tick(Vl, TARGET, OBSTACLES, p))
        got = spc_batch(V, tgt, obs, p)
        assert np.allclose(got, ref, rtol=1e-9, atol=1e-12), "baseline and batched disagree"
        tb = timeit(lambda V=V: spc_batch(V, tgt, obs, p), reps=max(50, 3000 // n))
        tp = timeit(lambda Vl=Vl: baseline_views_tick(Vl, TARGET, OBSTACLES, p), reps=5)
        print(f"{n:>7} {tb * 1e3:>11.4f} {tp * 1e3:>12.2f} {tp / tb:>8.1f}x")


if __name__ == "__main__":
    main()
