"""One virtual drone's firmware state: its log blocks, its parameters, its estimator reset, and when it last
heard the client. Its own room so the firmware's ports and the log task share it without importing each other."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cfflock.sim.vcf.crtp import PARAM_TOC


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
    """One drone's firmware state: its log blocks, its parameters, its estimator, and when it last heard
    the client (log.c resets the blocks on link loss; `radio.isConnected` reports it)."""

    index: int
    name: str
    blocks: dict[int, LogBlock] = field(default_factory=dict)
    params: list[float] = field(default_factory=default_params)
    var_reset_t: float = -math.inf
    last_rx: float = -math.inf

    def power_cycle(self) -> None:
        """What a reboot forgets: log blocks, parameter writes, the estimator reset."""
        self.blocks.clear()
        self.params = default_params()
        self.var_reset_t = -math.inf
