"""Monte Carlo and design sweeps: many closed-loop runs of one scenario with some fields
varied, built and run in bulk by the Rust core (its thread pool, GIL released) on this
machine or on a Dask cluster. `rotpen.sweep` is `sweep` below.

>>> df = rotpen.sweep("tracking-noise", vary={"params.m_p": {"rel_pct": 10}}, n=100, seed=1)
>>> df["success"].mean()

Every case is the base scenario with the case's values, and its row holds exactly the metrics
`rotpen.run` gives for that case's scenario (`Plan.scenario_of`). By default the gains are
designed on the *nominal* model (the base scenario's design parameters) and held while each
case's plant differs: the robustness question. With ``redesign=True`` every case designs on its
own plant.

Varying a field (``vary={FIELD: SPEC}``): FIELD is ``params.NAME`` or a loop field of the
schema (``swing_up.mu``, ``controller.K``, ``estimator.poles``, ``sensor.noise_std``,
``sensor.seed``, ``plant.x0``, ``duration``, ...), one element of a vector as ``plant.x0[1]``,
a field in rad also in degrees (``swing_up.catch_angle_deg``). SPEC is a grid, a distribution
or a fixed value (`rotpen.distributions`); cases are the cartesian product of the grids, each
repeated ``n`` times, with every distribution drawn per case up front from ``seed``. A scalar
grid value on a vector field is broadcast (``"sensor.noise_std": [0, 2e-3]``). Indices count
from 0; the FMUs' variables count from 1 as Modelica's do (``K[1]`` is ``controller.K[0]``):
`fmi_field` maps an FMU variable name to its field.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import _core
from . import backends
from .plan import MAX_CASES, Field, Plan, fmi_field
from .plots import label, plot_hist, plot_map, plot_study, plot_success
from .store import Gather, Store, frame, pandas
from .studies import STUDY_DIR, is_study, load_study, studies, study_args

__all__ = ["MAX_CASES", "STUDY_DIR", "Field", "Plan", "fmi_field", "is_study", "label", "load_study", "plot_hist",
           "plot_map",
           "plot_study", "plot_success", "run_study", "studies", "sweep"]


def sweep(
    scenario: str | Path | dict,
    vary: dict | None = None,
    n: int | None = None,
    seed: int = 0,
    backend: Any = "local",
    chunk_size: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | Callable[[int, int], Any] = True,
    redesign: bool = False,
    threads: int | None = None,
    kernel: str | None = None,
):
    """Runs every case of a sweep and returns one row per case (a pandas DataFrame): the case
    id, its varied inputs, and its metrics (those of `rotpen.run`, flattened:
    ``waypoints[0].overshoot``, ``requirements.alpha_below_15deg``, ...).

    scenario: a shipped scenario name, a TOML path or a dict. vary, n, seed: see the module
    docs. backend: "local" (the Rust batch on all cores), a ``dask.distributed.Client``, or a
    scheduler address ``"tcp://HOST:PORT"``. chunk_size: cases per core call / Dask task. out: a
    .parquet or .csv path, written per chunk (OUT.parts/) and gathered at the end or on an
    interrupt; resume=True keeps the rows already in out that its OUT.json confirms (a damaged
    row is computed again); a fresh sweep refuses (before any case runs) to replace an earlier
    sweep's rows in out, or a file no sweep wrote, unless resume=True keeps them or
    overwrite=True replaces them. progress: True (tqdm if installed, else a stderr bar), False, or a callback
    (done, total) called after each chunk. redesign: design the gains on each case's plant.
    threads: Rust threads per core call (default: all cores locally, 1 per Dask task).
    kernel: the SIMD lanes the core runs packs of cases in (a name of
    ``rotpen._core.batch_kernels()``), or "scalar" for one case at a time (the reference
    loop); default: the fastest this CPU runs. The metrics do not depend on it.
    Every specification error raises ValueError before any case runs.
    """
    pandas()
    plan = Plan(scenario, vary, n, seed, redesign)
    for name, v, lo in (("chunk_size", chunk_size, 1), ("threads", threads, 0)):
        if v is not None and (not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo):
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if kernel is not None and kernel != "scalar" and kernel not in _core.batch_kernels():
        raise ValueError(f"kernel must be None, 'scalar' or one of {_core.batch_kernels()}, got {kernel!r}")
    if resume and out is None:
        raise ValueError("resume=True needs out (the file the finished rows are in)")
    if not (backend == "local" or backends.is_client(backend) or (isinstance(backend, str) and "://" in backend)):
        raise ValueError(f"backend must be 'local', a dask.distributed.Client or 'tcp://HOST:PORT', got {backend!r}")
    store = Store(Path(out), plan.spec, resume, overwrite) if out is not None else None
    client = own = bar = None
    gathered = Gather()
    try:  # from here on, whatever stops the sweep (an error, Ctrl-C) leaves OUT complete or absent
        done = store.done_ids() if store else set()
        todo = [cid for cid in range(len(plan)) if cid not in done]
        if backend != "local":
            client = backend if backends.is_client(backend) else backends.connect(backend)
            own = None if client is backend else client
        bar = backends.Progress(len(plan), len(done), progress, f"sweep {plan.base['name']}")
        stream = (backends.local(plan, todo, chunk_size, threads, kernel) if client is None
                  else backends.dask(client, plan, todo, chunk_size, threads, kernel))
        for cols, chunk_kinds in stream:
            if store is not None:
                store.add(frame(cols, chunk_kinds), chunk_kinds)
            else:
                gathered.add(cols, chunk_kinds)
            bar.update(len(cols["case_id"]))
    finally:
        if bar is not None:
            bar.close()
        result = store.finalize() if store is not None else None
        if own is not None:
            own.close()
    df = result if result is not None else gathered.frame()
    inputs = ["case_id", *[c for f in plan.fields for c in df.columns if c == f.path or c.startswith(f.path + "[")]]
    return df[inputs + [c for c in df.columns if c not in inputs]]


def run_study(study: str | Path | dict, **kw):
    """Runs a study (a shipped name, TOML path or dict); keyword arguments override it and are
    passed to `sweep` (backend, out, n, progress, ...; `vary` is merged into the study's)."""
    base, args = study_args(load_study(study), **kw)
    return sweep(base, **args)
