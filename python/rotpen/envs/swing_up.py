"""The ``rotpen/SwingUp-v0`` environment: its task, documented under gymnasium's headings."""

from __future__ import annotations

from .single import RotpenEnv
from .vector import RotpenVectorEnv


class SwingUpEnv(RotpenEnv):
    """``rotpen/SwingUp-v0``: swing the pendulum up from hanging and balance it upright.

    ## Action Space

    The motor voltage, as `RotpenEnv` (Box([-V_max], [V_max]), or [-1, 1] with
    ``action="normalized"``).

    ## Observation Space

    As `RotpenEnv` ("sincos" by default: [cos theta, sin theta, cos alpha, sin alpha,
    theta_dot, alpha_dot]).

    ## Rewards

    `RotpenEnv`'s reward with the weights w_upright = 0, w_upright_linear = 1,
    w_voltage = 0.01, w_arm_speed = 0.0005 s^2/rad^2, w_arm_travel = 0.1: the linear
    uprightness rewards every bit of height on the way up.

    ## Starting State

    Hanging at rest, x0 = [0, pi, 0, 0], each component within +- 0.05 of it.

    ## Episode End

    No termination (alpha_limit and theta_limit unset): truncated after 500 steps (5 s at
    dt = 10 ms). ``is_success`` when the pendulum is caught and held upright (see `RotpenEnv`).

    ## Arguments

    As `RotpenEnv` (``gymnasium.make("rotpen/SwingUp-v0", **options)``); its vector entry
    point is `SwingUpVectorEnv`.
    """

    TASK = "swing_up"


class SwingUpVectorEnv(RotpenVectorEnv):
    """N `SwingUpEnv` in one Rust call per step (`RotpenVectorEnv`)."""

    TASK = "swing_up"
