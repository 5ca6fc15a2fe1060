"""What `cfflock vcf` serves when told nothing (docs/vcf.md, "Command line"): loopback only, because the
fleet has no authentication; hover9's ports, layout and sensing, so a bare `cfflock vcf` is what
`missions/hover9-vcf.yaml` expects."""

from __future__ import annotations

import ipaddress
import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cfflock.sim.fleet import SimFleet

DEFAULT_HOST = "127.0.0.1"
DEFAULT_BASE_PORT = 19850  # drone i listens on base + i; the truth/control socket on base - 1
DEFAULT_COUNT = 9
GRID_SPACING = 0.5  # m


def grid_starts(n: int, spacing: float = GRID_SPACING) -> np.ndarray:
    """(n,3) ground positions on a square grid centred on the origin (hover9's 3×3 layout for n=9)."""
    cols = max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / cols)
    out = [((i % cols - (cols - 1) / 2) * spacing, (i // cols - (rows - 1) / 2) * spacing, 0.0) for i in range(n)]
    return np.array(out, float)


def default_fleet(n: int, llc: str = "A", noise: str = "lps", seed: int = 0) -> SimFleet:
    """A SimFleet on the 0.5 m grid with hover9's LPS noise (or none)."""
    from cfflock.sim.fleet import SimFleet  # its compiled kernels load here, not when the CLI builds its parser
    from cfflock.sim.llc import LLC_MODELS
    from cfflock.sim.noise import LpsNoise

    ss = np.random.SeedSequence(seed)
    dyn, sens = (np.random.default_rng(s) for s in ss.spawn(2))
    fleet = SimFleet(grid_starts(n), LLC_MODELS[llc], dyn)
    if noise == "lps":
        fleet.sensor = LpsNoise(n, sigma=0.10, sigma_z=0.12, tau=0.3, outlier_rate=0.005, bias=0.04, rng=sens)
    return fleet


def is_loopback(host: str) -> bool:
    """A host that only this machine can reach (a non-loopback one needs allow_remote)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
