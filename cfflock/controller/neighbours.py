"""Neighbourhoods H_i = {j != i : ||p_j - p_i|| < r_H} on observed positions (spc-notes §2.3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cfflock.near import pairs_within

from .cost import _norm

__all__ = ["neighbourhood", "dense_mask", "candidate_pairs", "sparse_edges"]


def neighbourhood(views_i: ArrayLike, i: int, r: float) -> NDArray[np.intp]:
    """Indices j != i with distance strictly < r from views_i[i]; r = inf -> every other (finite) drone."""
    v = np.asarray(views_i, dtype=float).reshape(-1, 3)
    d = _norm(v - v[i])
    mask = d < r  # NaN estimates never qualify
    mask[i] = False
    return np.flatnonzero(mask)


def dense_mask(diff: NDArray[np.float64], own: NDArray[np.intp], r: float) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour mask for observer rows: diff (c,n,3) = views - own position, own (c,) = own column.

    Returns (mask (c,n) bool, distances (c,n)).
    """
    d = _norm(diff)
    mask = d < r
    mask[np.arange(len(own)), own] = False
    return mask, d


def candidate_pairs(P: NDArray[np.float64], r: float) -> NDArray[np.intp]:
    """Candidate pairs (E,2), a < b, in no promised order, within r slightly inflated (`cfflock.near`).

    The grid counts <= r with its own rounding, so it only pre-selects; membership is then decided with
    the same strict `< r` distance formula as `neighbourhood` (`sparse_edges`, `kernel.edges_tick`).
    """
    return pairs_within(P, r)


def sparse_edges(
    P: NDArray[np.float64], r: float, pairs: NDArray[np.intp] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Directed neighbour edges (src, dst), sorted by src, for shared views P (n,3) and finite r.

    pairs: the `candidate_pairs(P, r)` result if already computed.
    """
    if pairs is None:
        pairs = candidate_pairs(P, r)
    if len(pairs) == 0:
        e = np.zeros(0, dtype=np.intp)
        return e, e
    a, b = pairs[:, 0], pairs[:, 1]
    keep = _norm(P[b] - P[a]) < r
    a, b = a[keep], b[keep]
    src = np.concatenate([a, b])
    dst = np.concatenate([b, a])
    order = np.lexsort((dst, src))  # by src, then dst: same neighbour order as `neighbourhood`
    return src[order].astype(np.intp), dst[order].astype(np.intp)
