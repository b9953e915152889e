"""What `rotpen bench` must show: every target of the docs and the issues as one table of data,
in the order of the printed report, and the sizes the contenders' names carry.

A target of kind "ratio" is met when rate(num) / rate(den) >= target; "rate" when
rate(num) / scale >= target (scale 1e6: M steps/s); "time" when scale / rate(num) <= target
(ns or us per step); "cost" when scale * (1 / rate(num) - 1 / rate(d) for each d of den) <= target (a
difference of timings, at or below zero marked as noise). A ratio row is shown with n/a when
a side was not measured, unless it ``requires`` contenders (then only when they were); the
other kinds only when num was.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .timing import cost_row, ratio_row

#: The control period of the plant contenders, s.
DT = 1e-3
#: Pendulums of the batch rows, and the steps a batch call is capped at.
BATCH_N = 4096
BATCH_STEPS = 1000
#: Batch sizes of the one-step-per-call rows (BatchPlant.step against run).
STEP_NS = (1024, 4096)
#: Envs of the native vector-env rows, of gymnasium's SyncVectorEnv and AsyncVectorEnv rows.
VECTOR_N = 4096
SYNC_N = 16
ASYNC_N = 2


@dataclass(frozen=True)
class Target:
    """One row of the report's target table (see the module docs for the kinds)."""

    name: str
    kind: str
    num: str
    target: float
    den: tuple[str, ...] = ()
    scale: float = 1.0
    requires: tuple[str, ...] = ()

    def row(self, res: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
        """The report row of this target over the measured rows `res` (None: not shown)."""
        if self.kind == "ratio":
            if not all(k in res for k in self.requires):
                return None
            return ratio_row(res, self.name, self.num, self.den[0], self.target)
        if self.num not in res:
            return None
        rate = res[self.num]["rate"]
        if self.kind == "rate":
            v = rate / self.scale
            return {"name": self.name, "ratio": v, "target": self.target, "met": v >= self.target}
        if self.kind == "time":
            v = self.scale / rate
            return {"name": self.name, "ratio": v, "target": self.target, "met": v <= self.target}
        per_item = 1 / rate
        for d in self.den:
            per_item -= 1 / res[d]["rate"]
        return cost_row(self.name, self.scale * per_item, self.target)


def _ratio(name: str, num: str, den: str, target: float, requires: tuple[str, ...] = ()) -> Target:
    return Target(name, "ratio", num, target, (den,), requires=requires)


def _batch_steps() -> list[Target]:
    rows = []
    for n in STEP_NS:
        for t in (1, 2):
            rows.append(_ratio(f"BatchPlant.step vs run, N={n}, {t} thread(s)", f"batchplant_step_n{n}_t{t}",
                               f"batchplant_n{n}_t{t}_run", 0.9))
        rows.append(_ratio(f"BatchPlant.step 2 threads vs 1, N={n}", f"batchplant_step_n{n}_t2",
                           f"batchplant_step_n{n}_t1", 1.5))
    return rows


#: The targets of the plant, batch, loop, sweep, FMU and identification rows.
TARGETS: list[Target] = [
    _ratio("Rust plant step vs numba scalar RK4", "rust_plant_run", "numba_rk4_scalar", 1.0),
    _ratio("identify: Rust sensitivities vs SciPy finite differences", "identify_sensitivity", "identify_fd", 5.0),
    _ratio("Plant.step loop vs Rust-internal step (>= 1/2.5)", "plant_step_python_loop", "rust_plant_run", 0.4),
    _ratio("BatchPlant 1 thread vs numba batch 1 thread", "batchplant_t1", "numba_rk4_batch", 3.0),
    _ratio("BatchPlant AVX-512 vs AVX2 kernel, 1 thread", "batchplant_t1", "batchplant_t1_avx2", 1.4),
    _ratio("BatchPlant AVX-512 vs AVX2 kernel, 2 threads", "batchplant_t2", "batchplant_t2_avx2", 1.4),
    *_batch_steps(),
    _ratio("BatchPlant.step vs run of one step per call", f"batchplant_step_n{BATCH_N}_t1",
           f"batchplant_run1_n{BATCH_N}_t1", 1.0),
    _ratio("BatchPlant 2 threads vs 1 thread", "batchplant_t2", "batchplant_t1", 1.7),
    _ratio("BatchPlant 2 threads vs numba parallel", "batchplant_t2", "numba_rk4_batch_parallel", 3.0),
    _ratio("BatchPlant vs SciPy solve_ivp", "batchplant_t2", "scipy_solve_ivp_rk45", 300.0),
    _ratio("BatchPlant vs python-control", "batchplant_t2", "python_control_ioresp", 1000.0),
    _ratio("Plant.run vs SciPy solve_ivp", "rust_plant_run", "scipy_solve_ivp_rk45", 300.0),
    _ratio("Plant.run vs python-control", "rust_plant_run", "python_control_ioresp", 1000.0),
    _ratio("BatchPlant vs NumPy batch RK4", "batchplant_t2", "numpy_rk4_batch", 1.0),
    _ratio("Plant.run vs pure-Python RK4", "rust_plant_run", "pure_python_rk4", 1.0),
    _ratio("Plant.run vs FMU through fmpy", "rust_plant_run", "fmu_fmpy_fmi2_cs", 1.0),
    Target("Plant.step loop rate (M steps/s, target >= 4)", "rate", "plant_step_python_loop", 4.0, scale=1e6),
    _ratio("nonlinear observer loop: structural vs KNV placement", "closed_loop_nl_observer",
           "closed_loop_nl_observer_knv", 1.0),
    *[_ratio(f"sweep end to end vs the batch alone, {t} thread(s)", f"sweep_e2e_t{t}", f"sweep_batch_t{t}", 0.9)
      for t in (1, 2)],
    # The closed loop in SIMD lanes (issue 24): per core, and sweeps end to end against the scalar path.
    *[_ratio(f"closed loop '{key}' in lanes{kind} vs scalar, 1 thread", f"lanes_{key}{suffix}", f"scalar_{key}",
             target, (f"lanes_{key}{suffix}",))
      for key, target in (("observer", 8.0), ("swing_up", 8.0), ("nl_observer", 5.0))
      for kind, suffix in (("", ""), (" (avx2)", "_avx2"))],
    # What no loop in lanes can beat: its plants' step alone (the BatchPlant) against the scalar loop.
    *[_ratio(f"ceiling: the plants of '{key}' alone in lanes vs the scalar loop", f"lanes_plant_{key}",
             f"scalar_{key}", target, (f"lanes_plant_{key}",))
      for key, target in (("observer", 8.0), ("swing_up", 8.0), ("nl_observer", 5.0))],
    *[_ratio(f"sweep end to end, lanes vs scalar path, {t} thread(s)", f"sweep_e2e_t{t}", f"sweep_e2e_scalar_t{t}",
             5.0, (f"sweep_e2e_scalar_t{t}",)) for t in (1, 2)],
    _ratio("sweep end to end, 2 threads vs 1", "sweep_e2e_t2", "sweep_e2e_t1", 1.7),
    # Ticks per case are 1 here, so 1 / rate is seconds per case.
    Target("sweep: Python's cost per case (us, target <= 20)", "cost", "sweep_e2e_1tick", 20.0,
           ("sweep_batch_1tick",), 1e6),
    Target("run(controller=f): loop cost per tick beyond f (ns, target <= 1000)", "cost", "run_python_controller",
           1000.0, ("run_builtin", "python_calls_f"), 1e9),
    _ratio("run(controller=f) vs the built-in controller", "run_python_controller", "run_builtin", 0.5,
           ("run_python_controller",)),
    Target("composed loop of blocks in Python (us/tick, target <= 10)", "time", "composed_blocks_loop", 10.0,
           scale=1e6),
    *[Target(f"{key} (M steps/s, target >= 2)", "rate", key, 2.0, scale=1e6)
      for key in ("closed_loop_linear_observer", "closed_loop_nl_observer")],
    Target("FMU doStep from a C host (ns, target <= 300)", "time", "fmu_native_dostep", 300.0, scale=1e9),
    Target("Rust plant step (ns/step, target ~100)", "time", "rust_plant_run", 100.0, scale=1e9),
]

_VEC, _VEC1 = f"rotpen_vector_n{VECTOR_N}_t2", f"rotpen_vector_n{VECTOR_N}_t1"

#: The targets of the environment rows (`rotpen.bench.envs`).
ENV_TARGETS: list[Target] = [
    Target(f"vector env N={VECTOR_N}, 2 threads, with noise (M env-steps/s)", "rate", f"{_VEC}_noisy", 20.0,
           scale=1e6),
    _ratio("vector env vs SyncVectorEnv of the single env", _VEC, f"rotpen_sync_n{SYNC_N}", 50.0),
    _ratio("vector env 2 threads vs 1 thread", _VEC, _VEC1, 1.5),
    _ratio("vector env vs Pendulum-v1 SyncVectorEnv", _VEC, f"pendulum_v1_sync_n{SYNC_N}", 50.0),
    _ratio("single env vs Pendulum-v1 single env", "rotpen_single", "pendulum_v1_single", 1.0),
    _ratio("SyncVectorEnv: rotpen vs Pendulum-v1", f"rotpen_sync_n{SYNC_N}", f"pendulum_v1_sync_n{SYNC_N}", 1.0),
    _ratio("SB3 adapter vs the native vector env (same-step autoreset)", f"rotpen_sb3_n{VECTOR_N}_t2",
           f"rotpen_vector_n{VECTOR_N}_t2_same_step", 0.8, (f"rotpen_sb3_n{VECTOR_N}_t2",)),
    _ratio("render: env vs the matplotlib Scene it replaced", "rotpen_render", "rotpen_render_scene", 5.0,
           ("rotpen_render",)),
    # The Scene drew a frame in 23.7 ms and Pendulum-v1 in 3.0 ms (issue 22): 5x faster than
    # the Scene is 0.63 of Pendulum-v1's rate.
    _ratio("render: env vs Pendulum-v1", "rotpen_render", "pendulum_v1_render", 0.63,
           ("rotpen_render", "pendulum_v1_render")),
]


def rows(targets: list[Target], res: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The report rows of `targets` over the measured rows `res`."""
    return [r for r in (t.row(res) for t in targets) if r is not None]
