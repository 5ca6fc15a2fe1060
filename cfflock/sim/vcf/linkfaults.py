"""Faults on the virtual drones' UDP links, at the CRTP level (docs/vcf.md, "Fault injection").

Why here and not in `SimFleet` or the firmware: these faults break the link, not the drone. The server asks
this module, for every datagram, whether it is lost, held back or discarded; the drone keeps flying by the
firmware's rules. Kinds and their grammar are the shared ones (`cfflock.vocab.VCF_FAULT_KINDS`).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from cfflock.vocab import VCF_FAULT_KINDS

LINK_DROP, SILENT_LINK, LATENCY_SPIKE, PACKET_LOSS = VCF_FAULT_KINDS
# link_drop: the socket is closed (cflib sees ICMP refused at its next ping: connection_lost); it is reopened
#   after `duration`. silent_link: bound but mute both ways (no replies, no log data; cflib notices nothing).
# latency_spike: `magnitude` s added to everything the drone sends. packet_loss: each packet lost with
#   probability `rate`, both ways.


@dataclass
class FaultWindow:
    kind: str
    t0: float  # monotonic
    t1: float  # monotonic, inf = for good
    value: float = 0.0  # latency seconds / loss rate


class LinkFaults:
    """The active fault windows of every drone's link, and the one rng that decides packet loss."""

    def __init__(self, n: int, seed: int = 0) -> None:
        self.windows: list[list[FaultWindow]] = [[] for _ in range(n)]
        self._rng = random.Random(seed)

    @staticmethod
    def window(kind: str, t0: float, duration: float | None, magnitude: float = 0.0,
               rate: float = 0.0) -> FaultWindow:
        """A window starting at monotonic `t0`; ValueError for a kind the vcf does not inject."""
        if kind not in VCF_FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; expected one of {', '.join(VCF_FAULT_KINDS)}")
        t1 = t0 + duration if duration is not None else math.inf
        return FaultWindow(kind, t0, t1, magnitude if kind == LATENCY_SPIKE else rate)

    def begin(self, i: int, w: FaultWindow) -> None:
        self.windows[i].append(w)

    def end(self, i: int, w: FaultWindow) -> None:
        if w in self.windows[i]:
            self.windows[i].remove(w)

    def active(self, i: int, kind: str) -> FaultWindow | None:
        for w in self.windows[i]:
            if w.kind == kind:
                return w
        return None

    def silent(self, i: int) -> bool:
        return self.active(i, SILENT_LINK) is not None

    def lost(self, i: int) -> bool:
        """One packet's fate under packet_loss (the rng is drawn only while a window is active)."""
        loss = self.active(i, PACKET_LOSS)
        return loss is not None and self._rng.random() < loss.value

    def delay(self, i: int) -> float:
        """Seconds to hold back what drone i sends (0 without a latency spike)."""
        w = self.active(i, LATENCY_SPIKE)
        return w.value if w is not None and w.value > 0 else 0.0
