"""Candidate pairs within r: cfflock.near's compiled grid against scipy's cKDTree (what it replaced), same inputs.

Run: python benchmarks/near.py [--reps 300]

Flocks of 100-1000 drones spread as missions/swarm.yaml spreads them (a layer a third as deep as it is wide), at
the radii the loop asks for: SPC's r_neigh (2 m), the landing column (0.5 m), keep-apart (0.28 m). Each row checks
that both give the same pair set, then prints the median time per query of each (alternating, in the same
minutes) and the ratio. The tree is built as the old code built it (balanced_tree=False, compact_nodes=False).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.spatial import cKDTree

from cfflock.near import MARGIN, pairs_within

CASES = [(100, 10.0, 2.0), (300, 15.0, 2.0), (1000, 30.0, 2.0), (1000, 30.0, 0.5), (1000, 30.0, 0.28),
         (1000, 3.0, 0.28)]


def _tree(p: np.ndarray, r: float) -> np.ndarray:
    return cKDTree(p, balanced_tree=False, compact_nodes=False).query_pairs(r * (1 + MARGIN), output_type="ndarray")


def _median_us(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=300)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'drones':>6} {'side m':>6} {'r m':>5} {'pairs':>6} {'grid us':>8} {'cKDTree us':>10} {'x faster':>8}")
    for n, side, r in CASES:
        p = rng.uniform(0.0, side, (n, 3)) * [1.0, 1.0, 0.3]
        got = set(map(tuple, pairs_within(p, r).tolist()))
        want = set(map(tuple, np.sort(_tree(p, r), axis=1).tolist()))
        assert got == want, (n, side, r)
        grid = tree = 0.0
        for _ in range(3):  # alternate: the VM's speed drifts
            grid += _median_us(lambda p=p, r=r: pairs_within(p, r), a.reps // 3)
            tree += _median_us(lambda p=p, r=r: _tree(p, r), a.reps // 3)
        print(f"{n:6d} {side:6.1f} {r:5.2f} {len(got):6d} {grid / 3:8.1f} {tree / 3:10.1f} {tree / grid:8.2f}")


if __name__ == "__main__":
    main()
