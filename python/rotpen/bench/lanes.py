"""`rotpen bench` rows of the closed loop in SIMD lanes (packs of cases ticked together in the
core) against the scalar loop (one case at a time): per core for the 'observer' and
'swing-up' scenarios and the nonlinear observer, and a swing-up sweep end to end through
`rotpen.sweep`, on one and two threads, on the default kernel and on AVX2 where the default is
wider. Every ratio compares contenders timed alternating in the same run."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .. import _core
from .timing import Spec, measure_group, ratio_row

# Cases per core call of the per-core rows at least (sized up to the time budget): one pack of
# the widest kernel; each case runs 5 s.
LOOP_CASES = 24
LOOP_SECONDS = 5.0


def _loop_specs(scenario_name: str, estimator: str | None, kernels: list[str | None]) -> dict[str, Spec]:
    """`_core.run_sweep` of N cases of a scenario (each its own noise seed) on one thread,
    one contender per kernel ("scalar": the scalar loop); the work is their ticks."""
    from .. import scenario

    sc = scenario.load(scenario_name)
    sc["duration"] = LOOP_SECONDS
    if estimator is not None:
        sc["estimator"]["kind"] = estimator
    params, design = scenario.models(sc)
    base = scenario.loop_part(sc)
    ticks = round(sc["duration"] / sc["dt"])
    prow = np.asarray(params.values, dtype=float)
    drow = np.asarray(design.values, dtype=float)

    def make(kernel: str | None) -> Callable[[int], Callable[[], Any]]:
        def sized(n: int) -> Callable[[], Any]:
            rows = np.tile(prow, (n, 1))
            seeds = {"sensor.seed": np.arange(1, n + 1, dtype=float)}
            return lambda: _core.run_sweep(base, rows, drow, seeds, 1, kernel)
        return sized

    return {str(k): (make(k), lambda n: n * ticks, LOOP_CASES, 1 << 20) for k in kernels}


def _sweep_specs(threads: int, n: int, kernels: list[str | None]) -> dict[str, Spec]:
    """rotpen.sweep of `n` swing-up cases of 5 s end to end, one contender per kernel
    ("scalar": the scalar path), and the same cases (built once) in one core call on the
    default kernel (the lane loop alone: "batch"); the work is their ticks."""
    from .. import scenario
    from ..sweeps import Plan, cases, sweep

    sc = scenario.load("swing-up")
    sc["duration"] = 5.0
    vary = {"swing_up.mu": {"uniform": [40, 80]}, "params.m_p": {"rel_pct": 10}}
    ticks = round(sc["duration"] / sc["dt"])

    def e2e(kernel: str | None) -> Callable[[int], Callable[[], Any]]:
        return lambda n: lambda: sweep(sc, vary=vary, n=n, seed=1, progress=False, threads=threads, kernel=kernel)

    def batch(n: int) -> Callable[[], Any]:
        plan = Plan(sc, vary, n, 1, False)
        work = cases.chunk(plan, np.arange(len(plan)))
        return lambda: cases.run(work, threads)
    specs: dict[str, Spec] = {f"e2e_{k}": (e2e(k), lambda n: n * ticks, n, n) for k in kernels}
    specs["batch"] = (batch, lambda n: n * ticks, n, n)
    return specs


def run(seconds: float, sweep_cases: int, log: Callable[[str], None] = print) -> tuple[dict, list]:
    """The lane rows: (results by key, ratio rows)."""
    res: dict[str, dict[str, Any]] = {}
    ratios: list[dict[str, Any]] = []
    kernels = _core.batch_kernels()
    default = kernels[0]
    alt = ["avx2"] if default != "avx2" and "avx2" in kernels else []
    log(f"closed loop in lanes ({default} kernel) vs the scalar loop, 1 thread (ticks/s)")
    for key, name, est, target in (("observer", "observer", None, 8.0), ("swing_up", "swing-up", None, 8.0),
                                   ("nl_observer", "observer", "nonlinear", 5.0)):
        timed = measure_group(_loop_specs(name, est, [None, "scalar", *alt]), seconds)
        what = f"scenario '{name}'" + (f" with the {est} observer" if est else "")
        res[f"lanes_{key}"] = {**timed["None"], "desc": f"{what}, cases of {LOOP_SECONDS:g} s (own noise "
                               "seeds) in lanes, one _core.run_sweep call, 1 thread"}
        res[f"scalar_{key}"] = {**timed["scalar"], "desc": "the same cases on the scalar loop (timed alternating)"}
        ratios.append(ratio_row(res, f"closed loop '{key}' in lanes vs scalar, 1 thread", f"lanes_{key}",
                                f"scalar_{key}", target))
        for k in alt:
            res[f"lanes_{key}_{k}"] = {**timed[k], "desc": f"the same cases in lanes, kernel '{k}'"}
            ratios.append(ratio_row(res, f"closed loop '{key}' in lanes ({k}) vs scalar, 1 thread",
                                    f"lanes_{key}_{k}", f"scalar_{key}", target))
    log(f"sweeps: {sweep_cases:,} swing-up cases of 5 s, lanes vs the scalar path (ticks/s)")
    for threads in (1, 2):
        timed = measure_group(_sweep_specs(threads, sweep_cases, [None, "scalar", *alt]), seconds)
        t = f"t{threads}"
        res[f"lanes_sweep_e2e_{t}"] = {**timed["e2e_None"], "desc": f"rotpen.sweep, {sweep_cases:,} swing-up cases "
                                       f"of 5 s (mu and m_p drawn), {threads} thread(s), lanes ({default})"}
        res[f"lanes_sweep_batch_{t}"] = {**timed["batch"], "desc": "the same cases in one _core.run_sweep call "
                                         "(the lane loop alone, timed alternating)"}
        res[f"scalar_sweep_e2e_{t}"] = {**timed["e2e_scalar"], "desc": "rotpen.sweep of the same cases, "
                                        "kernel='scalar' (the scalar path)"}
        ratios.append(ratio_row(res, f"sweep end to end, lanes vs scalar path, {threads} thread(s)",
                                f"lanes_sweep_e2e_{t}", f"scalar_sweep_e2e_{t}", 5.0))
        ratios.append(ratio_row(res, f"sweep end to end vs the lane loop alone, {threads} thread(s)",
                                f"lanes_sweep_e2e_{t}", f"lanes_sweep_batch_{t}", 0.9))
        for k in alt:
            res[f"lanes_sweep_e2e_{t}_{k}"] = {**timed[f"e2e_{k}"], "desc": f"the same, kernel '{k}'"}
            ratios.append(ratio_row(res, f"sweep end to end, lanes ({k}) vs scalar path, {threads} thread(s)",
                                    f"lanes_sweep_e2e_{t}_{k}", f"scalar_sweep_e2e_{t}", 5.0))
    ratios.append(ratio_row(res, "sweep end to end in lanes, 2 threads vs 1", "lanes_sweep_e2e_t2",
                            "lanes_sweep_e2e_t1", 1.7))
    return res, ratios
