"""SPC and PFC behind the controller interface (`base.Observation` in, set-points out).

Thin on purpose: `step` is exactly the batched call the loop made before the interface existed
(`spc.controller_batch` on the same arrays), so SPC and PFC results stay bit-identical and their tick pays
only for building the `Observation`.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import ClassVar

from .base import Array, BaseController, Observation
from .params import PRESETS, SPCParams
from .spc import controller_batch

__all__ = ["SPC", "PFC", "SPC_LIMITS"]

#: what a mission file may set: field -> (lowest, highest); r_neigh may also be .inf (a global neighbourhood)
SPC_LIMITS: MappingProxyType[str, tuple[float, float]] = MappingProxyType({
    "w_coh": (0.0, 1e4), "w_sep": (0.0, 1e4), "w_tar": (0.0, 1e4), "w_obs": (0.0, 1e4), "r_drone": (0.01, 1.0),
    "r_neigh": (0.05, 1000.0), "eps": (1e-4, 1.0), "n_star": (1, 100), "pfc_gain": (0.0, 1.0),
    "hat0": (1e-12, 1.0), "pfc_max_step": (1e-3, 10.0),
})


class SPC(BaseController):
    """Spatial Predictive Control (the paper; docs/controller.md): the spatial look-ahead along -grad c."""

    Params: ClassVar[type] = SPCParams
    presets = PRESETS
    param_limits = SPC_LIMITS
    param_inf = frozenset({"r_neigh"})
    kind: ClassVar[str] = "spc"

    @classmethod
    def auto_preset(cls, llc: str) -> str | None:
        """`preset: auto` follows the LLC: A (N* 5, k 0.007) or B (N* 3, k 0.005), the paper's Table I."""
        return llc

    def step(self, obs: Observation) -> Array:
        return controller_batch(self.kind, obs.views, obs.target, obs.obstacles, self.params)  # type: ignore[arg-type]


class PFC(SPC):
    """The paper's potential-field baseline: x_r = p - k grad c, on SPC's cost and parameters."""

    kind: ClassVar[str] = "pfc"
