"""The ``rotpen/Balance-v0`` environment: its task, documented under gymnasium's headings."""

from __future__ import annotations

from .single import RotpenEnv
from .vector import RotpenVectorEnv


class BalanceEnv(RotpenEnv):
    """``rotpen/Balance-v0``: keep the pendulum upright from near upright.

    ## Action Space

    The motor voltage, as `RotpenEnv` (Box([-V_max], [V_max]), or [-1, 1] with
    ``action="normalized"``).

    ## Observation Space

    As `RotpenEnv` ("sincos" by default: [cos theta, sin theta, cos alpha, sin alpha,
    theta_dot, alpha_dot]).

    ## Rewards

    `RotpenEnv`'s reward with the weights w_upright = 1, w_upright_linear = 0,
    w_voltage = 0.05, w_arm_speed = 0.002 s^2/rad^2, w_arm_travel = 0.08.

    ## Starting State

    Upright at rest, x0 = [0, 0, 0, 0], within +- [0.1, 0.05, 0.05, 0.05].

    ## Episode End

    Terminated when |alpha| passes alpha_limit = 0.35 rad; truncated after 500 steps (5 s at
    dt = 10 ms).

    ## Arguments

    As `RotpenEnv` (``gymnasium.make("rotpen/Balance-v0", **options)``); its vector entry
    point is `BalanceVectorEnv`.
    """

    TASK = "balance"


class BalanceVectorEnv(RotpenVectorEnv):
    """N `BalanceEnv` in one Rust call per step (`RotpenVectorEnv`)."""

    TASK = "balance"
