"""Identification: one fit of 5 parameters with the Jacobian from the Rust forward
sensitivities against the same fit with SciPy's finite differences. Rates in fits per second."""

from __future__ import annotations

import time
from typing import Any, Callable

from ..params import Params


def identify_fits(log: Callable[[str], None] = print) -> dict[str, dict[str, Any]]:
    """One fit of 5 free parameters to three 10 s experiments at 500 Hz (chirp, PRBS, free
    swing of a rig off the paper's set by 20-30 %), with the Jacobian from the Rust forward
    sensitivities and with SciPy's finite differences; each fit timed once (rate: fits/s)."""
    from .. import excitation
    from ..identify import identify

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
