"""The nonlinear plant and its linearization, as numpy and python-control objects."""

from __future__ import annotations

from typing import Any

import control
import numpy as np

from . import _core
from .params import Params

#: Upright equilibrium [theta, alpha, theta_dot, alpha_dot].
UPRIGHT = np.zeros(4)
#: Hanging equilibrium.
HANGING = np.array([0.0, np.pi, 0.0, 0.0])
#: Outputs: theta and alpha are measured (the paper's C, corrected to two rows).
C_MEASURED = np.hstack([np.eye(2), np.zeros((2, 2))])
STATE_NAMES = tuple(_core.STATE_NAMES)


def _params(params: Params | None) -> Params:
    if params is None:
        return Params.paper()
    if not isinstance(params, Params):
        raise ValueError(f"params must be a rotpen.Params, got {type(params).__name__}")
    return params


def derivatives(params: Params | None, x: Any, u: float = 0.0) -> np.ndarray:
    """x_dot = f(x, u) of the nonlinear plant (Eq. 19), shape (4,).

    x = [theta, alpha, theta_dot, alpha_dot] must lie in the model's valid range (|angles| <=
    1e6 rad, |rates| <= 1e4 rad/s) and u (volts) be a finite real number; anything else is a
    ValueError naming the argument."""
    return _core.derivatives(_params(params), x, u)


def jacobians(params: Params | None, x: Any, u: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Analytic (df/dx, df/du) at any valid (x, u) (see `derivatives`): A is (4, 4), B is (4, 1)."""
    return _core.jacobians(_params(params), x, u)


def energy(params: Params | None, x: Any) -> float:
    """Total mechanical energy (1/2) q_d^T H q_d + (1/2) m_p g L_p cos(alpha), in J, at a valid
    state x (see `derivatives`)."""
    return _core.energy(_params(params), x)


def linearize(params: Params | None = None, x_eq: Any = None, u_eq: float = 0.0) -> control.StateSpace:
    """The linearization at (x_eq, u_eq) (default: upright) with C = [I2 0] and D = 0; x_eq and
    u_eq are checked as in `derivatives`."""
    x_eq = UPRIGHT if x_eq is None else x_eq
    a, b = jacobians(params, x_eq, u_eq)
    return control.ss(
        a, b, C_MEASURED, np.zeros((2, 1)),
        inputs=["V_m"], outputs=["theta", "alpha"], states=list(STATE_NAMES),
        name="rotpen_linear",
    )


def nonlinear_system(params: Params | None = None) -> control.NonlinearIOSystem:
    """The plant as a python-control ``nlsys`` (for comparison and python-control workflows)."""
    p = _params(params)

    def updfcn(t, x, u, _params):
        return _core.derivatives(p, x, float(np.asarray(u).reshape(-1)[0]))

    def outfcn(t, x, u, _params):
        return np.asarray(x)[:2]

    return control.nlsys(
        updfcn, outfcn, inputs=["V_m"], outputs=["theta", "alpha"], states=list(STATE_NAMES),
        name="rotpen",
    )
