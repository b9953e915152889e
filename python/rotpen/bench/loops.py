"""Whole closed loops: the Rust loop (`rotpen_core` run_loop) with the linear and the nonlinear
observer, `rotpen.run` with a Python controller in the loop against the built-in one, the
loop written in Python over `rotpen.blocks` (examples/compose.py), and sweeps end to end
against the batch alone. Rates in control ticks per second."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .. import _core
from .targets import DT
from .timing import Results, Spec, measure, measure_group


def run(out: Results, seconds: float, sweep_cases: int) -> None:
    """Times the closed-loop, Python-in-the-loop and sweep contenders into `out`."""
    log = out.log
    log("whole closed loop in Rust (control steps/s)")
    out.record("closed_loop_linear_observer", "scenario 'observer' (linear observer, noise, tracking), one run_loop "
               "call", measure(_rust_loop("linear"), lambda s: s, seconds, 1000))
    timed = measure_group({"structural": (_rust_loop("nonlinear", "structural"), lambda s: s, 1000, 1 << 40),
                           "knv": (_rust_loop("nonlinear", "knv"), lambda s: s, 1000, 1 << 40)}, seconds)
    out.record("closed_loop_nl_observer", "the same with the nonlinear observer, its gain placed per step in closed "
               "form (placement = 'structural', the default)", timed["structural"])
    out.record("closed_loop_nl_observer_knv", "the same, the gain placed per step by KNV (placement = 'knv'; timed "
               "alternating with the row above)", timed["knv"])

    log("Python in the loop (control ticks/s, scenario 'observer')")
    timed = measure_group(_python_loop_specs(), seconds)
    for key, desc in (("run_builtin", "rotpen.run('observer'): the whole run (loop, metrics, Run), built-in K"),
                      ("run_python_controller", "rotpen.run('observer', controller=f), f(t, x, r) returning 0.0"),
                      ("python_calls_f", "f(t, x, r) alone, called once per tick from a Python for-loop")):
        out.record(key, desc + " (the three timed alternating)", timed[key])
    composed = _composed_loop_spec()
    if isinstance(composed, str):
        out.note("composed_loop", composed)
    else:
        out.record("composed_blocks_loop", "examples/compose.py: the loop written in Python over rotpen.blocks and "
                   "Plant", measure(composed, lambda s: s, seconds, 1000))

    log(f"sweeps: {sweep_cases:,} swing-up cases of 5 s end to end against the batch alone and the scalar path "
        "(closed-loop ticks/s)")
    for threads in (1, 2):
        timed = measure_group(_sweep_specs(threads, 5.0, sweep_cases, scalar=True), seconds)
        out.record(f"sweep_e2e_t{threads}", f"rotpen.sweep('swing-up', {sweep_cases:,} cases of 5 s, mu and m_p "
                   f"drawn), {threads} thread(s), end to end: plan, chunks, core calls, DataFrame (the lane-wise "
                   "loop)", timed["e2e"])
        out.record(f"sweep_batch_t{threads}", f"the same cases in one _core.run_sweep call, {threads} thread(s) "
                   "(the three rows timed alternating)", timed["batch"])
        out.record(f"sweep_e2e_scalar_t{threads}", "rotpen.sweep of the same cases, kernel='scalar' (the scalar "
                   "loop, one case at a time)", timed["e2e_scalar"])
    tiny = 10 * sweep_cases
    timed = measure_group(_sweep_specs(2, 0.001, tiny), seconds)
    out.record("sweep_e2e_1tick", f"rotpen.sweep of {tiny:,} 1-tick cases end to end, 2 threads (the Python side's "
               "share)", timed["e2e"])
    out.record("sweep_batch_1tick", "the same 1-tick cases in one _core.run_sweep call, 2 threads", timed["batch"])


def _rust_loop(estimator: str, placement: str | None = None) -> Callable[[int], Callable[[], Any]]:
    """Scenario 'observer' with this estimator as one Rust run_loop call of `steps` ticks."""
    from .. import scenario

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
    from .. import scenario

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

    from ..fmu import source_root

    try:
        path = source_root() / "examples" / "compose.py"
    except RuntimeError:
        return "composed loop skipped: examples/compose.py is in the source tree, not found here"
    spec = importlib.util.spec_from_file_location("rotpen_docs_compose", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    def make(steps: int) -> Callable[[], Any]:
        from .. import scenario

        sc = scenario.load("observer")
        sc["duration"] = steps * sc["dt"]
        return lambda: module.compose(sc)
    return make


def _sweep_specs(threads: int, duration: float, n: int, scalar: bool = False) -> dict[str, Spec]:
    """rotpen.sweep of `n` swing-up cases of `duration` s end to end, the same cases (built
    once) in one core call, and with `scalar` the sweep end to end on the scalar loop
    (kernel="scalar"); the work is their ticks."""
    from .. import scenario
    from ..sweeps import Plan, cases, sweep

    sc = scenario.load("swing-up")
    sc["duration"] = duration
    vary = {"swing_up.mu": {"uniform": [40, 80]}, "params.m_p": {"rel_pct": 10}}
    ticks = _core.control_steps(duration, sc["dt"])

    def e2e(kernel: str | None) -> Callable[[int], Callable[[], Any]]:
        return lambda n: lambda: sweep(sc, vary=vary, n=n, seed=1, progress=False, threads=threads, kernel=kernel)

    def batch(n: int) -> Callable[[], Any]:
        plan = Plan(sc, vary, n, 1, False)
        work = cases.chunk(plan, np.arange(len(plan)))
        return lambda: cases.run(work, threads)
    specs: dict[str, Spec] = {"e2e": (e2e(None), lambda n: n * ticks, n, n),
                              "batch": (batch, lambda n: n * ticks, n, n)}
    if scalar:
        specs["e2e_scalar"] = (e2e("scalar"), lambda n: n * ticks, n, n)
    return specs
