"""Cases in bulk: a chunk of a plan as the arrays the core builds and runs its cases from
(one base configuration, an (N, NUM_PARAMS) parameter array, per-field value arrays), or, when a
varied field is not a number (a choice, complex poles), one configuration per case. Either
way the core returns the chunk's metrics as columns."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from .. import _core
from ..record import loop_part
from .plan import Plan, apply


def inputs(plan: Plan, ids: np.ndarray) -> tuple[dict[str, Any], dict[str, str]]:
    """The input columns of a chunk (case_id, then each varied field, vectors per element)
    and their kinds."""
    cols: dict[str, Any] = {"case_id": np.asarray(ids, dtype=np.int64)}
    kinds = {"case_id": "integer"}
    for f in plan.fields:
        v = plan.values[f.path]
        block = f.columns(v[ids] if isinstance(v, np.ndarray) else [v[i] for i in ids])
        cols.update(block)
        kinds.update({c: f.column_kind for c in block})
    return cols, kinds


def chunk(plan: Plan, ids: np.ndarray) -> tuple:
    """What the core needs to run the cases `ids` (picklable, for a Dask task)."""
    ids = np.asarray(ids, dtype=np.int64)
    params = np.tile(np.asarray(plan.params.values, dtype=float), (len(ids), 1))
    for f in plan.fields:
        if f.kind == "param":
            params[:, f.param] = plan.values[f.path][ids]
    design = None if plan.redesign else np.asarray(plan.design_params.values, dtype=float)
    base = loop_part(plan.base)
    loop_fields = [f for f in plan.fields if f.kind != "param"]
    if plan.bulk:
        overrides = {}
        for f in loop_fields:
            v = np.asarray(plan.values[f.path][ids], dtype=float)
            if f.degrees:
                v = np.deg2rad(v)
            overrides[f.core_path + ("" if f.index is None else f"[{f.index}]")] = v
        return ("bulk", base, params, design, overrides)
    cases = []
    for row, cid in zip(params, ids):
        loop = copy.deepcopy(base)
        for f in loop_fields:
            v = plan.values[f.path][cid]
            apply(loop, f, v.tolist() if isinstance(v, np.ndarray) else v)
        cases.append((row, design, loop))
    return ("cases", cases)


def run(work: tuple, threads: int = 0, kernel: str | None = None) -> tuple[dict[str, Any], dict[str, str]]:
    """Runs a chunk in one core call (GIL released, the cases in packs of SIMD lanes on
    `kernel`, see `rotpen.sweep`); its metrics as columns, and their kinds."""
    if work[0] == "bulk":
        _, base, params, design, overrides = work
        return _core.run_sweep(base, params, design, overrides, int(threads), kernel)
    return _core.run_cases(work[1], int(threads), kernel)
