"""Monte Carlo and design sweeps: many closed-loop runs of one scenario with some fields
varied, run by the Rust batch (rayon, GIL released) on this machine or on a Dask cluster.

>>> df = rotpen.sweep("tracking-noise", vary={"params.m_p": {"rel_pct": 10}}, n=100, seed=1)
>>> df["success"].mean()

Every case is a complete scenario dict (the base scenario with the case's values) built by
`rotpen.scenario.build`, so its gains are designed exactly as for a single run. By default the
gains are designed on the *nominal* plant (the base scenario's parameters) and held while the
case's plant differs: the robustness question. ``redesign=True`` designs them per case.

Varying a field (``vary={FIELD: SPEC}``): FIELD is a scenario path (``params.m_p``,
``controller.K``, ``estimator.poles``, ``sensor.noise_std``, ``sensor.seed``, ``x0``,
``swing_up.mu``, ``duration`` ...), optionally one element (``x0[1]``). SPEC is

- a list: a grid (the cases are the cartesian product of every grid, each repeated ``n`` times);
  ``{"linspace": [lo, hi, num]}`` and ``{"geomspace": [lo, hi, num]}`` make grids too;
- a distribution, sampled per case: ``{"uniform": [lo, hi]}``, ``{"normal": [mean, std]}``,
  ``{"loguniform": [lo, hi]}``, ``{"randint": [lo, hi]}`` (hi excluded), or relative to the
  field's default ``{"rel_pct": p}`` (uniform within +-p %) and ``{"rel_normal_pct": p}``
  (normal, std p %);
- a plain value: held fixed for every case.

On a vector field a distribution is drawn per element (bounds may be per element too), and a
scalar grid value is broadcast (``"sensor.noise_std": [0, 2e-3]`` means [0, 0] and [2e-3, 2e-3]).
All samples are drawn up front from ``seed``, so a case's inputs depend on neither the chunking
nor the backend, and a sweep is reproducible row for row.

Limits: the nonlinear observer, the EKF and the swing-up's energy reference use the case's plant
model (they are built from it in Rust), not the nominal one; only K, L and the linear observer's
(A, B) are held at the nominal design.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import re
import shutil
import sys
import time
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import _core, scenario
from .metrics import requirements
from .params import PARAM_NAMES, Params

STUDY_DIR = scenario.SCENARIO_DIR / "studies"
STATES = ("theta", "alpha", "theta_dot", "alpha_dot")
_DISTRIBUTIONS = ("uniform", "normal", "loguniform", "randint", "rel_pct", "rel_normal_pct")
_GRIDS = ("grid", "linspace", "geomspace")
_FIELD_RE = re.compile(r"^([A-Za-z_][\w.]*?)(?:\[(\d+)\])?$")


# ----------------------------------------------------------------------------- the plan


class _Field:
    """One varied field: where it goes, its default, and its values (grid) or sampler."""

    def __init__(self, path: str, spec: Any, base: dict, nominal: dict):
        self.path = path
        m = _FIELD_RE.match(path) if isinstance(path, str) else None
        if m is None:
            raise ValueError(f"vary: bad field name {path!r} (e.g. 'params.m_p' or 'x0[1]')")
        self.keys = m.group(1).split(".")
        self.index = None if m.group(2) is None else int(m.group(2))
        self._check_path()
        self.default = self._default(base, nominal)
        self.vector_default = self.default if isinstance(self.default, list) else None
        if self.index is not None:
            if not isinstance(self.default, list):
                raise ValueError(f"vary: {path!r}: {'.'.join(self.keys)} is not a vector")
            if self.index >= len(self.default):
                raise ValueError(f"vary: {path!r}: index out of range (length {len(self.default)})")
            self.default = self.default[self.index]
        self.grid: list | None = None
        self.kind: str | None = None
        self.args: Any = None
        self._parse(spec)

    # -- where
    def _check_path(self) -> None:
        top, rest = self.keys[0], self.keys[1:]
        where = repr(self.path)
        if top not in scenario.DEFAULTS or top in ("name", "title", "description", "figures"):
            raise ValueError(f"vary: unknown scenario field {where}; known: "
                             f"{[k for k in scenario.DEFAULTS if k not in ('name', 'title', 'description')]}")
        base = scenario.DEFAULTS[top]
        if isinstance(base, dict):
            if len(rest) != 1:
                raise ValueError(f"vary: {where}: {top} is a table; name one of its fields, "
                                 f"e.g. {top}.{next(iter(base))}")
            if top == "params":
                if rest[0] not in PARAM_NAMES:
                    raise ValueError(f"vary: unknown parameter {where}; known: {list(PARAM_NAMES)}")
            elif rest[0] not in base:
                raise ValueError(f"vary: unknown scenario field {where}; {top} has {list(base)}")
        elif rest:
            raise ValueError(f"vary: unknown scenario field {where} ({top} is not a table)")

    def _default(self, base: dict, nominal: dict) -> Any:
        top = self.keys[0]
        if top == "params":
            return float(nominal["params"][self.keys[1]])
        v = base[top] if len(self.keys) == 1 else base[top][self.keys[1]]
        if v is None and self.keys == ["controller", "K"]:
            v = nominal["K"]
        elif v is None and self.keys == ["estimator", "L"]:
            v = nominal["L"]
        elif v is None and self.keys == ["controller", "v_max"]:
            v = float(nominal["params"]["V_max"])
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if isinstance(v, list) and v and isinstance(v[0], list) and self.keys == ["controller", "K"]:
            v = v[0]
        return v

    # -- what
    def _num(self, v: Any, what: str) -> np.ndarray:
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"vary: {self.path!r}: {what} must be numbers, got {v!r}") from None
        if not np.all(np.isfinite(a)):
            raise ValueError(f"vary: {self.path!r}: {what} must be finite, got {v!r}")
        return a

    def _parse(self, spec: Any) -> None:
        p = repr(self.path)
        if isinstance(spec, np.ndarray):
            spec = spec.tolist()
        if isinstance(spec, (list, tuple)):
            spec = {"grid": list(spec)}
        if not isinstance(spec, dict):
            self.grid = [spec]  # a fixed value
            return
        if len(spec) != 1:
            raise ValueError(f"vary: {p}: give exactly one of {list(_DISTRIBUTIONS + _GRIDS)}, got {list(spec)}")
        (kind, args), = spec.items()
        if kind == "grid":
            grid = list(args) if isinstance(args, (list, tuple, np.ndarray)) else None
            if not grid:
                raise ValueError(f"vary: {p}: empty grid")
            self.grid = [g.tolist() if isinstance(g, np.ndarray) else g for g in grid]
            return
        if kind in ("linspace", "geomspace"):
            a = self._num(args, kind)
            if a.shape != (3,) or a[2] < 1 or a[2] != int(a[2]):
                raise ValueError(f"vary: {p}: {kind} needs [lo, hi, num] with an integer num >= 1, got {args!r}")
            if kind == "geomspace" and (a[0] <= 0 or a[1] <= 0):
                raise ValueError(f"vary: {p}: geomspace bounds must be > 0, got {args!r}")
            fn = np.linspace if kind == "linspace" else np.geomspace
            self.grid = [float(v) for v in fn(a[0], a[1], int(a[2]))]
            return
        if kind not in _DISTRIBUTIONS:
            raise ValueError(f"vary: {p}: unknown distribution {kind!r}; use one of {list(_DISTRIBUTIONS + _GRIDS)}")
        default = None
        if kind.startswith("rel"):
            if self.default is None or isinstance(self.default, str):
                raise ValueError(f"vary: {p}: {kind} needs a numeric default, the field's is {self.default!r}")
            default = self._num(self.default, "the default")
            pct = self._num(args, kind)
            if np.any(pct < 0):
                raise ValueError(f"vary: {p}: {kind} must be >= 0, got {args!r}")
            self.kind, self.args = kind, (default, pct)
            return
        a = self._num(args, kind)
        if a.ndim == 0 or a.shape[0] != 2:
            raise ValueError(f"vary: {p}: {kind} needs [a, b], got {args!r}")
        lo, hi = a[0], a[1]
        if kind == "normal":
            if np.any(hi < 0):
                raise ValueError(f"vary: {p}: normal std must be >= 0, got {args!r}")
        elif np.any(lo > hi) or (kind == "randint" and np.any(lo >= hi)):
            raise ValueError(f"vary: {p}: {kind} needs lo {'<' if kind == 'randint' else '<='} hi, got {args!r}")
        if kind == "loguniform" and np.any(lo <= 0):
            raise ValueError(f"vary: {p}: loguniform bounds must be > 0, got {args!r}")
        if kind == "randint" and (np.any(lo != np.round(lo)) or np.any(hi != np.round(hi))):
            raise ValueError(f"vary: {p}: randint bounds must be integers, got {args!r}")
        self.kind, self.args = kind, (lo, hi)

    def shape(self) -> tuple[int, ...]:
        if self.kind is None:
            return ()
        d = self.default
        shape = np.shape(d) if isinstance(d, (list, tuple)) else ()
        for a in self.args:
            shape = np.broadcast_shapes(shape, np.shape(a)) if np.ndim(a) else shape
        return shape

    def sample(self, rng: np.random.Generator, n: int) -> list:
        shape = (n, *self.shape())
        k = self.kind
        if k == "uniform":
            v = rng.uniform(self.args[0], self.args[1], size=shape)
        elif k == "normal":
            v = rng.normal(self.args[0], self.args[1], size=shape)
        elif k == "loguniform":
            v = np.exp(rng.uniform(np.log(self.args[0]), np.log(self.args[1]), size=shape))
        elif k == "randint":
            v = rng.integers(self.args[0].astype(np.int64), self.args[1].astype(np.int64), size=shape)
            return [int(x) if np.ndim(x) == 0 else [int(y) for y in x] for x in v]
        elif k == "rel_pct":
            d, pct = self.args
            v = d * (1.0 + pct / 100.0 * rng.uniform(-1.0, 1.0, size=shape))
        elif k == "rel_normal_pct":
            d, pct = self.args
            v = d + np.abs(d) * pct / 100.0 * rng.standard_normal(size=shape)
        else:  # pragma: no cover
            raise AssertionError(k)
        return [float(x) if np.ndim(x) == 0 else [float(y) for y in x] for x in v]

    def apply(self, sc: dict, value: Any) -> None:
        top = self.keys[0]
        holder, key = (sc, top) if len(self.keys) == 1 else (sc[top], self.keys[1])
        if self.index is not None:
            cur = holder[key]
            vec = list(np.ravel(cur if cur is not None else self.vector_default))
            vec[self.index] = value
            holder[key] = [float(v) for v in vec]
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and self.vector_default is not None:
            holder[key] = [value] * len(self.vector_default)  # a scalar on a vector field is broadcast
        else:
            holder[key] = value

    def columns(self, value: Any) -> dict[str, Any]:
        if isinstance(value, (list, tuple)):
            return {f"{self.path}[{i}]": v for i, v in enumerate(value)}
        return {self.path: value}


class Plan:
    """The cases of a sweep, fixed before anything runs: ``cases[i]`` is the dict of field
    values of case i (its id), ``base`` the complete base scenario."""

    def __init__(self, scenario_: Any, vary: dict | None = None, n: int | None = None, seed: int = 0,
                 redesign: bool = False):
        self.base = scenario.load(scenario_)
        params, g, _ = scenario.build(self.base)  # a bad base scenario fails here, before any run
        self.nominal_params = params
        nominal = {
            "params": params.as_dict(),
            "K": None if g.K is None else g.K.ravel().tolist(),
            "L": None if g.L is None else np.asarray(g.L).tolist(),
        }
        vary = dict(vary or {})
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed, self.redesign = int(seed), bool(redesign)
        self.fields = []
        for path, spec in vary.items():
            self.fields.append(_Field(path, spec, self.base, nominal))
        whole = {".".join(f.keys) for f in self.fields if f.index is None}
        for f in self.fields:
            if f.index is not None and ".".join(f.keys) in whole:
                raise ValueError(f"vary: {f.path!r} and {'.'.join(f.keys)!r} both set")
        grids = [f for f in self.fields if f.kind is None]
        randoms = [f for f in self.fields if f.kind is not None]
        if n is None:
            if randoms:
                raise ValueError(f"n (cases per grid point) is required with distributions "
                                 f"({', '.join(f.path for f in randoms)})")
            n = 1
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        self.n = int(n)
        points = list(itertools.product(*[f.grid for f in grids])) if grids else [()]
        total = len(points) * self.n
        rng = np.random.default_rng(self.seed)
        samples = {f.path: f.sample(rng, total) for f in randoms}
        self.cases: list[dict[str, Any]] = []
        for cid in range(total):
            point = points[cid // self.n]
            c = {f.path: v for f, v in zip(grids, point)}
            c.update({p: s[cid] for p, s in samples.items()})
            self.cases.append({f.path: c[f.path] for f in self.fields})
        self.spec = _jsonable({"scenario": self.base, "vary": vary, "n": self.n, "seed": self.seed,
                               "redesign": self.redesign})

    def __len__(self) -> int:
        return len(self.cases)

    def scenario_of(self, case_id: int) -> dict:
        """The complete scenario dict of one case."""
        return _apply(self.base, self.fields, self.cases[case_id])

    def inputs(self, case_id: int) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in self.fields:
            out.update(f.columns(self.cases[case_id][f.path]))
        return out


def _apply(base: dict, fields: Sequence[_Field], values: dict) -> dict:
    sc = copy.deepcopy(base)
    for f in fields:
        f.apply(sc, values[f.path])
    return sc


def _jsonable(o: Any) -> Any:
    return json.loads(json.dumps(o, default=scenario._json_default))


# ----------------------------------------------------------------------------- running


_DESIGNS: dict = {}


def _design_key(sc: dict, params: Params) -> str:
    return json.dumps([sc["controller"], sc["estimator"], params.values], default=scenario._json_default)


def _build_case(sc: dict, nominal: Params | None, cache: dict) -> tuple[Params, dict] | str:
    """(plant params, loop config) of one case, or why it is invalid. nominal: the design
    model (None: design on the case's own plant)."""
    try:
        params = scenario.params_of(sc)
        design_params = params if nominal is None else nominal
        key = _design_key(sc, design_params)
        if key not in cache:
            _, g, _ = scenario.build(sc, design_params)
            cache[key] = (None if g.K is None else g.K.ravel().tolist(),
                          None if g.L is None else np.asarray(g.L).tolist())
        k, l_gain = cache[key]
        sc2 = dict(sc, controller=dict(sc["controller"], K=k), estimator=dict(sc["estimator"], L=l_gain))
        _, _, cfg = scenario.build(sc2, design_params)
        if nominal is not None and sc["controller"]["v_max"] is None:
            # the voltage limit is the case's motor's
            cfg["v_max"] = float(params.V_max)
            if "swing_up" in cfg:
                cfg["swing_up"]["v_max"] = float(params.V_max)
        return params, cfg
    except Exception as e:  # noqa: BLE001 - any failure to build a case is that case's reason
        return f"{type(e).__name__}: {e}" if not isinstance(e, ValueError) else str(e)


def run_batch(scenarios: Sequence[dict], nominal: Params | None = None, threads: int = 0) -> list[dict]:
    """Runs complete scenario dicts in one Rust batch call; returns per case the metrics
    dict of `rotpen.run(sc).metrics` (identical values), plus "invalid" (the reason a case
    could not run, else None) and "final_state". nominal: design the gains on these parameters
    (None: on each case's own)."""
    if len(_DESIGNS) > 4096:  # designs are reused across chunks (and Dask tasks) of a process
        _DESIGNS.clear()
    built = [_build_case(sc, nominal, _DESIGNS) for sc in scenarios]
    out = _core.run_sweep_batch(built, int(threads))
    for m, sc in zip(out, scenarios):
        if m["invalid"] is None:
            m["requirements"] = requirements(m, bool(sc["swing_up"]["enabled"]))
    return out


def flatten(m: dict) -> dict[str, Any]:
    """One flat row from a metrics dict (of `run_batch` or of `rotpen.run(...).metrics`)."""
    row: dict[str, Any] = {"invalid": m.get("invalid")}
    for k in ("error", "steps", "reference_finished", "max_abs_u", "caught", "catch_time", "lost_after_catch",
              "catches", "max_abs_alpha_deg", "max_abs_u_balance", "upright_throughout", "waypoints_reached",
              "estimator_converged_1e-3_at", "estimator_warnings"):
        row[k] = m.get(k)
    wps = m.get("waypoints") or []
    for w in wps:
        i = w["index"]
        row[f"wp{i}_started"] = w["started"]
        row[f"wp{i}_reached"] = w["reached"]
        row[f"wp{i}_overshoot"] = w.get("overshoot")
        row[f"wp{i}_settling_time"] = w.get("settling_time")
    started = [w for w in wps if w["started"] is not None]
    row["max_overshoot"] = max((w["overshoot"] for w in started), default=None)
    st = [w["settling_time"] for w in started]
    row["max_settling_time"] = (None if not st else math.inf if any(s is None for s in st) else max(st))
    rms = m.get("estimator_rms_after_1s") or {}
    for s in STATES:
        row[f"est_rms_{s}"] = rms.get(s)
    for k, v in (m.get("requirements") or {}).items():
        row[f"req_{k}"] = v
    fs = m.get("final_state")
    for i, s in enumerate(STATES):
        row[f"final_{s}"] = None if fs is None else fs[i]
    if fs is not None:
        row["final_alpha_wrapped"] = float(np.mod(fs[1] + np.pi, 2 * np.pi) - np.pi)
    ok = m.get("invalid") is None and m.get("error") is None and bool(m.get("upright_throughout"))
    if "caught" in m:
        ok = ok and bool(m["caught"]) and not m["lost_after_catch"]
    row["success"] = ok
    # the catch time of a catch that held (undefined if never caught, or lost after)
    row["held_catch_time"] = m["catch_time"] if ok and m.get("catch_time") is not None else None
    row["all_waypoints"] = bool(wps) and ok and m.get("waypoints_reached") == len(wps)
    return row


def _run_chunk(base: dict, fields: list, nominal_values: tuple | None, items: list, threads: int) -> list[dict]:
    """One task: the cases (case_id, values) built and run in one Rust batch call."""
    nominal = None if nominal_values is None else Params.from_values(nominal_values)
    scs = [_apply(base, fields, values) for _, values in items]
    metrics = run_batch(scs, nominal, threads)
    rows = []
    for (cid, values), m in zip(items, metrics):
        row: dict[str, Any] = {"case_id": cid}
        for f in fields:
            row.update(f.columns(values[f.path]))
        row.update(flatten(m))
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------- output


def _pandas():
    try:
        import pandas as pd
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError("rotpen.sweep returns a pandas DataFrame: pip install pandas "
                          "(or pip install 'rotpen[dask]' for the Dask backend and Parquet)") from None
    return pd


class _Store:
    """Rows written per chunk into OUT.parts/ (atomically), gathered into OUT at the end or on
    an interrupt; OUT.json holds the sweep's specification, which `resume` checks."""

    def __init__(self, out: Path, spec: dict, resume: bool):
        self.out = out
        self.parts = out.with_name(out.name + ".parts")
        self.meta = out.with_name(out.name + ".json")
        suffix = out.suffix.lower()
        if suffix in (".parquet", ".pq"):
            self.fmt = "parquet"
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                raise ValueError(f"out={str(out)!r}: Parquet needs pyarrow (pip install pyarrow), "
                                 "or use .csv") from None
        elif suffix == ".csv":
            self.fmt = "csv"
        else:
            raise ValueError(f"out must end in .parquet or .csv, got {str(out)!r}")
        self.pd = _pandas()
        self.frames = []
        if resume and (self.meta.exists() or out.exists() or self.parts.exists()):
            if self.meta.exists():
                old = json.loads(self.meta.read_text())
                if old != spec:
                    diff = sorted(k for k in spec if old.get(k) != spec[k])
                    raise ValueError(f"resume: {self.meta} was written by a different sweep (differs in {diff}); "
                                     "use another out path or resume=False")
            if out.exists():
                self.frames.append(self._read(out))
            if self.parts.exists():
                self.frames += [self._read(p) for p in sorted(self.parts.glob(f"*.{self.fmt}"))]
        else:
            for p in (out, self.meta):
                if p.exists():
                    p.unlink()
            if self.parts.exists():
                shutil.rmtree(self.parts)
        out.parent.mkdir(parents=True, exist_ok=True)
        self.meta.write_text(json.dumps(spec, indent=1))
        self.parts.mkdir(exist_ok=True)

    def _read(self, p: Path):
        return self.pd.read_parquet(p) if self.fmt == "parquet" else self.pd.read_csv(p)

    def done_ids(self) -> set[int]:
        return {int(i) for f in self.frames for i in f["case_id"]}

    def _write(self, df, path: Path) -> None:
        tmp = path.with_name(path.name + ".tmp")
        if self.fmt == "parquet":
            df.to_parquet(tmp, index=False)
        else:
            df.to_csv(tmp, index=False)
        os.replace(tmp, path)

    def add(self, rows: list[dict]) -> None:
        df = self.pd.DataFrame(rows)
        self._write(df, self.parts / f"chunk-{rows[0]['case_id']:010d}.{self.fmt}")
        self.frames.append(df)

    def finalize(self):
        df = _concat(self.pd, self.frames)
        if len(df):
            self._write(df, self.out)
        shutil.rmtree(self.parts, ignore_errors=True)
        return df


def _concat(pd, frames: list):
    frames = [f for f in frames if len(f)]
    if not frames:
        return pd.DataFrame({"case_id": pd.Series([], dtype="int64")})
    df = pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]
    df = df.drop_duplicates("case_id", keep="last")
    return _normalize(df.sort_values("case_id", kind="stable").reset_index(drop=True))


def _normalize(df):
    """One dtype per column whatever the chunking: numbers with gaps -> float64 (NaN), flags
    with gaps -> pandas "boolean" (NA); so a frame survives a Parquet round trip unchanged."""
    for c in df.columns:
        if df[c].dtype != object:
            continue
        vals = [v for v in df[c] if v is not None and not (isinstance(v, float) and math.isnan(v))]
        if not vals:
            continue
        if all(isinstance(v, (bool, np.bool_)) for v in vals):
            df[c] = df[c].astype("boolean")
        elif all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in vals):
            df[c] = df[c].astype("float64")
    return df


# ----------------------------------------------------------------------------- progress


class _Progress:
    def __init__(self, total: int, done: int, progress: bool | Callable[[int, int], Any], label: str):
        self.total, self.done, self.cb, self.bar, self.t0 = total, done, None, None, time.perf_counter()
        self.d0 = done
        self.label = label
        if callable(progress):
            self.cb = progress
        elif progress:
            try:
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total, initial=done, unit="case", desc=label, dynamic_ncols=True)
            except ImportError:
                self.bar = "stderr"
                self._draw()

    def _draw(self) -> None:
        frac = self.done / self.total if self.total else 1.0
        width = 30
        rate = (self.done - self.d0) / max(time.perf_counter() - self.t0, 1e-9)
        sys.stderr.write(f"\r{self.label} [{'#' * int(frac * width):{width}s}] {self.done}/{self.total} cases"
                         f" ({rate:.1f}/s)")
        sys.stderr.flush()

    def update(self, k: int) -> None:
        self.done += k
        if self.cb is not None:
            self.cb(self.done, self.total)
        elif self.bar == "stderr":
            self._draw()
        elif self.bar is not None:
            self.bar.update(k)

    def close(self) -> None:
        if self.bar == "stderr":
            sys.stderr.write("\n")
        elif self.bar is not None:
            self.bar.close()


# ----------------------------------------------------------------------------- the sweep


def _is_client(backend: Any) -> bool:
    return hasattr(backend, "submit") and hasattr(backend, "scheduler_info")


def sweep(
    scenario_: str | Path | dict,
    vary: dict | None = None,
    n: int | None = None,
    seed: int = 0,
    backend: Any = "local",
    chunk_size: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    progress: bool | Callable[[int, int], Any] = True,
    redesign: bool = False,
    threads: int | None = None,
):
    """Runs every case of a sweep and returns one row per case (a pandas DataFrame): the
    case id, its varied inputs, and its metrics (those of `rotpen.run(...).metrics`, flattened,
    with ``invalid`` = why a case could not run, ``success``, the final state).

    scenario_: a shipped scenario name, a TOML path or a dict. vary, n, seed: see the module
    docstring. backend: "local" (the Rust batch with rayon), a ``dask.distributed.Client``, or
    a scheduler address ``"tcp://HOST:PORT"``. chunk_size: cases per batch call / Dask task.
    out: a .parquet or .csv path, written per chunk (OUT.parts/) and gathered at the end or on an
    interrupt; resume=True skips the case ids already in out. progress: True (tqdm if
    installed, else a stderr bar), False, or a callback (done, total) called after each chunk.
    redesign: design the gains on each case's plant (default: hold the nominal design).
    threads: Rust threads per batch call (default: all cores locally, 1 per Dask task).
    All specification errors raise ValueError before any case runs.
    """
    pd = _pandas()
    plan = Plan(scenario_, vary, n, seed, redesign)
    if chunk_size is not None and (not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if threads is not None and (not isinstance(threads, (int, np.integer)) or threads < 0):
        raise ValueError(f"threads must be a non-negative integer, got {threads!r}")
    if resume and out is None:
        raise ValueError("resume=True needs out (the file the finished rows are in)")
    if not (backend == "local" or _is_client(backend) or (isinstance(backend, str) and "://" in backend)):
        raise ValueError(f"backend must be 'local', a dask.distributed.Client or 'tcp://HOST:PORT', got {backend!r}")
    store = _Store(Path(out), plan.spec, resume) if out is not None else None
    done = store.done_ids() if store else set()
    todo = [cid for cid in range(len(plan)) if cid not in done]
    nominal = None if plan.redesign else plan.nominal_params.values
    fields = plan.fields
    own_client = None
    client = None
    if backend != "local":
        if _is_client(backend):
            client = backend
        else:
            try:
                from distributed import Client
            except ImportError:
                raise ImportError("the Dask backend needs dask.distributed: pip install 'rotpen[dask]'") from None
            client = own_client = Client(backend)
    if client is not None:
        nthreads = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
        cs = chunk_size or max(1, min(1000, math.ceil(len(todo) / (4 * nthreads))))
        task_threads = 1 if threads is None else threads
    else:
        ncpu = os.cpu_count() or 1
        cs = chunk_size or max(2 * ncpu, min(256, math.ceil(len(todo) / 50)))
        task_threads = 0 if threads is None else threads
    chunks = [[(cid, plan.cases[cid]) for cid in todo[i : i + cs]] for i in range(0, len(todo), cs)]
    frames: list = []
    bar = _Progress(len(plan), len(done), progress, f"sweep {plan.base['name']}")
    try:
        if client is None:
            for items in chunks:
                rows = _run_chunk(plan.base, fields, nominal, items, task_threads)
                _collect(store, frames, pd, rows)
                bar.update(len(rows))
        else:
            _run_dask(client, plan, fields, nominal, chunks, task_threads, store, frames, pd, bar, nthreads)
    finally:
        bar.close()
        if store is not None:
            df = store.finalize()
        if own_client is not None:
            own_client.close()
    if store is None:
        df = _concat(pd, frames)
    cols = ["case_id", *[c for f in fields for c in _input_columns(f, df)]]
    return df[cols + [c for c in df.columns if c not in cols]]


def _input_columns(f: _Field, df) -> list[str]:
    return [c for c in df.columns if c == f.path or c.startswith(f.path + "[")]


def _collect(store, frames, pd, rows) -> None:
    if store is not None:
        store.add(rows)
    else:
        frames.append(pd.DataFrame(rows))


def _run_dask(client, plan, fields, nominal, chunks, threads, store, frames, pd, bar, nthreads) -> None:
    from distributed import as_completed

    window = max(4, 2 * nthreads)
    base = client.scatter([plan.base], broadcast=True)[0] if chunks else None
    pending = iter(chunks)
    futures = []

    def submit_next(ac=None) -> bool:
        items = next(pending, None)
        if items is None:
            return False
        fut = client.submit(_run_chunk, base, fields, nominal, items, threads, pure=False)
        futures.append(fut)
        if ac is not None:
            ac.add(fut)
        return True

    for _ in range(window):
        if not submit_next():
            break
    ac = as_completed(futures)
    try:
        for fut in ac:
            rows = fut.result()
            _collect(store, frames, pd, rows)
            bar.update(len(rows))
            fut.release()
            submit_next(ac)
    except BaseException:
        client.cancel([f for f in futures if not f.done()])
        raise


# ----------------------------------------------------------------------------- studies


def studies() -> list[str]:
    """Names of the shipped sweep studies (scenarios/studies/*.toml)."""
    return sorted(p.stem for p in STUDY_DIR.glob("*.toml"))


def load_study(study: str | Path | dict) -> dict:
    """A study: {"scenario": base (name, path or dict), "vary", "n", "seed", "redesign",
    "title", "plots"}. A study TOML names its base with `scenario = "NAME"` and may override
    fields of it in a [base] table; its [vary] table maps fields to specs."""
    if isinstance(study, dict):
        data = dict(study)
        path = None
    else:
        path = Path(study)
        if not path.suffix and not path.exists():
            path = STUDY_DIR / f"{study}.toml"
        if not path.exists():
            raise ValueError(f"no study {str(study)!r}; shipped: {studies()}")
        with open(path, "rb") as f:
            data = scenario.tomllib.load(f)
    known = {"name", "title", "description", "scenario", "base", "vary", "n", "seed", "redesign", "plots",
             "duration"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown study field(s) {unknown}; known: {sorted(known)}")
    if "vary" not in data:
        raise ValueError("a study needs a [vary] table")
    base = data.get("scenario", "custom")
    if isinstance(base, str) and path is not None and base.endswith(".toml"):
        base = str((path.parent / base).resolve())
    sc = scenario.load(base) if not isinstance(base, dict) else scenario.load(base)
    over = dict(data.get("base", {}))
    if "duration" in data:
        over["duration"] = data["duration"]
    name = data.get("name") or (path.stem if path is not None else sc["name"])
    sc = scenario._merge(sc, {**over, "name": name})
    return {"name": name, "title": data.get("title", ""), "description": data.get("description", ""),
            "scenario": sc, "vary": data["vary"], "n": data.get("n"), "seed": data.get("seed", 0),
            "redesign": data.get("redesign", False), "plots": data.get("plots", {})}


def is_study(path: str | Path) -> bool:
    p = Path(path)
    if not p.suffix and not p.exists():
        return (STUDY_DIR / f"{p}.toml").exists() and not (scenario.SCENARIO_DIR / f"{p}.toml").exists()
    if p.suffix != ".toml" or not p.exists():
        return False
    with open(p, "rb") as f:
        return "vary" in scenario.tomllib.load(f)


def run_study(study: str | Path | dict, **kw):
    """Runs a study (a shipped name, TOML path or dict); keyword arguments override it and
    are passed to `sweep` (backend, out, n, progress ...)."""
    s = load_study(study)
    args = {"vary": s["vary"], "n": s["n"], "seed": s["seed"], "redesign": s["redesign"]}
    args.update(kw)
    return sweep(s["scenario"], **args)


# ----------------------------------------------------------------------------- plots


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success(df, by: str | None = None, ax=None, columns: Sequence[str] = ("success",)):
    """Rate of True in each of `columns` (default `success`), overall or per value of `by`."""
    plt = _plt()
    ax = ax or plt.subplots(figsize=(6, 4))[1]
    keys = [None] if by is None else sorted(df[by].unique())
    width = 0.8 / len(columns)
    for j, col in enumerate(columns):
        rates = [100 * float((df[col] if k is None else df[df[by] == k][col]).astype(bool).mean()) for k in keys]
        xs = np.arange(len(keys)) + (j - (len(columns) - 1) / 2) * width
        ax.bar(xs, rates, width=width, label=col)
        for x, v in zip(xs, rates):
            ax.text(x, v + 1, f"{v:.0f}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(np.arange(len(keys)), ["all" if k is None else f"{k:g}" if isinstance(k, float) else str(k)
                                         for k in keys])
    if by is not None:
        ax.set_xlabel(by)
    ax.set_ylabel("rate [%]")
    ax.set_ylim(0, 125)
    if len(columns) > 1:
        ax.legend(fontsize=8, loc="upper center", ncol=len(columns))
    return ax


def plot_hist(df, metric: str = "catch_time", ax=None, bins: int = 30, unit: str = "s", by: str | None = None):
    """Histogram of a metric over the cases where it is defined (optionally one per `by` value)."""
    plt = _plt()
    ax = ax or plt.subplots(figsize=(6, 4))[1]
    groups = [(None, df)] if by is None else list(df.groupby(by))
    data = [(k, np.asarray(g[metric], dtype=float)) for k, g in groups]
    finite = np.concatenate([v[np.isfinite(v)] for _, v in data]) if data else np.array([])
    edges = np.histogram_bin_edges(finite, bins=bins) if finite.size else bins
    for k, v in data:
        v = v[np.isfinite(v)]
        ax.hist(v, bins=edges, alpha=0.6 if by else 1.0, label=None if by is None else f"{by} = {k:g}")
    ax.set_xlabel(f"{metric} [{unit}]" if unit else metric)
    ax.set_ylabel("cases")
    if by is not None:
        ax.legend(fontsize=8)
    return ax


def plot_map(df, x: str, y: str, metric: str = "catch_time", ax=None, logx: bool = False, logy: bool = False,
             label: str | None = None, vmax: float | None = None):
    """A metric over two swept (grid) parameters, averaged over the cases of each point;
    blank where it is undefined (e.g. never caught)."""
    plt = _plt()
    ax = ax or plt.subplots(figsize=(7, 5))[1]
    table = df.assign(_m=df[metric].astype(float)).pivot_table(index=y, columns=x, values="_m", aggfunc="mean",
                                                               dropna=False)
    xs, ys = np.asarray(table.columns, float), np.asarray(table.index, float)

    def edges(v, log):
        v = np.log(v) if log else v
        mid = (v[1:] + v[:-1]) / 2 if v.size > 1 else np.array([])
        first = v[0] - (mid[0] - v[0] if mid.size else 0.5)
        last = v[-1] + (v[-1] - mid[-1] if mid.size else 0.5)
        e = np.concatenate([[first], mid, [last]])
        return np.exp(e) if log else e

    mesh = ax.pcolormesh(edges(xs, logx), edges(ys, logy), table.values, shading="flat", cmap="viridis_r",
                         vmax=vmax)
    plt.colorbar(mesh, ax=ax, label=label or metric)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    return ax


def plot_study(study: dict, df, path: str | Path) -> Path:
    """The figure of a study, from its [plots] table: `map` = {x, y, metric, logx, logy, label}
    (a metric over two swept parameters), `success_by` (+ `success` columns) and `hist` =
    {metric, by, unit}. Writes a PNG and returns its path."""
    plt = _plt()
    spec = study.get("plots", {})
    panels = [k for k in ("map", "success_by", "hist") if k in spec]
    fig, axs = plt.subplots(1, max(1, len(panels)), figsize=(6.2 * max(1, len(panels)), 4.6), squeeze=False)
    for ax, kind in zip(axs[0], panels):
        if kind == "map":
            m = spec["map"]
            plot_map(df, m["x"], m["y"], m.get("metric", "held_catch_time"), ax=ax, logx=m.get("logx", False),
                     logy=m.get("logy", False), label=m.get("label"), vmax=m.get("max"))
            if "max" in m:
                ax.set_title(f"{m.get('label', m.get('metric'))}; blank: none within {m['max']:g}", fontsize=9)
        elif kind == "success_by":
            plot_success(df, spec["success_by"], ax=ax, columns=spec.get("success", ["success"]))
        else:
            h = spec["hist"]
            plot_hist(df, h.get("metric", "held_catch_time"), ax=ax, by=h.get("by"), unit=h.get("unit", "s"),
                      bins=h.get("bins", 30))
    fig.suptitle(study.get("title", ""), fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


class _CallableModule(types.ModuleType):
    """`rotpen.sweep(...)` runs a sweep, and `rotpen.sweep.plot_map` etc. stay reachable."""

    def __call__(self, *args, **kwargs):
        return sweep(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
