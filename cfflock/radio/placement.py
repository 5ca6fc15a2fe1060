"""Is each drone where the mission put it? Preflight's placement check (cfflock.radio.preflight).

A converged TDoA3 estimate only says that packets arrive, not that the drone is the one the mission put there:
a swapped address or placement, or a wrong anchor position, passes every other check. So the median of a
drone's newest estimates, once the estimator has settled, must lie within `safety.placement_m` of its
`initial_position`, horizontally (on the floor the height says little, and LPS is noisiest in z); two drones
each estimated at the other's place are named together.
"""

from __future__ import annotations

import numpy as np

#: (ok: True / False / None = not judged, the table's value, the no-go reason)
Verdict = tuple[bool | None, str, str]


def _xyz(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in p) + ")"


def median_estimate(samples: list[np.ndarray]) -> np.ndarray | None:
    good = [p for p in samples if np.all(np.isfinite(p))]
    return np.median(np.array(good), axis=0) if good else None


def placement(est: np.ndarray | None, initial: np.ndarray, tol: float | None) -> Verdict:
    """A drone's median estimate against its initial position, horizontally."""
    if est is None:
        return False, "no estimate", "no finite position estimate during preflight"
    off = float(np.linalg.norm(est[:2] - initial[:2]))
    if tol is None:
        return None, f"{off:.2f} m", ""
    if off > tol:
        return False, f"{off:.2f} m off", (f"estimated at {_xyz(est[:2])}, {off:.2f} m from its initial position "
                                           f"{_xyz(initial[:2])} (more than {tol:g} m: a swapped address or "
                                           "placement, or a wrong anchor?)")
    return True, f"{off:.2f} m", ""


def swaps(ids: list[str], est: list[np.ndarray | None], initial: list[np.ndarray], misplaced: list[int],
          tol: float) -> dict[int, Verdict]:
    """Among the misplaced drones, pairs each estimated at the other's initial position: their new verdicts."""
    out: dict[int, Verdict] = {}
    for i in misplaced:
        for j in misplaced:
            ei, ej = est[i], est[j]
            if i >= j or i in out or j in out or ei is None or ej is None:
                continue
            if np.linalg.norm(ei[:2] - initial[j][:2]) <= tol and np.linalg.norm(ej[:2] - initial[i][:2]) <= tol:
                a, b = ids[i], ids[j]
                why = (f"{a} and {b} look swapped: {a} is estimated at {b}'s initial position and {b} at {a}'s "
                       "(swap their addresses in the mission, or the drones on the floor)")
                out[i] = (False, f"swapped with {b}", why)
                out[j] = (False, f"swapped with {a}", f"swapped with {a} (see {a})")
    return out
