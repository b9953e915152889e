"""The numbers a control engineer reads off a run, and the paper's requirements (Sec. V-A).

Every metric is defined once, in the Rust core (`rotpen_core::metrics`): `rotpen.run` returns
them with the run, the sweeps with each case, and `score` computes them for any record with
the loop's columns (a co-simulation of the FMUs, a loop composed from `rotpen.blocks`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _core
from .record import COLUMNS, Run, loop_part


def score(config: dict, rows: np.ndarray, *, reference_finished: bool = False, error: str | None = None,
          estimator_warnings: int = 0, basis: str = "true state") -> dict[str, Any]:
    """The metrics of a record: ``rows`` of shape (n, len(COLUMNS)) run under the loop
    configuration ``config`` (a scenario dict or its loop part)."""
    rows = np.ascontiguousarray(rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != len(COLUMNS):
        raise ValueError(f"rows must have shape (n, {len(COLUMNS)}) (columns {COLUMNS}), got {rows.shape}")
    return _core.summarize(loop_part(config), rows, reference_finished, error, int(estimator_warnings), basis)


def compute(run: Run) -> dict[str, Any]:
    """The metrics of a run, from its record (equal to ``run.metrics``)."""
    i = run.info
    basis = run.metrics.get("basis", "true state")
    return score(run.scenario, run.rows(), reference_finished=bool(i.get("reference_finished")),
                 error=i.get("error"), estimator_warnings=int(i.get("estimator_warnings", 0)), basis=basis)

