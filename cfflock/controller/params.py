"""SPC/PFC parameters and the named presets (docs/architecture.md, spc-notes "Decisions")."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

__all__ = ["SPCParams", "PRESETS", "preset"]

DynNFrom = Literal["local_centroid", "own"]


@dataclass(frozen=True)
class SPCParams:
    """Controller parameters; defaults are the paper's Table I with LLC A and the authors' code choices.

    Frozen so one object can be shared by every drone and every tick without defensive copies.
    """

    w_coh: float = 20.0
    w_sep: float = 9.0
    w_tar: float = 150.0
    w_obs: float = 12.0
    r_drone: float = 0.07
    r_neigh: float = 0.9  # math.inf = global neighbourhood
    eps: float = 0.06
    n_star: int = 5
    pfc_gain: float = 0.007
    hat0: float = 1e-6
    include_current: bool = True  # candidates n = 0..N (code) instead of 1..N (paper)
    deadband: bool = True  # best n == 1 -> 0 (needs include_current)
    dyn_n_from: DynNFrom = "local_centroid"  # or "own" (paper-literal)
    normalize_obstacles: bool = False  # divide the obstacle term by |K| (paper) or not (code)
    dynamic_n: bool = True
    pfc_max_step: float = 3.0

    def __post_init__(self) -> None:
        # Fail at construction, not deep inside a 50 Hz loop.
        if self.dyn_n_from not in ("local_centroid", "own"):
            raise ValueError(f"dyn_n_from must be 'local_centroid' or 'own', got {self.dyn_n_from!r}")
        if int(self.n_star) != self.n_star or self.n_star < 1:
            raise ValueError(f"n_star must be a positive integer, got {self.n_star!r}")
        for name in ("eps", "hat0", "r_neigh", "pfc_max_step"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v!r}")
        for name in ("w_coh", "w_sep", "w_tar", "w_obs", "r_drone", "pfc_gain"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


PRESETS: MappingProxyType[str, SPCParams] = MappingProxyType(
    {
        "A": SPCParams(),
        "B": SPCParams(n_star=3, pfc_gain=0.005),
        # Authors' hardware file crazyflie2_mpc1_params1.yaml: global neighbourhood, no obstacles.
        "hardware": SPCParams(eps=0.025, n_star=3, r_neigh=math.inf, w_obs=0.0, pfc_gain=0.007),
    }
)

_FIELDS = frozenset(f.name for f in dataclasses.fields(SPCParams))


def preset(name: str, **overrides: object) -> SPCParams:
    """Return preset `name` ("A", "B", "hardware") with `overrides` applied; ValueError on bad names."""
    try:
        base = PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown SPC preset {name!r}; expected one of {', '.join(PRESETS)}") from None
    unknown = sorted(set(overrides) - _FIELDS)
    if unknown:
        raise ValueError(
            f"unknown SPCParams field(s) {', '.join(unknown)}; valid fields: {', '.join(sorted(_FIELDS))}"
        )
    return dataclasses.replace(base, **overrides)  # type: ignore[arg-type]
