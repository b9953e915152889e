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

One module per contender family: `plant` (one pendulum against numba, pure Python, SciPy,
python-control), `batch`, `loops` (closed loops, Python in the loop, sweeps), `fmu`, `envs`
(against gymnasium's), `identify`, `memory`; the Python statement of the dynamics they race
in `dynamics`, the targets in `targets`, the timing in `timing`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..params import Params
from . import batch, lanes, loops, plant
from . import fmu as fmu_units
from .dynamics import constants, numba_kernels
from .targets import BATCH_N, TARGETS, rows
from .timing import Results, cost_row, machine, table

__all__ = ["constants", "cost_row", "main", "run_benchmarks"]


def run_benchmarks(seconds: float = 1.0, fmu: bool = True, memory: bool = True, envs: bool = True,
                   sweep_cases: int = 2000, log: Callable[[str], None] = print,
                   identify: bool = True) -> dict[str, Any]:
    """Runs every available contender; returns {"results": {name: {...}}, "ratios": [...], ...}."""
    out = Results(log)
    log("single pendulum (steps/s)")
    nb = numba_kernels()
    if nb is None:
        out.note("numba", "numba not installed (pip install 'rotpen[numba]'): numba contenders skipped", log=True)
    plant.run(out, seconds, nb)
    if fmu:
        r = fmu_units.fmpy_row(Params.paper(), seconds, log)
        if isinstance(r, str):
            out.note("fmu", r)
            log("  fmu: " + r)
        else:
            out.record("fmu_fmpy_fmi2_cs", "RotpenPlant FMI 2.0 co-simulation FMU stepped through fmpy's FMU2Slave", r)
    loops.run(out, seconds, sweep_cases)
    lanes.run(out, seconds)
    if fmu:
        r = fmu_units.native_row(log)
        if isinstance(r, str):
            out.note("fmu_native", r)
        else:
            out.record("fmu_native_dostep", "RotpenPlant FMI 2.0 fmi2SetReal + fmi2DoStep (1 ms, RK4) from a C host", r)
    log(f"batch of {BATCH_N} pendulums x steps (pendulum-steps/s)")
    batch.run(out, seconds, nb)
    if identify and seconds >= 0.5:
        from .identify import identify_fits

        log("identification (fits/s)")
        out.rows.update(identify_fits(log))
    elif identify:
        # Each fit is one fixed workload (the finite-difference one takes minutes): not for a
        # smoke budget.
        out.note("identify", "identification fits skipped (--seconds below 0.5)", log=True)
    ratios = rows(TARGETS, out.rows)
    if envs:
        try:
            from . import envs as env_bench
        except ImportError as e:
            out.note("envs", f"environments skipped ({e})")
        else:
            r = env_bench.run(seconds, log)
            out.rows.update(r["results"])
            ratios += r["ratios"]
            out.notes.update(r["notes"])
    result: dict[str, Any] = {"results": out.rows, "notes": out.notes, "ratios": ratios, "machine": machine()}
    if memory:
        from .memory import probe

        result["memory"] = probe(log)
    return result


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
        from ..record import write_atomic

        write_atomic(Path(args.json), lambda f: json.dump(out, f, indent=2))
    return 0
