"""Pure flocking controllers (docs/architecture.md `cfflock.controller`, docs/controllers.md): numpy/numba,
no I/O. SPC and PFC (the paper), the Reynolds and Olfati-Saber baselines, the controller interface they share
(`Observation` in, `(m, 3)` set-points out) and the shared velocity estimator."""

from .base import BaseController, FlockController, NoParams, Observation, SetpointIntegrator, params_dict
from .cost import TERMS, candidate_costs, cost, cost_terms, gradient, gradient_terms
from .neighbours import neighbourhood
from .olfati import OlfatiParams, OlfatiSaber
from .params import PRESETS, SPCParams, preset
from .pfc import pfc_setpoint
from .reynolds import Reynolds, ReynoldsParams
from .spc import controller_batch, dynamic_horizon, pfc_batch, spc_batch, spc_setpoint
from .spc_pfc import PFC, SPC, SPC_LIMITS
from .velocity import VelocityEstimator

__all__ = [
    "SPCParams", "preset", "PRESETS",
    "cost", "gradient", "cost_terms", "gradient_terms", "candidate_costs", "TERMS",
    "neighbourhood", "spc_setpoint", "pfc_setpoint", "dynamic_horizon",
    "spc_batch", "pfc_batch", "controller_batch",
    "Observation", "FlockController", "BaseController", "NoParams", "SetpointIntegrator", "params_dict",
    "VelocityEstimator", "SPC", "PFC", "SPC_LIMITS", "Reynolds", "ReynoldsParams", "OlfatiSaber", "OlfatiParams",
]
