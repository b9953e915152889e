"""rotpen: model, control and co-simulate the inverted rotary (Furuta) pendulum.

A Rust core (the nonlinear plant, Jacobians, integrators, pole placement and the paper's
control blocks) under a python-control flavoured API.
"""

from __future__ import annotations

from . import design, scenario, sweep
from ._core import BatchPlant, Plant, integrate_adaptive
from .model import (
    C_MEASURED,
    HANGING,
    STATE_NAMES,
    UPRIGHT,
    derivatives,
    energy,
    jacobians,
    linearize,
    nonlinear_system,
)
from .params import PARAM_NAMES, PARAM_TABLE, Params
from .scenario import Run, run

__version__ = "0.1.0"

__all__ = [
    "BatchPlant",
    "C_MEASURED",
    "HANGING",
    "PARAM_NAMES",
    "PARAM_TABLE",
    "STATE_NAMES",
    "UPRIGHT",
    "Params",
    "Plant",
    "Run",
    "derivatives",
    "design",
    "energy",
    "integrate_adaptive",
    "jacobians",
    "linearize",
    "nonlinear_system",
    "run",
    "scenario",
    "sweep",
]
