"""One virtual drone's firmware state: its log blocks, its parameters (and the persistent ones it stored), its
trajectory memory, its onboard state machines, and when it last heard the client. Its own room so the
firmware's ports, the log task and the server share it without importing each other."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cfflock.sim.vcf.crtp import MEM_TRAJ_SIZE, PARAM_TOC
from cfflock.sim.vcf.onboard import Onboard


@dataclass
class LogBlock:
    ops: list[tuple[int, int]]  # (fetch type, log TOC index)
    period: float = 0.0
    next_t: float = math.inf
    running: bool = False


def default_params() -> list[float]:
    return [p.default for p in PARAM_TOC]


@dataclass
class DroneFirmware:
    """One drone's firmware state: log blocks, parameters, memory, onboard state, and when it last heard the
    client (log.c resets the blocks on link loss; `radio.isConnected` reports it)."""

    index: int
    name: str
    blocks: dict[int, LogBlock] = field(default_factory=dict)
    params: list[float] = field(default_factory=default_params)
    stored: dict[int, float] = field(default_factory=dict)  # persistent parameters in the drone's storage
    traj_mem: bytearray = field(default_factory=lambda: bytearray(MEM_TRAJ_SIZE))
    onboard: Onboard = field(default_factory=Onboard)
    last_rx: float = -math.inf

    @property
    def powered(self) -> bool:
        """False once the power manager shut the drone down (until a reboot)."""
        return not self.onboard.pm.off

    def boot(self, now: float) -> None:
        """Power-on at `now`: the filter resets, the Loco deck starts its search, stored parameters load."""
        self.onboard = Onboard.booted(now)
        self.params = default_params()
        for pid, value in self.stored.items():
            self.params[pid] = value

    def power_cycle(self, now: float) -> None:
        """What a reboot forgets: log blocks, parameter writes (not the stored ones), the onboard state."""
        self.blocks.clear()
        self.traj_mem[:] = bytes(MEM_TRAJ_SIZE)
        self.boot(now)
