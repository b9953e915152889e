"""The blocks of the paper's diagrams as Python objects over the Rust core: compose your own
loop, or put one block (say the nonlinear observer) in front of a real rig.

Each block is the core's own code (no second implementation), built from the same fields as
its table of a scenario file (a field in rad also as ``NAME_deg``), steps one control tick,
resets, and exposes its evolving state as ``block.state`` (a list of floats; assign it back to
restore; every block, `Plant` and `Pulses` included, pickles and deep-copies). The hot-path
calls take and return plain floats and small tuples.

Every argument is checked against the model's valid range and its type (refused, never
coerced: a ValueError naming it), a refused call leaves the block as it was, and a state
assigned or unpickled is checked slot by slot as if the block had produced it; see
docs/guide/custom-blocks.md.

One control tick k at t = k dt, in the order of `rotpen.run` (a loop written in this order
reproduces it bit for bit)::

    x = plant.state                              # the plant at t_k
    y = sensor.measure(x)                        # (theta, alpha), quantized + noise
    estimator.update(y, dt)                      # the estimate moves to t_k
    x_hat = estimator.estimate
    seen = x | (y[0], y[1], x[2], x[3]) | x_hat  # controller.feedback
    mode = swing_up.update_mode(seen)            # with a swing-up; on the first catch:
    #   reference.reset_near(seen[0])            # the reference starts where the arm is
    theta_ref = reference.step(seen, dt)[0]      # once it runs (else seen[0])
    u = feedback.voltage(theta_ref, seen)        # saturated at v_max
    u = swing_up.output(seen, u)                 # with a swing-up
    u += pulses.voltage(t, dt)
    plant.step(u, dt)                            # u held over [t_k, t_k+1)
    estimator.set_input(u)

`from_scenario` builds every block of a scenario; `examples/compose.py` is that loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from . import _core
from ._core import (
    Ekf,
    LinearObserver,
    NonlinearObserver,
    Plant,
    Pulses,
    ReferenceGenerator,
    Sensor,
    StateFeedback,
    SwingUp,
)
from .params import Params

__all__ = ["Blocks", "Ekf", "LinearObserver", "NonlinearObserver", "Plant", "Pulses", "ReferenceGenerator", "Sensor",
           "StateFeedback", "SwingUp", "from_scenario"]

#: The estimator class of each `estimator.kind`.
ESTIMATORS = {"linear": LinearObserver, "nonlinear": NonlinearObserver, "ekf": Ekf}


@dataclass
class Blocks:
    """Every block of one scenario, and what the loop needs to know about it."""

    scenario: dict
    params: Params
    design_params: Params
    plant: Plant
    sensor: Sensor
    estimator: LinearObserver | NonlinearObserver | Ekf | None
    feedback: StateFeedback | None
    reference: ReferenceGenerator
    swing_up: SwingUp | None
    pulses: Pulses

    @property
    def dt(self) -> float:
        """The control period in seconds."""
        return self.scenario["dt"]

    @property
    def steps(self) -> int:
        """The number of control ticks of the run (duration / dt, rounded as the core rounds it:
        half away from zero)."""
        return _core.control_steps(self.scenario["duration"], self.scenario["dt"])

    @property
    def seen(self) -> str:
        """What the controller sees: "true", "measured" or "estimate"."""
        return self.scenario["controller"]["feedback"]


def from_scenario(scenario: str | Path | dict, params: Params | None = None,
                  design_params: Params | None = None) -> Blocks:
    """The blocks of a scenario (shipped name, TOML path or dict), built as `rotpen.run` builds
    its loop: the plant on the plant's parameters, the controller, estimator and swing-up on
    the design parameters."""
    from . import scenario as _scenario

    sc = _scenario.load(scenario)
    plant_params, design = _scenario.models(sc, params, design_params)
    law = _scenario.balance_law(sc, plant_params)
    feedback = StateFeedback(design, law) if sc["controller"]["enabled"] else None
    est = sc["estimator"]
    estimator = ESTIMATORS[est["kind"]](design, est) if est["kind"] != "none" else None
    swing_up = None
    if sc["swing_up"]["enabled"]:
        sw = {k: v for k, v in sc["swing_up"].items() if k != "enabled"}
        swing_up = SwingUp(design, sw, balance_v_max=law["v_max"])
    plant = Plant(plant_params, x0=sc["plant"]["x0"], substeps=sc["plant"]["substeps"])
    return Blocks(sc, plant_params, design, plant, Sensor(sc["sensor"]), estimator, feedback,
                  ReferenceGenerator(sc["reference"]), swing_up, Pulses(sc["pulses"]))
