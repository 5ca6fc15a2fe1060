"""Pure SPC/PFC controller core (docs/architecture.md, `cfflock.controller`): numpy/scipy/numba, no I/O."""

from .cost import TERMS, candidate_costs, cost, cost_terms, gradient, gradient_terms
from .neighbours import neighbourhood
from .params import PRESETS, SPCParams, preset
from .pfc import pfc_setpoint
from .spc import controller_batch, dynamic_horizon, pfc_batch, spc_batch, spc_setpoint

__all__ = [
    "SPCParams", "preset", "PRESETS",
    "cost", "gradient", "cost_terms", "gradient_terms", "candidate_costs", "TERMS",
    "neighbourhood", "spc_setpoint", "pfc_setpoint", "dynamic_horizon",
    "spc_batch", "pfc_batch", "controller_batch",
]
