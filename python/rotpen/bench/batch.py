"""Many pendulums: `rotpen.BatchPlant` (its kernels, 1 and 2 threads, recorded or not, one step
per call) against numba (1 thread and parallel) and NumPy on the same batch of 4096
pendulums, RK4 at dt = 1 ms. Rates in pendulum-steps per second."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _core
from ..params import Params
from .dynamics import constants, np_rk4_batch
from .plant import ramp
from .targets import BATCH_N, BATCH_STEPS, DT, STEP_NS
from .timing import Results, measure, measure_group


def run(out: Results, seconds: float, nb: dict[str, Any] | None) -> None:
    """Times the batch contenders into `out` (`nb`: the numba kernels, or None)."""
    p = Params.paper()
    c = constants(p)
    rng = np.random.default_rng(0)
    x0 = np.zeros((BATCH_N, 4))
    x0[:, 1] = rng.uniform(-0.5, 0.5, BATCH_N) + np.pi * (rng.random(BATCH_N) < 0.5)
    prow = np.array([p.values] * BATCH_N)
    C = np.array([c] * BATCH_N)

    kernels = _core.batch_kernels()
    default = kernels[0]

    def bp(threads, exact=False, kernel=None, n=BATCH_N):
        def make(steps):
            U = ramp(steps, n)
            b = _core.BatchPlant(prow[:n], x0[:n], substeps=1, threads=threads, exact=exact, kernel=kernel)
            return lambda: (b.reset(), b.run(U, DT, record=False))
        return make

    for threads in (1, 2):
        group = {f"batchplant_t{threads}": (bp(threads), lambda s: s * BATCH_N, 10, BATCH_STEPS)}
        if default != "avx2" and "avx2" in kernels:
            group[f"batchplant_t{threads}_avx2"] = (bp(threads, kernel="avx2"), lambda s: s * BATCH_N, 10,
                                                    BATCH_STEPS)
        timed = measure_group(group, seconds)
        out.record(f"batchplant_t{threads}", f"rotpen.BatchPlant ({default} kernel), {threads} thread(s), "
                   "record=False", timed[f"batchplant_t{threads}"])
        if f"batchplant_t{threads}_avx2" in timed:
            out.record(f"batchplant_t{threads}_avx2", f"rotpen.BatchPlant kernel='avx2', {threads} thread(s), "
                       "record=False (timed alternating with the row above)", timed[f"batchplant_t{threads}_avx2"])

    def recorded(steps):
        U = ramp(steps, BATCH_N)
        b = _core.BatchPlant(prow, x0, substeps=1, threads=2)
        return lambda: (b.reset(), b.run(U, DT))

    out.record("batchplant_t2_record", "rotpen.BatchPlant, 2 threads, record=True (steps, N, 4)",
               measure(recorded, lambda s: s * BATCH_N, seconds, 10, cap=BATCH_STEPS))
    out.record("batchplant_t1_exact", "rotpen.BatchPlant exact=True (the fastest kernel), 1 thread",
               measure(bp(1, True), lambda s: s * BATCH_N, seconds, 10, cap=BATCH_STEPS))

    # One step per call from a Python loop, against run over many steps (the same pendulums),
    # timed alternately; and against run called with one step per call.
    def run1_loop(steps, n):
        U = ramp(steps, n)[:, None, :].copy()
        b = _core.BatchPlant(prow[:n], x0[:n], substeps=1, threads=1)

        def go():
            b.reset()
            for u in U:
                b.run(u, DT, record=False)
        return go

    for n in STEP_NS:
        for threads in (1, 2):
            def step_loop(steps, n=n, threads=threads):
                U = ramp(steps, n)
                b = _core.BatchPlant(prow[:n], x0[:n], substeps=1, threads=threads)
                state = np.empty((n, 4))

                def go():
                    b.reset()
                    step = b.step
                    for u in U:
                        step(u, DT, state)
                return go
            run_name = f"batchplant_n{n}_t{threads}_run"
            group = {run_name: (bp(threads, n=n), lambda s, n=n: s * n, 10, BATCH_STEPS),
                     "step": (step_loop, lambda s, n=n: s * n, 10, BATCH_STEPS)}
            if (n, threads) == (BATCH_N, 1):
                group["run1"] = (lambda s: run1_loop(s, BATCH_N), lambda s: s * BATCH_N, 10, BATCH_STEPS)
            timed = measure_group(group, seconds)
            out.record(run_name, f"rotpen.BatchPlant N={n}, {threads} thread(s), run (many steps), record=False",
                       timed[run_name])
            out.record(f"batchplant_step_n{n}_t{threads}", f"BatchPlant.step(u, dt, out) N={n}, {threads} "
                       "thread(s), a Python loop of one-step calls (timed alternating with the row above)",
                       timed["step"])
            if "run1" in timed:
                out.record(f"batchplant_run1_n{n}_t1", f"BatchPlant.run of one step per call, N={n}, 1 thread",
                           timed["run1"])

    if nb is not None:
        for name, key in (("numba_rk4_batch", "batch"), ("numba_rk4_batch_parallel", "batch_par")):
            def make(steps, key=key):
                U = ramp(steps, BATCH_N)
                X = x0.copy()
                return lambda: nb[key](C, X, U, DT)
            desc = "numba njit batch RK4, 1 thread" if key == "batch" else "numba parallel=True prange, all cores"
            out.record(name, desc, measure(make, lambda s: s * BATCH_N, seconds, 10, cap=BATCH_STEPS))

    def np_batch(steps):
        U = ramp(steps, BATCH_N)
        cols = [np.full(BATCH_N, v) for v in c]
        return lambda: np_rk4_batch(cols, x0.T.copy(), U, DT)

    out.record("numpy_rk4_batch", "NumPy-vectorized RK4 over the batch",
               measure(np_batch, lambda s: s * BATCH_N, seconds, 2, cap=BATCH_STEPS))
