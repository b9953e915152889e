"""`rotpen bench` rows of the closed loop in SIMD lanes (packs of cases ticked together in the
core) against the scalar loop (one case at a time), per core, for the 'observer' and
'swing-up' scenarios and the nonlinear observer: on the default kernel, and on AVX2 too where
the default is wider; and the same cases' plants alone in a BatchPlant, the floor of a tick in
lanes. The sweep end to end on the lanes and on the scalar path is in `loops`;
the targets of both are in `targets`. Each ratio compares contenders timed alternating."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .. import _core
from .timing import Results, Spec, measure_group

# Cases per core call of the per-core rows at least (sized up to the time budget): one pack of
# the widest kernel; each case runs 5 s.
LOOP_CASES = 24
LOOP_SECONDS = 5.0
#: The per-core rows: (key, scenario, estimator or None for the scenario's own).
LOOPS = (("observer", "observer", None), ("swing_up", "swing-up", None), ("nl_observer", "observer", "nonlinear"))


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
    ticks = _core.control_steps(sc["duration"], sc["dt"])
    prow = np.asarray(params.values, dtype=float)
    drow = np.asarray(design.values, dtype=float)

    def make(kernel: str | None) -> Callable[[int], Callable[[], Any]]:
        def sized(n: int) -> Callable[[], Any]:
            rows = np.tile(prow, (n, 1))
            seeds = {"sensor.seed": np.arange(1, n + 1, dtype=float)}
            return lambda: _core.run_sweep(base, rows, drow, seeds, 1, kernel)
        return sized

    def plant(n: int) -> Callable[[], Any]:
        # The same plants and ticks with the input held at 0: what the loop in lanes costs at
        # least (its plant step), the ceiling of its ratio to the scalar loop.
        b = _core.BatchPlant(np.tile(prow, (n, 1)), np.tile(np.asarray(sc["plant"]["x0"], float), (n, 1)),
                             substeps=sc["plant"]["substeps"], threads=1)
        u = np.zeros((ticks, n))
        return lambda: (b.reset(), b.run(u, sc["dt"], record=False))

    specs = {str(k): (make(k), lambda n: n * ticks, LOOP_CASES, 1 << 20) for k in kernels}
    specs["plant"] = (plant, lambda n: n * ticks, LOOP_CASES, 1 << 20)
    return specs


def run(out: Results, seconds: float) -> None:
    """Times the per-core lane rows into `out`: lanes_KEY (default kernel), lanes_KEY_avx2
    (where AVX2 is not the default) and scalar_KEY."""
    kernels = _core.batch_kernels()
    default = kernels[0]
    alt = ["avx2"] if default != "avx2" and "avx2" in kernels else []
    out.log(f"closed loop in lanes ({default} kernel) vs the scalar loop, 1 thread (ticks/s)")
    for key, name, est in LOOPS:
        timed = measure_group(_loop_specs(name, est, [None, "scalar", *alt]), seconds)
        what = f"scenario '{name}'" + (f" with the {est} observer" if est else "")
        out.record(f"lanes_{key}", f"{what}, cases of {LOOP_SECONDS:g} s (own noise seeds) in lanes, one "
                   "_core.run_sweep call, 1 thread", timed["None"])
        out.record(f"scalar_{key}", "the same cases on the scalar loop (timed alternating)", timed["scalar"])
        out.record(f"lanes_plant_{key}", "their plants alone in a BatchPlant, the same ticks and substeps, "
                   "1 thread (the lanes' floor)", timed["plant"])
        for k in alt:
            out.record(f"lanes_{key}_{k}", f"the same cases in lanes, kernel '{k}'", timed[k])
