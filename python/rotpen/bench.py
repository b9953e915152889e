"""``rotpen bench``: rotpen against the alternatives on the same model and the same work.

Every plant contender integrates the same nonlinear plant (the constants of ``Pendulum::new``),
RK4 with the input held over each dt = 1 ms step (SciPy and python-control: RK45 with
``max_step = dt``), in this one process. Then whole closed loops (Rust, with Python in the
loop, composed of blocks in Python), sweeps end to end against the batch alone, and the
gymnasium environments. The work per contender is scaled so that one call takes about
``--seconds`` / 20; contenders compared with each other are called in alternation for about
``--seconds`` each and keep their best call. A rate is per second of pendulum steps, control
ticks or env steps, as the row says. Prints a table of rates and of the target ratios;
``--json PATH`` writes everything.

    python -m rotpen.bench [--seconds 1.0] [--json PATH] [--no-fmu] [--no-memory] [--no-envs]
                           [--no-identify]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from .params import Params
from .timing import Spec, machine, measure, measure_group, ratio_row, table

DT = 1e-3
BATCH_N = 4096
BATCH_STEPS = 1000
#: Batch sizes of the one-step-per-call rows (BatchPlant.step against run).
STEP_NS = (1024, 4096)

__all__ = ["constants", "main", "run_benchmarks"]


def constants(p: Params) -> tuple[float, ...]:
    """(a1, c1, h12, h22, gt, kv, br_eff, bp): the model constants as the Rust core computes
    them (``rotpen_core::model::ModelConstants``, the one place they are derived)."""
    return tuple(_core.model_constants(p).values())


# ------------------------------------------------------------------------------------------
# Pure Python and NumPy contenders.
# ------------------------------------------------------------------------------------------


def _py_deriv(c, th, al, td, ad, u):
    a1, c1, h12c, h22, gt, kv, br, bp = c
    s, co = math.sin(al), math.cos(al)
    s2 = 2.0 * s * co
    r1 = kv * u - br * td - c1 * s2 * ad * td - h12c * s * ad * ad
    r2 = 0.5 * c1 * s2 * td * td - bp * ad + gt * s
    h11 = a1 + c1 * s * s
    h12 = -h12c * co
    inv = 1.0 / (h11 * h22 - h12 * h12)
    return td, ad, (h22 * r1 - h12 * r2) * inv, (h11 * r2 - h12 * r1) * inv


def _py_rk4_run(c, x, us, dt):
    th, al, td, ad = x
    h2, h6 = 0.5 * dt, dt / 6.0
    f = _py_deriv
    out = []
    for u in us:
        k1 = f(c, th, al, td, ad, u)
        k2 = f(c, th + h2 * k1[0], al + h2 * k1[1], td + h2 * k1[2], ad + h2 * k1[3], u)
        k3 = f(c, th + h2 * k2[0], al + h2 * k2[1], td + h2 * k2[2], ad + h2 * k2[3], u)
        k4 = f(c, th + dt * k3[0], al + dt * k3[1], td + dt * k3[2], ad + dt * k3[3], u)
        th += (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]) * h6
        al += (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]) * h6
        td += (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]) * h6
        ad += (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]) * h6
        out.append((th, al, td, ad))
    return out


def _np_deriv(c, x, u):
    a1, c1, h12c, h22, gt, kv, br, bp = c
    td, ad = x[2], x[3]
    s, co = np.sin(x[1]), np.cos(x[1])
    s2 = 2.0 * s * co
    r1 = kv * u - br * td - c1 * s2 * ad * td - h12c * s * ad * ad
    r2 = 0.5 * c1 * s2 * td * td - bp * ad + gt * s
    h11 = a1 + c1 * s * s
    h12 = -h12c * co
    inv = 1.0 / (h11 * h22 - h12 * h12)
    return np.stack([td, ad, (h22 * r1 - h12 * r2) * inv, (h11 * r2 - h12 * r1) * inv])


def _np_rk4_batch(c, x, U, dt):
    """x: (4, N) (structure of arrays), U: (steps, N); c: 8 arrays of N (per-pendulum)."""
    for u in U:
        k1 = _np_deriv(c, x, u)
        k2 = _np_deriv(c, x + 0.5 * dt * k1, u)
        k3 = _np_deriv(c, x + 0.5 * dt * k2, u)
        k4 = _np_deriv(c, x + dt * k3, u)
        x = x + (k1 + 2.0 * (k2 + k3) + k4) * (dt / 6.0)
    return x


# ------------------------------------------------------------------------------------------
# numba contenders (optional extra).
# ------------------------------------------------------------------------------------------


def _numba_kernels() -> dict[str, Callable[..., Any]] | None:
    try:
        import numba
    except ImportError:
        return None
    njit = numba.njit

    @njit(inline="always")
    def deriv(c, th, al, td, ad, u):
        s, co = math.sin(al), math.cos(al)
        s2 = 2.0 * s * co
        r1 = c[5] * u - c[6] * td - c[1] * s2 * ad * td - c[2] * s * ad * ad
        r2 = 0.5 * c[1] * s2 * td * td - c[7] * ad + c[4] * s
        h11 = c[0] + c[1] * s * s
        h12 = -c[2] * co
        inv = 1.0 / (h11 * c[3] - h12 * h12)
        return td, ad, (c[3] * r1 - h12 * r2) * inv, (h11 * r2 - h12 * r1) * inv

    @njit(inline="always")
    def rk4(c, th, al, td, ad, u, dt):
        h2, h6 = 0.5 * dt, dt / 6.0
        a0, a1, a2, a3 = deriv(c, th, al, td, ad, u)
        b0, b1, b2, b3 = deriv(c, th + h2 * a0, al + h2 * a1, td + h2 * a2, ad + h2 * a3, u)
        e0, e1, e2, e3 = deriv(c, th + h2 * b0, al + h2 * b1, td + h2 * b2, ad + h2 * b3, u)
        f0, f1, f2, f3 = deriv(c, th + dt * e0, al + dt * e1, td + dt * e2, ad + dt * e3, u)
        return (
            th + (a0 + 2.0 * (b0 + e0) + f0) * h6,
            al + (a1 + 2.0 * (b1 + e1) + f1) * h6,
            td + (a2 + 2.0 * (b2 + e2) + f2) * h6,
            ad + (a3 + 2.0 * (b3 + e3) + f3) * h6,
        )

    @njit
    def scalar_run(c, x0, us, dt, out):
        th, al, td, ad = x0[0], x0[1], x0[2], x0[3]
        for k in range(us.shape[0]):
            th, al, td, ad = rk4(c, th, al, td, ad, us[k], dt)
            out[k, 0], out[k, 1], out[k, 2], out[k, 3] = th, al, td, ad

    @njit
    def batch_run(C, X, U, dt):
        for k in range(U.shape[0]):
            for i in range(X.shape[0]):
                X[i, 0], X[i, 1], X[i, 2], X[i, 3] = rk4(C[i], X[i, 0], X[i, 1], X[i, 2], X[i, 3], U[k, i], dt)

    @njit(parallel=True)
    def batch_run_par(C, X, U, dt):
        # One fork for the whole run: each pendulum runs all its steps (a per-step prange
        # forks steps times and is far slower).
        for i in numba.prange(X.shape[0]):
            th, al, td, ad = X[i, 0], X[i, 1], X[i, 2], X[i, 3]
            for k in range(U.shape[0]):
                th, al, td, ad = rk4(C[i], th, al, td, ad, U[k, i], dt)
            X[i, 0], X[i, 1], X[i, 2], X[i, 3] = th, al, td, ad

    return {"scalar": scalar_run, "batch": batch_run, "batch_par": batch_run_par, "version": numba.__version__}


def _ramp(steps: int, n: int | None = None) -> np.ndarray:
    k = np.arange(steps)
    u = 0.5 * np.sin(k * 2e-3)
    return u if n is None else np.ascontiguousarray(np.broadcast_to(u[:, None], (steps, n)))


def run_benchmarks(seconds: float = 1.0, fmu: bool = True, memory: bool = True, envs: bool = True,
                   sweep_cases: int = 2000, log: Callable[[str], None] = print,
                   identify: bool = True) -> dict[str, Any]:
    """Runs every available contender; returns {"results": {name: {...}}, "ratios": [...], ...}."""
    p = Params.paper()
    c = constants(p)
    x0 = np.array([0.0, 0.1, 0.0, 0.0])
    res: dict[str, dict[str, Any]] = {}
    notes: dict[str, str] = {}

    def record(name: str, desc: str, r: dict[str, Any]) -> None:
        r["desc"] = desc
        res[name] = r
        log(f"  {name:<28} {r['rate']:>14,.0f} /s  ({r['work']:,} in {r['seconds']:.3f} s)")

    log("single pendulum (steps/s)")

    def plant_run(steps):
        u = _ramp(steps)
        plant = _core.Plant(p, x0)
        return lambda: (plant.reset(), plant.run(u, DT))

    nb = _numba_kernels()
    group: dict[str, Spec] = {"rust_plant_run": (plant_run, lambda s: s, 1000, 1 << 40)}
    if nb is not None:
        cc = np.array(c)

        def nb_scalar(steps):
            u = _ramp(steps)

            def go():
                out = np.empty((steps, 4))  # a fresh trajectory per call, as Plant.run returns
                nb["scalar"](cc, x0, u, DT, out)
                return out
            return go
        group["numba_rk4_scalar"] = (nb_scalar, lambda s: s, 1000, 1 << 40)
    else:
        notes["numba"] = "numba not installed (pip install 'rotpen[numba]'): numba contenders skipped"
        log("  " + notes["numba"])
    timed = measure_group(group, seconds)
    record("rust_plant_run", "rotpen.Plant.run: Rust RK4 loop, states recorded (timed alternating with numba)",
           timed["rust_plant_run"])
    if nb is not None:
        record("numba_rk4_scalar", f"numba {nb['version']} njit RK4 loop, states recorded (fresh array)",
               timed["numba_rk4_scalar"])

    def plant_step(steps):
        us = _ramp(steps).tolist()
        plant = _core.Plant(p, x0)

        def go():
            plant.reset()
            step = plant.step
            for u in us:
                step(u, DT)
        return go

    record("plant_step_python_loop", "rotpen.Plant.step called from a Python for-loop",
           measure(plant_step, lambda s: s, seconds, 1000))

    def batch1_step(steps):
        us = _ramp(steps)[:, None].copy()
        b = _core.BatchPlant(p, x0[None, :], threads=1)

        def go():
            b.reset()
            step = b.step
            for u in us:
                step(u, DT)
        return go

    record("batchplant_n1_step_loop", "BatchPlant(n=1).step from a Python loop (returns a (1,4) array)",
           measure(batch1_step, lambda s: s, seconds, 1000))


    def pure_python(steps):
        u = _ramp(steps).tolist()
        return lambda: _py_rk4_run(c, tuple(x0), u, DT)

    record("pure_python_rk4", "pure-Python RK4 (math module), states recorded",
           measure(pure_python, lambda s: s, seconds, 100))

    def scipy_ivp(steps):
        from scipy.integrate import solve_ivp
        u = _ramp(steps)
        t_eval = np.arange(1, steps + 1) * DT

        def fun(t, x):
            k = min(int(t / DT), steps - 1)
            return _py_deriv(c, x[0], x[1], x[2], x[3], u[k])
        return lambda: solve_ivp(fun, (0.0, steps * DT), x0, method="RK45", max_step=DT, t_eval=t_eval)

    record("scipy_solve_ivp_rk45", "scipy.integrate.solve_ivp RK45, max_step = dt, Python RHS",
           measure(scipy_ivp, lambda s: s, seconds, 50))

    try:
        import control

        from .model import nonlinear_system

        sys_ = nonlinear_system(p)

        def pyctl(steps):
            T = np.arange(steps + 1) * DT
            u = _ramp(steps + 1)
            return lambda: control.input_output_response(sys_, T, u, x0, solve_ivp_kwargs={"max_step": DT})

        record("python_control_ioresp", f"python-control {control.__version__} input_output_response on nlsys "
               "(RK45, max_step = dt)", measure(pyctl, lambda s: s, seconds, 20))
    except Exception as e:  # pragma: no cover - depends on the environment
        notes["python_control"] = f"skipped: {e}"

    if fmu:
        r = _fmu_contender(p, seconds, log)
        if isinstance(r, str):
            notes["fmu"] = r
            log("  fmu: " + r)
        else:
            record("fmu_fmpy_fmi2_cs", "RotpenPlant FMI 2.0 co-simulation FMU stepped through fmpy's FMU2Slave", r)

    log("whole closed loop in Rust (control steps/s)")
    record("closed_loop_linear_observer", "scenario 'observer' (linear observer, noise, tracking), one run_loop call",
           measure(_rust_loop("linear"), lambda s: s, seconds, 1000))
    timed = measure_group({"structural": (_rust_loop("nonlinear", "structural"), lambda s: s, 1000, 1 << 40),
                            "knv": (_rust_loop("nonlinear", "knv"), lambda s: s, 1000, 1 << 40)}, seconds)
    record("closed_loop_nl_observer", "the same with the nonlinear observer, its gain placed per step in closed "
           "form (placement = 'structural', the default)", timed["structural"])
    record("closed_loop_nl_observer_knv", "the same, the gain placed per step by KNV (placement = 'knv'; timed "
           "alternating with the row above)", timed["knv"])

    log("Python in the loop (control ticks/s, scenario 'observer')")
    timed = measure_group(_python_loop_specs(), seconds)
    for key, desc in (("run_builtin", "rotpen.run('observer'): the whole run (loop, metrics, Run), built-in K"),
                      ("run_python_controller", "rotpen.run('observer', controller=f), f(t, x, r) returning 0.0"),
                      ("python_calls_f", "f(t, x, r) alone, called once per tick from a Python for-loop")):
        record(key, desc + " (the three timed alternating)", timed[key])
    composed = _composed_loop_spec()
    if isinstance(composed, str):
        notes["composed_loop"] = composed
    else:
        record("composed_blocks_loop", "examples/compose.py: the loop written in Python over rotpen.blocks and Plant",
               measure(composed, lambda s: s, seconds, 1000))

    log(f"sweeps: {sweep_cases:,} swing-up cases of 5 s end to end against the batch alone (closed-loop ticks/s)")
    for threads in (1, 2):
        timed = measure_group(_sweep_specs(threads, 5.0, sweep_cases), seconds)
        record(f"sweep_e2e_t{threads}", f"rotpen.sweep('swing-up', {sweep_cases:,} cases of 5 s, mu and m_p drawn), "
               f"{threads} thread(s), end to end: plan, chunks, core calls, DataFrame", timed["e2e"])
        record(f"sweep_batch_t{threads}", f"the same cases in one _core.run_sweep call, {threads} thread(s) (timed "
               "alternating with the row above)", timed["batch"])
    from . import lanes_bench  # the closed loop in SIMD lanes vs the scalar loop
    lane_res, lane_ratios = lanes_bench.run(seconds, sweep_cases, log)
    res.update(lane_res)
    tiny = 10 * sweep_cases
    timed = measure_group(_sweep_specs(2, 0.001, tiny), seconds)
    record("sweep_e2e_1tick", f"rotpen.sweep of {tiny:,} 1-tick cases end to end, 2 threads (the Python side's share)",
           timed["e2e"])
    record("sweep_batch_1tick", "the same 1-tick cases in one _core.run_sweep call, 2 threads", timed["batch"])

    if fmu:
        r = _native_fmu_host(log)
        if isinstance(r, str):
            notes["fmu_native"] = r
        else:
            record("fmu_native_dostep", "RotpenPlant FMI 2.0 fmi2SetReal + fmi2DoStep (1 ms, RK4) from a C host", r)

    log(f"batch of {BATCH_N} pendulums x steps (pendulum-steps/s)")
    rng = np.random.default_rng(0)
    X0 = np.zeros((BATCH_N, 4))
    X0[:, 1] = rng.uniform(-0.5, 0.5, BATCH_N) + np.pi * (rng.random(BATCH_N) < 0.5)
    prow = np.array([p.values] * BATCH_N)
    C = np.array([c] * BATCH_N)

    kernels = _core.batch_kernels()
    default = kernels[0]

    def bp(threads, exact=False, kernel=None, n=BATCH_N):
        def make(steps):
            U = _ramp(steps, n)
            b = _core.BatchPlant(prow[:n], X0[:n], threads=threads, exact=exact, kernel=kernel)
            return lambda: (b.reset(), b.run(U, DT, record=False))
        return make

    for threads in (1, 2):
        group = {f"batchplant_t{threads}": (bp(threads), lambda s: s * BATCH_N, 10, BATCH_STEPS)}
        if default != "avx2" and "avx2" in kernels:
            group[f"batchplant_t{threads}_avx2"] = (bp(threads, kernel="avx2"), lambda s: s * BATCH_N, 10,
                                                    BATCH_STEPS)
        timed = measure_group(group, seconds)
        record(f"batchplant_t{threads}", f"rotpen.BatchPlant ({default} kernel), {threads} thread(s), record=False",
               timed[f"batchplant_t{threads}"])
        if f"batchplant_t{threads}_avx2" in timed:
            record(f"batchplant_t{threads}_avx2", f"rotpen.BatchPlant kernel='avx2', {threads} thread(s), "
                   "record=False (timed alternating with the row above)", timed[f"batchplant_t{threads}_avx2"])
    record("batchplant_t2_record", "rotpen.BatchPlant, 2 threads, record=True (steps, N, 4)",
           measure(lambda s: (lambda U, b: lambda: (b.reset(), b.run(U, DT)))(
               _ramp(s, BATCH_N), _core.BatchPlant(prow, X0, threads=2)), lambda s: s * BATCH_N, seconds, 10,
               cap=BATCH_STEPS))
    record("batchplant_t1_exact", "rotpen.BatchPlant exact=True (libm sin/cos), 1 thread",
           measure(bp(1, True), lambda s: s * BATCH_N, seconds, 10, cap=BATCH_STEPS))

    # One step per call from a Python loop, against run over many steps (the same pendulums),
    # timed alternately; and against run called with one step per call.
    def run1_loop(steps, n):
        U = _ramp(steps, n)[:, None, :].copy()
        b = _core.BatchPlant(prow[:n], X0[:n], threads=1)

        def go():
            b.reset()
            for u in U:
                b.run(u, DT, record=False)
        return go

    for n in STEP_NS:
        for threads in (1, 2):
            def step_loop(steps, n=n, threads=threads):
                U = _ramp(steps, n)
                b = _core.BatchPlant(prow[:n], X0[:n], threads=threads)
                out = np.empty((n, 4))

                def go():
                    b.reset()
                    step = b.step
                    for u in U:
                        step(u, DT, out)
                return go
            run_name = f"batchplant_n{n}_t{threads}_run"
            group = {run_name: (bp(threads, n=n), lambda s, n=n: s * n, 10, BATCH_STEPS),
                     "step": (step_loop, lambda s, n=n: s * n, 10, BATCH_STEPS)}
            if (n, threads) == (BATCH_N, 1):
                group["run1"] = (lambda s: run1_loop(s, BATCH_N), lambda s: s * BATCH_N, 10, BATCH_STEPS)
            timed = measure_group(group, seconds)
            record(run_name, f"rotpen.BatchPlant N={n}, {threads} thread(s), run (many steps), record=False",
                   timed[run_name])
            record(f"batchplant_step_n{n}_t{threads}", f"BatchPlant.step(u, dt, out) N={n}, {threads} thread(s), "
                   "a Python loop of one-step calls (timed alternating with the row above)", timed["step"])
            if "run1" in timed:
                record(f"batchplant_run1_n{n}_t1", f"BatchPlant.run of one step per call, N={n}, 1 thread",
                       timed["run1"])

    if nb is not None:
        for name, key in (("numba_rk4_batch", "batch"), ("numba_rk4_batch_parallel", "batch_par")):
            def make(steps, key=key):
                U = _ramp(steps, BATCH_N)
                X = X0.copy()
                return lambda: nb[key](C, X, U, DT)
            desc = "numba njit batch RK4, 1 thread" if key == "batch" else "numba parallel=True prange, all cores"
            record(name, desc, measure(make, lambda s: s * BATCH_N, seconds, 10, cap=BATCH_STEPS))

    def np_batch(steps):
        U = _ramp(steps, BATCH_N)
        cols = [np.full(BATCH_N, v) for v in c]
        return lambda: _np_rk4_batch(cols, X0.T.copy(), U, DT)

    record("numpy_rk4_batch", "NumPy-vectorized RK4 over the batch",
           measure(np_batch, lambda s: s * BATCH_N, seconds, 2, cap=BATCH_STEPS))

    if identify and seconds >= 0.5:
        log("identification (fits/s)")
        res.update(identify_fits(log))
    elif identify:
        # Each fit is one fixed workload (the finite-difference one takes minutes): not for a
        # smoke budget.
        notes["identify"] = "identification fits skipped (--seconds below 0.5)"
        log("  " + notes["identify"])
    ratios = _ratios(res) + lane_ratios
    if envs:
        try:
            from .envs import benchmark as env_bench
        except ImportError as e:
            notes["envs"] = f"environments skipped ({e})"
        else:
            r = env_bench.run(seconds, log)
            res.update(r["results"])
            ratios += r["ratios"]
            notes.update(r["notes"])
    out: dict[str, Any] = {"results": res, "notes": notes, "ratios": ratios, "machine": machine()}
    if memory:
        out["memory"] = _memory_probe(log)
    return out


def _rust_loop(estimator: str, placement: str | None = None) -> Callable[[int], Callable[[], Any]]:
    """Scenario 'observer' with this estimator as one Rust run_loop call of `steps` ticks."""
    from . import scenario

    def make(steps: int) -> Callable[[], Any]:
        sc = scenario.load("observer")
        sc["estimator"]["kind"] = estimator
        if placement is not None:
            sc["estimator"]["placement"] = placement
        sc["duration"] = steps * sc["dt"]
        params, design = scenario.models(sc)
        cfg = scenario.loop_part(sc)
        return lambda: _core.run_loop(params, cfg, design)
    return make


def _zero_volts(t: float, x: tuple, r: tuple) -> float:
    """The trivial controller of the Python-in-the-loop rows."""
    return 0.0


def _python_loop_specs() -> dict[str, Spec]:
    """rotpen.run with the built-in controller, with a trivial Python one, and that
    controller's calls alone: the loop's own cost per tick is the difference."""
    from . import scenario

    def run(controller: Any) -> Callable[[int], Callable[[], Any]]:
        def make(steps: int) -> Callable[[], Any]:
            sc = scenario.load("observer")
            sc["duration"] = steps * sc["dt"]
            return lambda: scenario.run(sc, controller=controller)
        return make

    def calls(steps: int) -> Callable[[], Any]:
        x, r = (0.0, 0.1, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)

        def go() -> None:
            f = _zero_volts
            for k in range(steps):
                f(k * DT, x, r)
        return go
    return {"run_builtin": (run(None), lambda s: s, 1000, 1 << 40),
            "run_python_controller": (run(_zero_volts), lambda s: s, 1000, 1 << 40),
            "python_calls_f": (calls, lambda s: s, 1000, 1 << 40)}


def _composed_loop_spec() -> Callable[[int], Callable[[], Any]] | str:
    """examples/compose.py's loop on scenario 'observer', from the source tree (not in a wheel)."""
    import importlib.util

    from .fmu import source_root

    try:
        path = source_root() / "examples" / "compose.py"
    except RuntimeError:
        return "composed loop skipped: examples/compose.py is in the source tree, not found here"
    spec = importlib.util.spec_from_file_location("rotpen_docs_compose", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    def make(steps: int) -> Callable[[], Any]:
        from . import scenario

        sc = scenario.load("observer")
        sc["duration"] = steps * sc["dt"]
        return lambda: module.compose(sc)
    return make


def _sweep_specs(threads: int, duration: float, n: int) -> dict[str, Spec]:
    """rotpen.sweep of `n` swing-up cases of `duration` s end to end, and the same cases
    (built once) in one core call; the work is their ticks."""
    from . import scenario
    from .sweeps import Plan, cases, sweep

    sc = scenario.load("swing-up")
    sc["duration"] = duration
    vary = {"swing_up.mu": {"uniform": [40, 80]}, "params.m_p": {"rel_pct": 10}}
    ticks = round(duration / sc["dt"])

    def e2e(n: int) -> Callable[[], Any]:
        return lambda: sweep(sc, vary=vary, n=n, seed=1, progress=False, threads=threads)

    def batch(n: int) -> Callable[[], Any]:
        plan = Plan(sc, vary, n, 1, False)
        work = cases.chunk(plan, np.arange(len(plan)))
        return lambda: cases.run(work, threads)
    return {"e2e": (e2e, lambda n: n * ticks, n, n), "batch": (batch, lambda n: n * ticks, n, n)}


def _fmu_contender(p: Params, seconds: float, log: Callable[[str], None]) -> dict[str, Any] | str:
    try:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        from . import fmu as rfmu
    except Exception as e:
        return f"skipped (fmpy or rotpen.fmu unavailable: {e})"
    try:
        tmp = tempfile.mkdtemp(prefix="rotpen-bench-")
        t0 = time.perf_counter()
        path = rfmu.build(tmp, units=["RotpenPlant"], versions=["2"], quiet=True)[("RotpenPlant", "2")]
        log(f"  (built the plant FMU in {time.perf_counter() - t0:.1f} s)")
        md = read_model_description(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        unz = extract(str(path), os.path.join(tmp, "unz"))
        s = FMU2Slave(guid=md.guid, unzipDirectory=unz, modelIdentifier="RotpenPlant", instanceName="bench")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        states = [vr[n] for n in ("state.theta", "state.alpha", "state.theta_dot", "state.alpha_dot")]
        vin = [vr["V_m"]]
        clock = {"t": 0.0}

        def make(steps):
            us = _ramp(steps).tolist()

            def go():
                t = clock["t"]
                for u in us:
                    s.setReal(vin, [u])
                    s.doStep(t, DT)
                    t += DT
                    s.getReal(states)
                clock["t"] = t
            return go
        r = measure(make, lambda n: n, seconds, 100)
        s.terminate()
        s.freeInstance()
        return r
    except Exception as e:
        return f"skipped (could not build or run the FMU: {type(e).__name__}: {e})"


def _native_fmu_host(log: Callable[[str], None], steps: int = 2_000_000) -> dict[str, Any] | str:
    """Compiles the small C host beside this module and times the plant FMU's own doStep."""
    import shutil
    import subprocess
    from pathlib import Path

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return "skipped (no C compiler)"
    try:
        from fmpy import extract, read_model_description

        from . import fmu as rfmu

        tmp = tempfile.mkdtemp(prefix="rotpen-host-")
        path = rfmu.build(tmp, units=["RotpenPlant"], versions=["2"], quiet=True)[("RotpenPlant", "2")]
        md = read_model_description(str(path))
        vr = next(v.valueReference for v in md.modelVariables if v.name == "V_m")
        unz = Path(extract(str(path), os.path.join(tmp, "unz")))
        lib = unz / "binaries" / "linux64" / "RotpenPlant.so"
        host = Path(tmp) / "host"
        src = Path(__file__).parent / "native" / "fmu_dostep_host.c"
        subprocess.run([cc, "-O2", "-o", str(host), str(src), "-ldl", "-lm"], check=True, capture_output=True)
        best = None
        for _ in range(3):
            out = subprocess.run([str(host), str(lib), md.guid, (unz / "resources").as_uri(), str(steps), str(vr)],
                                 check=True, capture_output=True, text=True)
            ns = float(out.stdout.strip())
            best = ns if best is None else min(best, ns)
        secs = best * 1e-9 * steps
        log(f"  {'fmu_native_dostep':<28} {best:>10.1f} ns per fmi2SetReal + fmi2DoStep")
        return {"size": steps, "work": steps, "seconds": secs, "rate": steps / secs, "cpu_per_wall": 1.0}
    except Exception as e:
        return f"skipped (native FMU host: {type(e).__name__}: {e})"



def cost_row(name: str, cost: float, target: float) -> dict:
    """A target row for a cost found as the difference of two timings (at most `target`). A
    difference at or below zero is the timings' noise (other work on the machine), not a cost:
    it is marked, and neither met nor missed."""
    if not cost > 0:
        return {"name": f"{name} [noise]", "ratio": cost, "target": target, "met": None,
                "noise": "the difference of two timings is not positive: below their noise, not measured"}
    return {"name": name, "ratio": cost, "target": target, "met": cost <= target}


def identify_fits(log: Callable[[str], None] = print) -> dict[str, dict[str, Any]]:
    """One fit of 5 free parameters to three 10 s experiments at 500 Hz (chirp, PRBS, free
    swing of a rig off the paper's set by 20-30 %), with the Jacobian from the Rust forward
    sensitivities and with SciPy's finite differences; each fit timed once (rate: fits/s)."""
    from . import excitation
    from .identify import identify

    true = Params.paper().replace(J_p=0.0012 * 1.3, B_p=0.0005 * 0.7, B_r=0.0015 * 1.25, J_r=0.0020 * 0.8,
                                  k_t=7.68e-3 * 1.1)
    rig = {"counts_per_rev": 4096, "noise_std": 3e-4, "delay": 0.0015}
    exps = [excitation.chirp(10, 0.002, 2.5, 0.2, 4, theta_range=1.5).simulate(true, seed=1, name="chirp", **rig),
            excitation.prbs(10, 0.002, 2.0, 0.08, theta_range=1.5).simulate(true, seed=2, name="prbs", **rig),
            excitation.free_swing(10, 0.002).simulate(true, x0=(0, 0.7, 0, 0), seed=3, name="swing", **rig)]
    free = ["J_p", "B_p", "B_r", "J_r", "k_t"]
    out = {}
    for name, jac in (("identify_sensitivity", "sensitivity"), ("identify_fd", "2-point")):
        t0, c0 = time.perf_counter(), time.process_time()
        fit = identify(exps, Params.paper(), free, jacobian=jac)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        worst = max(abs(fit.values[n] / true[n] - 1) for n in free)
        out[name] = {"size": 1, "work": 1, "seconds": wall, "rate": 1.0 / wall, "cpu_per_wall": cpu / wall,
                     "desc": f"rotpen.identify, 5 parameters, 3 x 10 s at 500 Hz, Jacobian: {jac} "
                             f"({fit.nfev} evaluations, worst error {100 * worst:.2g} %)"}
        log(f"  {name:<28} {wall:>10.2f} s per fit ({fit.nfev} evaluations, {fit.njev} Jacobians)")
    return out


def _ratios(res: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    def rate(k):
        return res[k]["rate"] if k in res else None

    rows = []

    def add(name, num, den, target):
        rows.append(ratio_row(res, name, num, den, target))

    add("Rust plant step vs numba scalar RK4", "rust_plant_run", "numba_rk4_scalar", 1.0)
    add("identify: Rust sensitivities vs SciPy finite differences", "identify_sensitivity", "identify_fd", 5.0)
    add("Plant.step loop vs Rust-internal step (>= 1/2.5)", "plant_step_python_loop", "rust_plant_run", 0.4)
    add("BatchPlant 1 thread vs numba batch 1 thread", "batchplant_t1", "numba_rk4_batch", 3.0)
    add("BatchPlant AVX-512 vs AVX2 kernel, 1 thread", "batchplant_t1", "batchplant_t1_avx2", 1.4)
    add("BatchPlant AVX-512 vs AVX2 kernel, 2 threads", "batchplant_t2", "batchplant_t2_avx2", 1.4)
    for n in STEP_NS:
        for t in (1, 2):
            add(f"BatchPlant.step vs run, N={n}, {t} thread(s)", f"batchplant_step_n{n}_t{t}",
                f"batchplant_n{n}_t{t}_run", 0.9)
        add(f"BatchPlant.step 2 threads vs 1, N={n}", f"batchplant_step_n{n}_t2", f"batchplant_step_n{n}_t1", 1.5)
    add("BatchPlant.step vs run of one step per call", f"batchplant_step_n{BATCH_N}_t1",
        f"batchplant_run1_n{BATCH_N}_t1", 1.0)
    add("BatchPlant 2 threads vs 1 thread", "batchplant_t2", "batchplant_t1", 1.7)
    add("BatchPlant 2 threads vs numba parallel", "batchplant_t2", "numba_rk4_batch_parallel", 3.0)
    add("BatchPlant vs SciPy solve_ivp", "batchplant_t2", "scipy_solve_ivp_rk45", 300.0)
    add("BatchPlant vs python-control", "batchplant_t2", "python_control_ioresp", 1000.0)
    add("Plant.run vs SciPy solve_ivp", "rust_plant_run", "scipy_solve_ivp_rk45", 300.0)
    add("Plant.run vs python-control", "rust_plant_run", "python_control_ioresp", 1000.0)
    add("BatchPlant vs NumPy batch RK4", "batchplant_t2", "numpy_rk4_batch", 1.0)
    add("Plant.run vs pure-Python RK4", "rust_plant_run", "pure_python_rk4", 1.0)
    add("Plant.run vs FMU through fmpy", "rust_plant_run", "fmu_fmpy_fmi2_cs", 1.0)
    if "plant_step_python_loop" in res:
        r = res["plant_step_python_loop"]["rate"]
        rows.append({"name": "Plant.step loop rate (M steps/s, target >= 4)", "ratio": r / 1e6, "target": 4.0,
                     "met": r >= 4e6})
    add("nonlinear observer loop: structural vs KNV placement", "closed_loop_nl_observer",
        "closed_loop_nl_observer_knv", 1.0)
    for t in (1, 2):
        add(f"sweep end to end vs the batch alone, {t} thread(s)", f"sweep_e2e_t{t}", f"sweep_batch_t{t}", 0.9)
    if "sweep_e2e_1tick" in res:
        # Ticks per case are 1 here, so 1 / rate is seconds per case.
        us = 1e6 * (1 / res["sweep_e2e_1tick"]["rate"] - 1 / res["sweep_batch_1tick"]["rate"])
        rows.append(cost_row("sweep: Python's cost per case (us, target <= 20)", us, 20.0))
    if "run_python_controller" in res:
        ns = 1e9 * (1 / res["run_python_controller"]["rate"] - 1 / res["run_builtin"]["rate"]
                    - 1 / res["python_calls_f"]["rate"])
        rows.append(cost_row("run(controller=f): loop cost per tick beyond f (ns, target <= 1000)", ns, 1000.0))
        add("run(controller=f) vs the built-in controller", "run_python_controller", "run_builtin", 0.5)
    if "composed_blocks_loop" in res:
        us = 1e6 / res["composed_blocks_loop"]["rate"]
        rows.append({"name": "composed loop of blocks in Python (us/tick, target <= 10)", "ratio": us,
                     "target": 10.0, "met": us <= 10.0})
    for key, target in (("closed_loop_linear_observer", 2e6), ("closed_loop_nl_observer", 2e6)):
        if key in res:
            r = res[key]["rate"]
            rows.append({"name": f"{key} (M steps/s, target >= {target / 1e6:g})", "ratio": r / 1e6,
                         "target": target / 1e6, "met": r >= target})
    if "fmu_native_dostep" in res:
        ns = 1e9 / res["fmu_native_dostep"]["rate"]
        rows.append({"name": "FMU doStep from a C host (ns, target <= 300)", "ratio": ns, "target": 300.0,
                     "met": ns <= 300.0})
    if "rust_plant_run" in res:
        ns = 1e9 / res["rust_plant_run"]["rate"]
        rows.append({"name": "Rust plant step (ns/step, target ~100)", "ratio": ns, "target": 100.0,
                     "met": ns <= 100.0})
    return rows


_MEMORY_CODE = r"""
import json, numpy as np
from rotpen import _core, Params
def status(key):
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) * 1024 for l in f if l.startswith(key + ":"))
def reset_peak():
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # resets VmHWM to the current RSS
n, steps = 1_000_000, 10
p = Params.paper()
x0 = np.empty((n, 4)); x0[:] = [0.0, 0.1, 0.0, 0.0]
u = np.empty((steps, n)); u[:] = 0.5
rows = np.empty((n, 16)); rows[:] = p.values
out = {"n": n, "steps": steps, "state_bytes": x0.nbytes, "inputs_bytes": u.nbytes, "params_rows_bytes": rows.nbytes}
for key, params in (("shared_params_delta", p), ("per_pendulum_params_delta", rows)):
    reset_peak()
    base = status("VmRSS")
    b = _core.BatchPlant(params, x0, threads=2)
    fin = b.run(u, 1e-3, record=False)
    out[key] = status("VmHWM") - base
    del b, fin
print(json.dumps(out))
"""


def _memory_probe(log: Callable[[str], None]) -> dict[str, Any]:
    """Peak-RSS growth of a fresh process building and running a batch of 1 M pendulums."""
    try:
        r = subprocess.run([sys.executable, "-c", _MEMORY_CODE], capture_output=True, text=True, timeout=120,
                           check=True)
        m = json.loads(r.stdout.strip().splitlines()[-1])
    except Exception as e:
        log(f"memory probe failed: {e}")
        return {"error": str(e)}
    mb = 1 / 2**20
    sb = m["state_bytes"]
    log(f"memory, {m['n']:,} pendulums x {m['steps']} steps (peak RSS growth over the caller's x0 and inputs):")
    d = m["shared_params_delta"]
    log(f"  one Params for all:  {d * mb:8.1f} MiB  (= {d / sb:.2f} x the "
        f"{sb * mb:.1f} MiB state: state, x0 kept for reset(), the returned final state)")
    log(f"  (N, 16) params rows: {m['per_pendulum_params_delta'] * mb:8.1f} MiB  (+ 8 constants per pendulum = "
        f"{m['n'] * 64 * mb:.1f} MiB, vs {m['params_rows_bytes'] * mb:.1f} MiB of parameter rows)")
    return m


def main(argv: Sequence[str] | None = None) -> int:
    """The `rotpen bench` command; returns the exit code."""
    ap = argparse.ArgumentParser(prog="rotpen bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="target time per contender (default 1.0)")
    ap.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    ap.add_argument("--no-fmu", action="store_true", help="skip the FMU (building it runs cargo)")
    ap.add_argument("--no-memory", action="store_true", help="skip the 1 M-pendulum memory probe")
    ap.add_argument("--no-envs", action="store_true", help="skip the gymnasium environments (rotpen.envs)")
    ap.add_argument("--no-identify", action="store_true", help="skip the identification fits (the finite-difference "
                                                                "one takes minutes)")
    ap.add_argument("--sweep-cases", type=int, default=2000, metavar="N",
                    help="cases of the 5-second sweep rows, ten times as many 1-tick cases (default 2000; "
                         "20000, a full swing-up map, takes 10-25 s a call)")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error("--seconds must be > 0")
    if args.sweep_cases < 1:
        ap.error("--sweep-cases must be >= 1")
    t0 = time.perf_counter()
    out = run_benchmarks(args.seconds, fmu=not args.no_fmu, memory=not args.no_memory, envs=not args.no_envs,
                         sweep_cases=args.sweep_cases,
                         log=lambda s: print(s, file=sys.stderr, flush=True), identify=not args.no_identify)
    out["wall_seconds"] = time.perf_counter() - t0
    print(table(out))
    print(f"(bench wall time {out['wall_seconds']:.0f} s)")
    if args.json:
        from .record import write_atomic

        write_atomic(Path(args.json), lambda f: json.dump(out, f, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
