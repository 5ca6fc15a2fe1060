"""The mock radio's queued commands and packets, many per heap entry.

The mock used to push one heap entry per command and per log packet: with jitter on (every drone's packet
has its own delay), a 1000-drone fleet at 20 Hz meant ~60 000 entries, pops and closures a second, each
with its own `SimFleet.advance_to`. Here a tick's commands (`Commands`) and a log sample's packets
(`Packets`) share one entry each. Every item keeps the (time, sequence number) it would have had as an
entry of its own, and is applied or delivered in exactly that order among the other entries: an entry is
keyed by a lower bound of its items' times, runs only the items that precede the heap's next entry (and
the next log sample, and the present), then goes back into the heap keyed by its next item.

Items of one substep (the fleet's integration step) that commute are applied in one vectorised call:
streamed set-points of distinct drones and keep-alives (neither changes what the other checks), and a flock's
go_to moves of distinct drones (`GOTO`, never in one call with set-points). Any other command (HL take-off
and land, notify, stop) is applied alone, in its place, after advancing the fleet to its time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from cfflock.radio.base import EstimateBatch

if TYPE_CHECKING:
    from cfflock.sim.fleet import SimFleet

POSITION, KEEPALIVE, OTHER, GOTO = 0, 1, 2, 3  # a GOTO item's xyz is (x, y, z, duration)


def _first_after(t: np.ndarray, seq: np.ndarray, start: int, key: tuple[float, int] | None) -> int:
    """Index of the first item (sorted by (t, seq), from `start`) that comes after heap key `key`."""
    if key is None:
        return len(t)
    lo = start + int(np.searchsorted(t[start:], key[0], "left"))
    hi = start + int(np.searchsorted(t[start:], key[0], "right"))
    return lo + int(np.searchsorted(seq[lo:hi], key[1], "left"))


class Commands:
    """Commands sent to the drones while this entry is open (see the module docstring)."""

    __slots__ = ("t_lb", "t", "seq", "kind", "drone", "xyz", "fn", "open", "pos", "_kend", "_run_end")

    def __init__(self, t_lb: float) -> None:
        self.t_lb = t_lb  # no item arrives earlier: the entry's key while it is open
        self.t: list[float] | np.ndarray = []
        self.seq: list[int] | np.ndarray = []
        self.kind: list[int] | np.ndarray = []
        self.drone: list[int] | np.ndarray = []
        self.xyz: list[np.ndarray | None] = []
        self.fn: list[Callable[[], None] | None] = []
        self.open = True
        self.pos = 0

    def add(self, t: float, seq: int, kind: int, drone: int, xyz: np.ndarray | None, fn: Callable[[], None] | None
            ) -> None:
        self.t.append(t)  # type: ignore[union-attr]
        self.seq.append(seq)  # type: ignore[union-attr]
        self.kind.append(kind)  # type: ignore[union-attr]
        self.drone.append(drone)  # type: ignore[union-attr]
        self.xyz.append(xyz)
        self.fn.append(fn)

    def add_many(self, t: np.ndarray, seq0: int, kind: int, drone: np.ndarray, xyz: np.ndarray | None) -> None:
        """Items seq0, seq0 + 1, ... for the drones `drone` (in that order)."""
        m = len(drone)
        self.t.extend(t.tolist())  # type: ignore[union-attr]
        self.seq.extend(range(seq0, seq0 + m))  # type: ignore[union-attr]
        self.kind.extend([kind] * m)  # type: ignore[union-attr]
        self.drone.extend(drone.tolist())  # type: ignore[union-attr]
        self.xyz.extend(list(xyz) if xyz is not None else [None] * m)
        self.fn.extend([None] * m)

    def close(self, dt: float) -> None:
        """Sort the items by (time, sequence) and find the runs that may be applied together."""
        self.open = False
        t = np.array(self.t, float)
        order = np.argsort(t, kind="stable")  # items were added in sequence order
        self.t, self.seq = t[order], np.array(self.seq, np.int64)[order]
        self.kind, self.drone = np.array(self.kind, np.int64)[order], np.array(self.drone, np.intp)[order]
        self.xyz = [self.xyz[k] for k in order]
        self.fn = [self.fn[k] for k in order]
        self._kend = np.floor(self.t / dt + 1e-9)  # the substep each item falls in (SimFleet.advance_to)
        # a run ends where the substep changes or an OTHER item stands alone
        brk = np.ones(len(t), bool)
        if len(t) > 1:
            brk[1:] = ((self._kend[1:] != self._kend[:-1]) | (self.kind[1:] == OTHER) | (self.kind[:-1] == OTHER)
                       | ((self.kind[1:] == GOTO) != (self.kind[:-1] == GOTO)))
        starts = np.flatnonzero(brk)
        self._run_end = np.empty(len(t), np.int64)
        ends = np.append(starts[1:], len(t))
        for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
            self._run_end[s:e] = e

    def run(self, fleet: SimFleet, limit_t: float, next_key: tuple[float, int] | None) -> tuple[float, int] | None:
        """Apply the items due by `limit_t` that precede heap key `next_key`; the key of the rest, or None."""
        if self.open:
            self.close(fleet.dt)
        t, seq = self.t, self.seq
        assert isinstance(t, np.ndarray) and isinstance(seq, np.ndarray)
        end = min(int(np.searchsorted(t, limit_t, "right")), _first_after(t, seq, self.pos, next_key))
        k = self.pos
        while k < end:
            e = min(int(self._run_end[k]), end)
            if self.kind[k] == OTHER:
                fleet.advance_to(float(t[k]))
                fn = self.fn[k]
                assert fn is not None
                fn()
            else:
                self._apply_run(fleet, k, e)
            k = e
        self.pos = k
        return None if k >= len(t) else (float(t[k]), int(seq[k]))

    def _apply_run(self, fleet: SimFleet, a: int, b: int) -> None:
        kind, drone = self.kind[a:b], self.drone[a:b]
        fleet.advance_to(float(self.t[b - 1]))  # one substep: nothing is integrated between these items
        for which in (POSITION, GOTO, KEEPALIVE):
            sel = np.flatnonzero(kind == which)
            if not len(sel):
                continue
            idx, ts = drone[sel], self.t[a:b][sel]  # type: ignore[index]
            if len(np.unique(idx)) < len(idx):  # a drone twice in one substep: one at a time, in order
                for k, i, tk in zip(sel.tolist(), idx.tolist(), ts.tolist(), strict=True):
                    if which == POSITION:
                        fleet.position_setpoints_at(np.array([i]), self.xyz[a + k][None, :], np.array([tk]))
                    elif which == GOTO:
                        fleet.hl_gotos_at(np.array([i]), self.xyz[a + k][None, :], np.array([tk]))
                    else:
                        fleet.estop_watchdogs(np.array([i]), np.array([tk]))
            elif which == POSITION:
                fleet.position_setpoints_at(idx, np.array([self.xyz[a + k] for k in sel.tolist()]), ts)
            elif which == GOTO:
                fleet.hl_gotos_at(idx, np.array([self.xyz[a + k] for k in sel.tolist()]), ts)
            else:
                fleet.estop_watchdogs(idx, ts)


class Packets:
    """One log sample's packets, each with its own arrival time (see the module docstring)."""

    __slots__ = ("b", "seq", "pos")

    def __init__(self, b: EstimateBatch, seq: np.ndarray) -> None:
        order = np.lexsort((seq, b.t_recv))
        self.b = EstimateBatch(b.drone[order], b.t_recv[order], b.t_drone[order], b.pos[order], b.vbat[order],
                               b.supervisor[order])
        self.seq = seq[order]
        self.pos = 0

    def key(self) -> tuple[float, int]:
        return float(self.b.t_recv[self.pos]), int(self.seq[self.pos])

    def take(self, now: float, next_key: tuple[float, int] | None) -> EstimateBatch:
        """The packets that have arrived by `now` and precede heap key `next_key` (possibly none)."""
        t = self.b.t_recv
        end = min(int(np.searchsorted(t, now, "right")), _first_after(t, self.seq, self.pos, next_key))
        end = max(end, self.pos)
        a, b = self.pos, end
        self.pos = end
        x = self.b
        return EstimateBatch(x.drone[a:b], x.t_recv[a:b], x.t_drone[a:b], x.pos[a:b], x.vbat[a:b], x.supervisor[a:b])

    def done(self) -> bool:
        return self.pos >= len(self.b)


def lower_bound_ok(t: float, t_lb: float) -> bool:
    """An item may join an open entry only if it arrives no earlier than the entry's key."""
    return t >= t_lb and math.isfinite(t)
