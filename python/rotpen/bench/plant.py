"""One pendulum: the Rust plant (`rotpen.Plant.run`, its step from a Python loop, a BatchPlant
of one) against numba, pure Python, SciPy's solve_ivp and python-control on the same model,
RK4 with the input held over each dt = 1 ms step (SciPy and python-control: RK45 with
``max_step = dt``). Rates in pendulum steps per second."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _core
from ..params import Params
from .dynamics import constants, deriv, py_rk4_run
from .targets import DT
from .timing import Results, Spec, measure, measure_group

#: The start of every plant contender.
X0 = np.array([0.0, 0.1, 0.0, 0.0])


def ramp(steps: int, n: int | None = None) -> np.ndarray:
    """The input of every plant contender: a slow 0.5 V sine, (steps,) or (steps, n)."""
    k = np.arange(steps)
    u = 0.5 * np.sin(k * 2e-3)
    return u if n is None else np.ascontiguousarray(np.broadcast_to(u[:, None], (steps, n)))


def run(out: Results, seconds: float, nb: dict[str, Any] | None) -> None:
    """Times the single-pendulum contenders into `out` (`nb`: the numba kernels, or None)."""
    p = Params.paper()
    c = constants(p)

    def plant_run(steps):
        u = ramp(steps)
        plant = _core.Plant(p, X0, substeps=1)
        return lambda: (plant.reset(), plant.run(u, DT))

    group: dict[str, Spec] = {"rust_plant_run": (plant_run, lambda s: s, 1000, 1 << 40)}
    if nb is not None:
        cc = np.array(c)

        def nb_scalar(steps):
            u = ramp(steps)

            def go():
                traj = np.empty((steps, 4))  # a fresh trajectory per call, as Plant.run returns
                nb["scalar"](cc, X0, u, DT, traj)
                return traj
            return go
        group["numba_rk4_scalar"] = (nb_scalar, lambda s: s, 1000, 1 << 40)
    timed = measure_group(group, seconds)
    out.record("rust_plant_run", "rotpen.Plant.run: Rust RK4 loop, states recorded (timed alternating with numba)",
               timed["rust_plant_run"])
    if nb is not None:
        out.record("numba_rk4_scalar", f"numba {nb['version']} njit RK4 loop, states recorded (fresh array)",
                   timed["numba_rk4_scalar"])

    def python_loop(new: Any, inputs: Any) -> Any:
        """A contender stepping `new()` once per input from a Python for-loop."""
        def make(steps):
            us = inputs(steps)
            stepper = new()

            def go():
                stepper.reset()
                step = stepper.step
                for u in us:
                    step(u, DT)
            return go
        return make

    out.record("plant_step_python_loop", "rotpen.Plant.step called from a Python for-loop",
               measure(python_loop(lambda: _core.Plant(p, X0, substeps=1), lambda s: ramp(s).tolist()),
                       lambda s: s, seconds, 1000))
    out.record("batchplant_n1_step_loop", "BatchPlant(n=1).step from a Python loop (returns a (1,4) array)",
               measure(python_loop(lambda: _core.BatchPlant(p, X0[None, :], substeps=1, threads=1),
                                   lambda s: ramp(s)[:, None].copy()), lambda s: s, seconds, 1000))

    def pure_python(steps):
        u = ramp(steps).tolist()
        return lambda: py_rk4_run(c, tuple(X0), u, DT)

    out.record("pure_python_rk4", "pure-Python RK4 (math module), states recorded",
               measure(pure_python, lambda s: s, seconds, 100))

    def scipy_ivp(steps):
        from scipy.integrate import solve_ivp
        u = ramp(steps)
        t_eval = np.arange(1, steps + 1) * DT

        def fun(t, x):
            k = min(int(t / DT), steps - 1)
            return deriv(c, x[0], x[1], x[2], x[3], u[k])
        return lambda: solve_ivp(fun, (0.0, steps * DT), X0, method="RK45", max_step=DT, t_eval=t_eval)

    out.record("scipy_solve_ivp_rk45", "scipy.integrate.solve_ivp RK45, max_step = dt, Python RHS",
               measure(scipy_ivp, lambda s: s, seconds, 50))

    try:
        import control

        from ..model import nonlinear_system

        sys_ = nonlinear_system(p)

        def pyctl(steps):
            T = np.arange(steps + 1) * DT
            u = ramp(steps + 1)
            return lambda: control.input_output_response(sys_, T, u, X0, solve_ivp_kwargs={"max_step": DT})

        out.record("python_control_ioresp", f"python-control {control.__version__} input_output_response on nlsys "
                   "(RK45, max_step = dt)", measure(pyctl, lambda s: s, seconds, 20))
    except Exception as e:  # pragma: no cover - depends on the environment
        out.note("python_control", f"skipped: {e}")
