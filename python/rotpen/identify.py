"""Grey-box identification of the plant's parameters from logged experiments.

Output-error least squares (the simulated angles against the measured ones, not one-step
predictions) by multiple shooting: each experiment is cut into segments of ``segment``
seconds, each segment simulated from its own estimated initial state, and the mismatch of
consecutive segments is a heavily weighted residual (so a long or unstable run does not make
the problem hopeless, and the fitted trajectory is continuous). The Jacobian comes from forward
sensitivities integrated in Rust with the model's analytic df/dx and df/dp
(`rotpen._core.simulate_sensitivities`); SciPy's ``least_squares`` keeps every parameter in
its physical range from the parameter table.

Parameters that enter the model only in combinations are found by a rank test (of the model
constants' Jacobian dk/dp, then of the sensitivity matrix of the data) and named, with what to
fix or measure, or fitted as their identifiable group (``kv``, ``br_eff``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _core
from .experiment import CHANNELS, Experiment
from .params import PARAM_NAMES, PARAM_TABLE, Params

__all__ = ["Fit", "GROUPS", "IdentifiabilityError", "identify", "simulate"]

_ROW = {row["name"]: row for row in PARAM_TABLE}
#: The constants the dynamics read (the core's order: the rows of ``constants_jacobian``).
CONSTANT_NAMES = tuple(_core.identifiable_constants(Params.paper()))
#: What each model constant is, in the parameters (the combinations the data can see).
CONSTANT_FORMULAS = {
    "a1": "J_r + m_p L_r^2",
    "c1": "m_p L_p^2 / 4",
    "h12": "m_p L_p L_r / 2",
    "h22": "J_p + m_p L_p^2 / 4",
    "gt": "m_p g L_p / 2",
    "kv": "eta_m eta_g K_g k_t / R_m",
    "br_eff": "eta_m eta_g K_g^2 k_t k_m / R_m + B_r",
    "bp": "B_p",
    "fc_r": "Fc_r",
    "fc_p": "Fc_p",
}
#: Identifiable groups that can be fitted by name in ``free``: each is realized by scaling
#: parameters so that only that constant moves (the others held).
GROUPS = {
    # k_t * s and k_m / s: kv scales by s, the back-EMF term kv K_g k_m (and so br_eff) is kept.
    "kv": {"k_t": 1, "k_m": -1},
    # B_r alone moves br_eff only.
    "br_eff": {"B_r": 1},
}
_ADVICE = {
    "kv": "measure k_t and R_m (motor data sheet, or a locked-rotor test) and fix them, or fit the group "
          "free=[..., 'kv']",
    "br_eff": "fix k_m from the motor's data sheet (or a back-EMF test: spin the motor, read its voltage) "
              "and fit B_r, or fit the group free=[..., 'br_eff']",
    "a1": "weigh the arm and the pendulum and measure L_r, then fit J_r",
    "h22": "fit J_p with m_p and L_p measured",
}


class IdentifiabilityError(ValueError):
    """The free parameters cannot all be told apart from the model or the data."""

    def __init__(self, message: str, groups: list[list[str]]) -> None:
        super().__init__(message)
        self.groups = groups


# ------------------------------------------------------------------------------------------------
# The free variables: parameters, or groups realized through parameters
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Var:
    name: str
    base: Params
    # parameter -> exponent: p = p0 * s**e
    powers: dict[str, int]

    def apply(self, s: float) -> dict[str, float]:
        return {p: self.base[p] * s**e for p, e in self.powers.items()}

    def dparams(self, s: float) -> dict[str, float]:
        return {p: e * self.base[p] * s ** (e - 1) for p, e in self.powers.items()}

    def bounds(self) -> tuple[float, float]:
        """Bounds on s that keep every realized parameter in its table range."""
        lo, hi = 0.0, math.inf
        for p, e in self.powers.items():
            row, v = _ROW[p], self.base[p]
            if v == 0.0:
                raise ValueError(f"free: {self.name} starts at {p} = 0; give a nonzero starting value "
                                 f"(params={p}=...) to fit it relative to")
            pmin = row["min"] * (1 + 1e-9) if row["min_open"] else row["min"]
            a, b = pmin / v, row["max"] / v
            if e < 0:
                a, b = (1.0 / b if b > 0 else 0.0), (1.0 / a if a > 0 else math.inf)
            lo, hi = max(lo, a), min(hi, b)
        return lo, hi


def _variables(free: Any, base: Params) -> list[_Var]:
    if isinstance(free, (str, bytes)) or not isinstance(free, Iterable):
        raise ValueError(f"free must be a list of parameter names, got {free!r}")
    names = list(free)
    if not names:
        raise ValueError("free: name at least one parameter to fit")
    out: list[_Var] = []
    for n in names:
        if not isinstance(n, str):
            raise ValueError(f"free: {n!r} is not a parameter name")
        if n in GROUPS:
            out.append(_Var(n, base, dict(GROUPS[n])))
        elif n in _ROW:
            out.append(_Var(n, base, {n: 1}))
        else:
            raise ValueError(f"free: {n!r} is not a parameter; parameters are {list(PARAM_NAMES)} "
                             f"(and the groups {list(GROUPS)})")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"free: {dup} named more than once")
    touched: dict[str, str] = {}
    for v in out:
        for p in v.powers:
            if p in touched:
                raise ValueError(f"free: {v.name} and {touched[p]} both move {p}; name one of them")
            touched[p] = v.name
    for v in out:
        v.bounds()  # a variable starting at 0 cannot be scaled: named before anything else
    return out


def _realize(base: Params, variables: Sequence[_Var], s: np.ndarray) -> Params:
    changes: dict[str, float] = {}
    for v, si in zip(variables, s):
        changes.update(v.apply(float(si)))
    return base.replace(**changes)


# ------------------------------------------------------------------------------------------------
# Identifiability
# ------------------------------------------------------------------------------------------------


def _variable_constant_jacobian(base: Params, variables: Sequence[_Var]) -> np.ndarray:
    """dk/ds (constants x m) at s = 1, each column relative (the change of k for a 1 % change
    of s)."""
    dk = _core.constants_jacobian(base)
    cols = []
    for v in variables:
        col = np.zeros(len(CONSTANT_NAMES))
        for p, d in v.dparams(1.0).items():
            col += dk[:, PARAM_NAMES.index(p)] * d
        cols.append(col)
    k = np.array(list(_core.identifiable_constants(base).values()))
    scale = np.where(np.abs(k) > 0, np.abs(k), 1.0)
    return np.column_stack(cols) / scale[:, None]


def _null_groups(matrix: np.ndarray, names: Sequence[str], rel_tol: float) -> list[list[str]]:
    """Names involved in each null direction of `matrix` (columns = names)."""
    norms = np.linalg.norm(matrix, axis=0)
    groups = [[names[j]] for j in np.flatnonzero(norms == 0.0)]
    live = np.flatnonzero(norms > 0.0)
    if live.size == 0:
        return groups
    m = matrix[:, live] / norms[live]
    _, sv, vt = np.linalg.svd(m, full_matrices=False)
    rank = int(np.sum(sv > rel_tol * sv[0]))
    null = vt[rank:]
    if null.size:
        involved = np.abs(null) > 0.05
        # union of null vectors sharing names
        sets: list[set[int]] = []
        for row in involved:
            s = set(np.flatnonzero(row))
            merged = [t for t in sets if t & s]
            for t in merged:
                s |= t
                sets.remove(t)
            sets.append(s)
        groups += [[names[live[i]] for i in sorted(s)] for s in sets]
    return groups


def _constants_of(names: Sequence[str], base: Params) -> list[str]:
    dk = _core.constants_jacobian(base)
    rows = set()
    for n in names:
        powers = GROUPS.get(n, {n: 1})
        for p in powers:
            rows |= set(np.flatnonzero(dk[:, PARAM_NAMES.index(p)] != 0.0))
    return [CONSTANT_NAMES[i] for i in sorted(rows)]


def _structural_message(groups: list[list[str]], base: Params) -> str:
    lines = ["the free parameters cannot all be identified: the model sees them only in combinations"]
    for g in groups:
        ks = _constants_of(g, base)
        if not ks:
            what = " and ".join(g)
            lines.append(f"  - {what} {'does' if len(g) == 1 else 'do'} not enter the model's dynamics at all "
                         f"({'the arm is modelled through J_r' if 'm_r' in g else 'no data can tell'}); "
                         "remove it from free (measure it if you need it)")
            continue
        combos = "; ".join(f"{k} = {CONSTANT_FORMULAS[k]}" for k in ks)
        advice = "; ".join(_ADVICE[k] for k in ks if k in _ADVICE) or "fix all but one of them"
        lines.append(f"  - {', '.join(g)} cannot be told apart: they enter only through {combos}. "
                     f"To fix: {advice}")
    lines.append("(or pass groups=True to fit the identifiable subset and report the combinations)")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# Simulation on an experiment's time stamps, with the output delay
# ------------------------------------------------------------------------------------------------


def _hermite(t_nodes: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, ...]:
    """Indices a and weights (w_p0, w_v0, w_p1, w_v1) of the cubic Hermite interpolation of a
    position at times tau from its values and rates at the nodes (tau inside the nodes)."""
    a = np.clip(np.searchsorted(t_nodes, tau, side="right") - 1, 0, t_nodes.size - 2)
    h = t_nodes[a + 1] - t_nodes[a]
    s = (tau - t_nodes[a]) / h
    s2, s3 = s * s, s * s * s
    return a, 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * h, -2 * s3 + 3 * s2, (s3 - s2) * h


def simulate(params: Params, experiment: Experiment, x0: Any, max_step: float | None = None) -> dict[str, np.ndarray]:
    """The model's angles on the experiment's time stamps from x0 with its voltage held and
    its sensor delay applied (what the fit compares with the measurements): {channel: array}."""
    max_step = max_step or 0.5 * experiment.sample_period
    x, _ = _core.simulate_sensitivities(params, [], np.asarray(x0, float), experiment.t, experiment.u, max_step)
    tau = np.maximum(experiment.t - experiment.delay, experiment.t[0])
    a, wp0, wv0, wp1, wv1 = _hermite(experiment.t, tau)
    return {ch: wp0 * x[a, i] + wv0 * x[a, i + 2] + wp1 * x[a + 1, i] + wv1 * x[a + 1, i + 2]
            for i, ch in enumerate(CHANNELS) if ch in experiment.y}


@dataclass
class _Segment:
    exp: int
    lo: int  # first sample index of the segment's time grid
    hi: int  # last sample index (inclusive; shared with the next segment)
    rows: np.ndarray  # sample indices whose delayed time falls in this segment
    interp: tuple  # Hermite (a, w...) relative to the segment grid
    x_cols: list[int | None]  # unknown index of each initial-state component (None: fixed)
    x_fixed: np.ndarray  # the fixed values (where x_cols is None)


class _BlockJacobian:
    """The residuals' Jacobian as dense row blocks over a few columns each (a segment's rows
    see the parameters and that segment's initial state only)."""

    def __init__(self, n_rows: int, n_cols: int) -> None:
        self.shape = (n_rows, n_cols)
        self.blocks: list[tuple[int, np.ndarray, np.ndarray]] = []

    def add(self, start: int, cols: list[int], block: np.ndarray) -> None:
        self.blocks.append((start, np.asarray(cols, dtype=np.intp), block))

    def gram(self, row_scale: np.ndarray | None = None) -> np.ndarray:
        """J^T J (with rows scaled by row_scale)."""
        g = np.zeros((self.shape[1], self.shape[1]))
        for start, cols, b in self.blocks:
            if row_scale is not None:
                b = b * row_scale[start:start + b.shape[0], None]
            g[np.ix_(cols, cols)] += b.T @ b
        return g

    def rmatvec(self, r: np.ndarray) -> np.ndarray:
        """J^T r."""
        out = np.zeros(self.shape[1])
        for start, cols, b in self.blocks:
            out[cols] += b.T @ r[start:start + b.shape[0]]
        return out

    def dense(self) -> np.ndarray:
        j = np.zeros(self.shape)
        for start, cols, b in self.blocks:
            j[start:start + b.shape[0], cols] += b
        return j


class _Problem:
    def __init__(self, experiments: list[Experiment], base: Params, variables: list[_Var], x0: Any,
                 segment: float | None, max_step: float | None) -> None:
        self.exps, self.base, self.vars = experiments, base, variables
        self.phys = sorted({p for v in variables for p in v.powers}, key=PARAM_NAMES.index)
        self.m = len(variables)
        self.sigma = {}
        for ch in CHANNELS:
            stds = [math.hypot(e.noise_std, e.quantization_std(ch)) for e in experiments if ch in e.y]
            self.sigma[ch] = max(max(stds, default=0.0), 1e-4)
        self.segments: list[_Segment] = []
        self.x_guess: list[float] = []
        self.max_step = max_step
        for k, e in enumerate(experiments):
            given = e.x0 if x0 is None else x0[k]
            vel = {ch: np.gradient(_smooth(e.y[ch]), e.t) for ch in e.y}
            n = e.t.size
            if segment is None:
                cuts = [0, n - 1]
            else:
                per = max(int(round(segment / e.sample_period)), 10)
                cuts = list(range(0, n - 1, per)) + [n - 1]
                if len(cuts) > 2 and cuts[-1] - cuts[-2] < per // 2:
                    cuts.pop(-2)
            tau = e.t - e.delay
            valid = tau >= e.t[0]
            for j in range(len(cuts) - 1):
                lo, hi = cuts[j], cuts[j + 1]
                last = j == len(cuts) - 2
                inside = valid & (tau >= e.t[lo]) & ((tau <= e.t[hi]) if last else (tau < e.t[hi]))
                rows = np.flatnonzero(inside)
                interp = _hermite(e.t[lo:hi + 1], tau[rows])
                guess = np.array([e.y["theta"][lo] if "theta" in e.y else 0.0,
                                  e.y["alpha"][lo] if "alpha" in e.y else math.pi,
                                  vel["theta"][lo] if "theta" in e.y else 0.0,
                                  vel["alpha"][lo] if "alpha" in e.y else 0.0])
                cols: list[int | None] = []
                fixed = guess.copy()
                for i in range(4):
                    if (j == 0 and given is not None) or (i == 0 and "theta" not in e.y):
                        cols.append(None)
                        if j == 0 and given is not None:
                            fixed[i] = float(np.asarray(given, float)[i])
                    else:
                        cols.append(self.m + len(self.x_guess))
                        self.x_guess.append(float(guess[i]))
                self.segments.append(_Segment(k, lo, hi, rows, interp, cols, fixed))
        self.n_unknown = self.m + len(self.x_guess)
        # Residual layout: per segment its channels' rows, then the defects.
        self.w_defect = {}
        n_rows = 0
        self.layout = []
        for si, sg in enumerate(self.segments):
            e = self.exps[sg.exp]
            for ch in e.channels:
                self.layout.append(("y", si, ch, n_rows, sg.rows.size))
                n_rows += sg.rows.size
            nxt = si + 1 < len(self.segments) and self.segments[si + 1].exp == sg.exp
            if nxt:
                comps = [i for i in range(4) if not (i == 0 and "theta" not in e.y)]
                self.layout.append(("d", si, comps, n_rows, len(comps)))
                n_rows += len(comps)
        self.n_rows = n_rows

    def states_of(self, z: np.ndarray, sg: _Segment) -> np.ndarray:
        return np.array([sg.x_fixed[i] if c is None else z[c] for i, c in enumerate(sg.x_cols)])

    def evaluate(self, z: np.ndarray, jacobian: bool) -> tuple[np.ndarray, _BlockJacobian | None]:
        params = _realize(self.base, self.vars, z[: self.m])
        free = self.phys if jacobian else []
        # d p / d s for each variable (columns of the physical sensitivities to combine)
        combine = np.zeros((len(self.phys), self.m))
        for j, v in enumerate(self.vars):
            for p, d in v.dparams(float(z[j])).items():
                combine[self.phys.index(p), j] = d
        r = np.empty(self.n_rows)
        jac = _BlockJacobian(self.n_rows, self.n_unknown) if jacobian else None
        sims = []
        for sg in self.segments:
            e = self.exps[sg.exp]
            x0 = self.states_of(z, sg)
            max_step = self.max_step or 0.5 * e.sample_period
            x, s = _core.simulate_sensitivities(params, free, x0, e.t[sg.lo:sg.hi + 1], e.u[sg.lo:sg.hi + 1],
                                                max_step)
            sims.append((x, s))
        pcols = list(range(self.m))
        for kind, si, what, start, count in self.layout:
            sg = self.segments[si]
            e = self.exps[sg.exp]
            x, s = sims[si]
            own = [(i, c) for i, c in enumerate(sg.x_cols) if c is not None]
            if kind == "y":
                i = CHANNELS.index(what)
                a, wp0, wv0, wp1, wv1 = sg.interp
                sim = wp0 * x[a, i] + wv0 * x[a, i + 2] + wp1 * x[a + 1, i] + wv1 * x[a + 1, i + 2]
                r[start:start + count] = (sim - e.y[what][sg.rows]) / self.sigma[what]
                if jacobian:
                    ds = (wp0[:, None] * s[a, i] + wv0[:, None] * s[a, i + 2] + wp1[:, None] * s[a + 1, i]
                          + wv1[:, None] * s[a + 1, i + 2]) / self.sigma[what]
                    block = np.hstack([ds[:, 4:] @ combine, ds[:, [i for i, _ in own]]])
                    jac.add(start, pcols + [c for _, c in own], block)
            else:
                comps = what
                nxt = self.segments[si + 1]
                x_next = self.states_of(z, nxt)
                w = self._defect_weights(e)
                r[start:start + count] = (x[-1, comps] - x_next[comps]) * w[comps]
                if jacobian:
                    ds = s[-1, comps] * w[comps][:, None]
                    nxt_cols = [(q, nxt.x_cols[i]) for q, i in enumerate(comps) if nxt.x_cols[i] is not None]
                    minus = np.zeros((count, len(nxt_cols)))
                    for k, (q, _) in enumerate(nxt_cols):
                        minus[q, k] = -w[comps[q]]
                    block = np.hstack([ds[:, 4:] @ combine, ds[:, [i for i, _ in own]], minus])
                    jac.add(start, pcols + [c for _, c in own] + [c for _, c in nxt_cols], block)
        return r, jac

    def _defect_weights(self, e: Experiment) -> np.ndarray:
        sig = min(self.sigma[ch] for ch in e.channels)
        # A mismatch of a tenth of the noise at a segment's joint costs like ten samples.
        return np.array([1.0, 1.0, e.sample_period * 10, e.sample_period * 10]) * 100.0 / sig

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.full(self.n_unknown, -np.inf)
        hi = np.full(self.n_unknown, np.inf)
        for j, v in enumerate(self.vars):
            lo[j], hi[j] = v.bounds()
        # States: the model's valid range (|angle| <= 1e6 rad, |rate| <= 1e4 rad/s).
        for sg in self.segments:
            for i, c in enumerate(sg.x_cols):
                if c is not None:
                    b = 1e6 if i < 2 else 1e4
                    lo[c], hi[c] = -b, b
        return lo, hi


def _smooth(y: np.ndarray, half: int = 4) -> np.ndarray:
    k = np.ones(2 * half + 1) / (2 * half + 1)
    pad = np.pad(y, half, mode="edge")
    return np.convolve(pad, k, mode="valid")


# ------------------------------------------------------------------------------------------------
# The result
# ------------------------------------------------------------------------------------------------


@dataclass
class Fit:
    """The result of `identify`: the fitted `params` (the starting set with the free values
    replaced), each free value with its standard error (`stderr`, from the Jacobian at the
    solution and the residuals' own variance per channel) and the correlation matrix of the
    free values, the fit per experiment and channel (`nrmse`: ||y - y_sim|| / ||y - mean y||),
    the residuals (rad; NaN at the first samples, whose delayed time precedes the log) and the
    simulated angles, the estimated initial states, and the model
    constants (the identifiable combinations) with their standard errors."""

    params: Params
    free: list[str]
    values: dict[str, float]
    stderr: dict[str, float]
    correlation: np.ndarray
    nrmse: dict[str, dict[str, float]]
    residuals: dict[str, dict[str, np.ndarray]]
    simulated: dict[str, dict[str, np.ndarray]]
    x0: dict[str, np.ndarray]
    constants: dict[str, tuple[float, float]]
    condition: float
    cost: float
    nfev: int
    njev: int
    message: str
    experiments: list[Experiment] = field(repr=False)
    dropped: list[list[str]] = field(default_factory=list)

    def __repr__(self) -> str:
        vals = ", ".join(f"{n}={self.values[n]:.4g}+-{self.stderr[n]:.2g}" for n in self.free)
        worst = max((v for chans in self.nrmse.values() for v in chans.values()), default=float("nan"))
        return f"<Fit of {len(self.experiments)} experiment(s): {vals}; worst NRMSE {100 * worst:.3g} %>"

    def table(self) -> str:
        """The fitted values as a Markdown table (value, standard error, relative)."""
        lines = ["| parameter | value | std. error | rel. | unit |", "|---|---|---|---|---|"]
        for n in self.free:
            v, se = self.values[n], self.stderr[n]
            unit = _ROW[n]["unit"] if n in _ROW else ""
            lines.append(f"| `{n}` | {v:.6g} | {se:.3g} | {100 * se / abs(v):.2g} % | {unit} |")
        return "\n".join(lines)

    def report(self) -> str:
        """A Markdown report: the table, the correlations, the fit per experiment and channel,
        and the identifiable combinations of the parameters."""
        out = ["# Identification report", "", f"Solver: {self.message} ({self.nfev} evaluations, "
               f"{self.njev} Jacobians); sensitivity condition number {self.condition:.3g}.", "",
               "## Fitted parameters", "", self.table(), ""]
        if len(self.free) > 1:
            out += ["## Correlations", "", "| | " + " | ".join(self.free) + " |",
                    "|---" * (len(self.free) + 1) + "|"]
            for i, n in enumerate(self.free):
                out.append(f"| `{n}` | " + " | ".join(f"{c:+.3f}" for c in self.correlation[i]) + " |")
            out.append("")
        out += ["## Fit per experiment", "", "| experiment | channel | NRMSE | RMS residual (rad) |",
                "|---|---|---|---|"]
        for name, chans in self.nrmse.items():
            for ch, v in chans.items():
                rms = float(np.sqrt(np.nanmean(self.residuals[name][ch] ** 2)))  # NaN: before the delay's first sample
                out.append(f"| {name} | {ch} | {100 * v:.3g} % | {rms:.3g} |")
        out += ["", "## Model constants (identifiable combinations)", "", "| constant | value | std. error | formula |",
                "|---|---|---|---|"]
        for k, (v, se) in self.constants.items():
            out.append(f"| `{k}` | {v:.6g} | {se:.3g} | {CONSTANT_FORMULAS[k]} |" if se > 0 else
                       f"| `{k}` | {v:.6g} | (held) | {CONSTANT_FORMULAS[k]} |")
        if self.dropped:
            out += ["", "Dropped from the free set as not identifiable: "
                    + "; ".join(", ".join(g) for g in self.dropped)]
        return "\n".join(out) + "\n"

    def params_toml(self) -> str:
        """The fitted parameters as a TOML table a scenario can name (``params = "params.toml"``)."""
        return self.params.to_toml("rotpen identified parameters (rotpen identify); every value in SI units")

    def write(self, out_dir: str | Path, figures: bool = True) -> list[Path]:
        """Writes params.toml, report.md and (``figures``) fit_EXPERIMENT.png per experiment
        (measured against simulated, and the residuals, per channel) into out_dir."""
        from .record import write_atomic

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = [write_atomic(out / "params.toml", lambda f: f.write(self.params_toml())),
                 write_atomic(out / "report.md", lambda f: f.write(self.report()))]
        if figures:
            paths += self.plot(out)
        return paths

    def plot(self, out_dir: str | Path) -> list[Path]:
        """One PNG per experiment in ``out_dir``: measured against simulated for each channel,
        and below it the residuals (with the encoder's half-count band); returns the paths.
        Drawn on Figure objects, so pyplot's backend is left alone."""
        from . import figures
        from .record import file_stem

        paths = []
        for e in self.experiments:
            chans = e.channels
            fig = figures.new_figure(figsize=(6.5 * len(chans), 5.5), layout="constrained")
            axes = fig.subplots(2, len(chans), sharex=True, squeeze=False)
            for j, ch in enumerate(chans):
                ax, axr = axes[0, j], axes[1, j]
                ax.plot(e.t, e.y[ch], ".", ms=2, color="0.4", label="measured")
                ax.plot(e.t, self.simulated[e.name][ch], "-", lw=1.2, color="C3", label="simulated (fit)")
                ax.set_ylabel(f"{ch} (rad)")
                ax.set_title(f"{e.name}: {ch}, NRMSE {100 * self.nrmse[e.name][ch]:.2g} %")
                ax.legend(loc="best", fontsize=8)
                axr.plot(e.t, self.residuals[e.name][ch], lw=0.8, color="C0")
                axr.axhline(0.0, color="k", lw=0.5)
                if e.counts.get(ch):
                    half = math.pi / e.counts[ch]
                    for sign in (1, -1):
                        axr.axhline(sign * half, color="0.5", lw=0.8, ls="--",
                                    label="+-half an encoder count" if sign > 0 else None)
                    axr.legend(loc="upper right", fontsize=8)
                axr.set_ylabel(f"{ch} residual (rad)")
                axr.set_xlabel("t (s)")
            paths.append(figures.save(fig, Path(out_dir) / f"fit_{file_stem(e.name)}.png"))
        return paths


# ------------------------------------------------------------------------------------------------
# identify
# ------------------------------------------------------------------------------------------------


@contextmanager
def _one_blas_thread():
    """Runs the block with OpenBLAS (numpy's and SciPy's wheels) on one thread, restoring it
    after. The fit's dense algebra is on matrices of a few hundred columns, where threads only
    add synchronization; on a loaded machine that made the same fit six times slower.
    Best effort: another BLAS, or none found, is left alone."""
    import ctypes
    import glob
    import os

    import numpy
    import scipy

    libs = []
    for pkg in (numpy, scipy):
        folder = os.path.join(os.path.dirname(os.path.dirname(pkg.__file__)), f"{pkg.__name__}.libs")
        for path in glob.glob(os.path.join(folder, "libscipy_openblas*.so")):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for suffix in ("64_", ""):
                get = getattr(lib, f"scipy_openblas_get_num_threads{suffix}", None)
                set_ = getattr(lib, f"scipy_openblas_set_num_threads{suffix}", None)
                if get is not None and set_ is not None:
                    libs.append((get, set_, get()))
                    set_(1)
                    break
    try:
        yield
    finally:
        for _, set_, n in libs:
            set_(n)


def _experiments(experiments: Any) -> list[Experiment]:
    if isinstance(experiments, Experiment):
        return [experiments]
    if isinstance(experiments, (str, bytes)) or not isinstance(experiments, Iterable):
        raise ValueError(f"experiments must be an Experiment or a list of them, got {type(experiments).__name__}")
    exps = list(experiments)
    if not exps:
        raise ValueError("experiments: give at least one Experiment")
    for i, e in enumerate(exps):
        if not isinstance(e, Experiment):
            raise ValueError(f"experiments[{i}] must be a rotpen.Experiment, got {type(e).__name__}")
    names = [e.name for e in exps]
    if len(set(names)) != len(names):
        # Names key the results: make repeated ones unique.
        seen: dict[str, int] = {}
        for e in exps:
            c = seen.get(e.name, 0)
            seen[e.name] = c + 1
        counter: dict[str, int] = {}
        renamed = []
        for e in exps:
            if seen[e.name] > 1:
                counter[e.name] = counter.get(e.name, 0) + 1
                e = _renamed(e, f"{e.name}#{counter[e.name]}")
            renamed.append(e)
        exps = renamed
    return exps


def _renamed(e: Experiment, name: str) -> Experiment:
    import copy

    c = copy.copy(e)
    c.name = name
    return c


def _check_inputs(exps: list[Experiment], params: Params, control_period: float | None) -> None:
    for e in exps:
        peak = int(np.argmax(np.abs(e.u)))
        if abs(e.u[peak]) > params.V_max * (1 + 1e-9):
            raise ValueError(f"experiment {e.name!r}: the voltage u reaches {e.u[peak]:g} V at t = {e.t[peak]:g} s, "
                             f"beyond the model's range V_max = {params.V_max:g} V (check the units, or set "
                             "params V_max to the rig's limit)")
        period = control_period if control_period is not None else e.sample_period
        if e.duration < period:
            raise ValueError(f"experiment {e.name!r} lasts {e.duration:g} s, shorter than a control period "
                             f"({period:g} s)")


def _identify(experiments: Any, params: Params | None = None, free: Sequence[str] = ("J_p", "B_p", "B_r"), *,
             x0: Sequence[Any] | None = None, segment: float | None = 1.0, groups: bool = False,
             max_step: float | None = None, control_period: float | None = None, jacobian: str = "sensitivity",
             max_nfev: int = 100, tol: float = 1e-10) -> Fit:
    """Fits the `free` parameters of `params` (default: the paper's set, the starting values
    and everything held) to the experiments; returns a `Fit`.

    ``free`` names table parameters or the groups of `GROUPS` ("kv": the motor's volts to
    torque, "br_eff": back-EMF plus arm damping). ``x0``: one initial state per experiment
    (default: each experiment's own ``x0``, else estimated). ``segment``: the multiple-shooting
    segment length in seconds (None: single shooting). ``groups``: when the free set is not
    identifiable, fit its identifiable subset and report the combinations instead of raising
    `IdentifiabilityError`. ``jacobian``: "sensitivity" (Rust forward sensitivities) or
    "2-point" (SciPy's finite differences, for comparison). ``max_step``: the fit's RK4 step
    (default half the sample period)."""
    from scipy.optimize import least_squares

    base = Params.paper() if params is None else params
    if not isinstance(base, Params):
        raise ValueError(f"params must be a rotpen.Params, got {type(base).__name__}")
    exps = _experiments(experiments)
    variables = _variables(free, base)
    if jacobian not in ("sensitivity", "2-point"):
        raise ValueError(f"jacobian must be 'sensitivity' or '2-point', got {jacobian!r}")
    if not isinstance(groups, bool):
        raise ValueError(f"groups must be True or False, got {groups!r}")
    if segment is not None and (isinstance(segment, bool) or not isinstance(segment, (int, float))
                                or not math.isfinite(segment) or segment <= 0):
        raise ValueError(f"segment must be a positive number of seconds or None, got {segment!r}")
    if max_step is not None and (isinstance(max_step, bool) or not isinstance(max_step, (int, float))
                                 or not (0 < max_step < math.inf)):
        raise ValueError(f"max_step must be a positive number of seconds, got {max_step!r}")
    if x0 is not None:
        if len(x0) != len(exps):
            raise ValueError(f"x0: give one initial state per experiment ({len(exps)}), got {len(x0)}")
    _check_inputs(exps, base, control_period)
    for e in exps:
        for ch in e.channels:
            if not np.all(np.abs(e.y[ch]) <= 1e6):
                raise ValueError(f"experiment {e.name!r}: column {ch!r} leaves the model's angle range "
                                 "(|angle| <= 1e6 rad)")

    dropped: list[list[str]] = []
    # 1. Structural: does the model see each free variable separately? (rank of dk/ds)
    names = [v.name for v in variables]
    structural = _null_groups(_variable_constant_jacobian(base, variables), names, 1e-10)
    if structural:
        if not groups:
            raise IdentifiabilityError(_structural_message(structural, base), structural)
        variables, dropped = _reduce(variables, structural, base)

    problem = _Problem(exps, base, variables, x0, segment, max_step)
    z0 = np.concatenate([np.ones(len(variables)), problem.x_guess])
    # 2. From the data: the sensitivity matrix's rank once the initial states are projected out.
    _, j0 = problem.evaluate(z0, True)
    cond, data_groups = _data_rank(j0, len(variables), [v.name for v in variables])
    if data_groups:
        if not groups:
            raise IdentifiabilityError(
                "these experiments cannot identify every free parameter: the sensitivity matrix is rank deficient "
                f"(condition number {cond:.3g}); "
                + "; ".join(f"{', '.join(g)} cannot be told apart" for g in data_groups)
                + ". Add an experiment that excites them (a chirp or PRBS for the arm and motor, a free swing for "
                  "the pendulum), fix some of them, or pass groups=True", data_groups)
        keep = [v for v in variables if not any(v.name in g[1:] for g in data_groups)]
        dropped += [g[1:] for g in data_groups]
        variables = keep
        problem = _Problem(exps, base, variables, x0, segment, max_step)
        z0 = np.concatenate([np.ones(len(variables)), problem.x_guess])

    lo, hi = problem.bounds()
    z0 = np.clip(z0, lo, hi)
    cache: dict[bytes, tuple] = {}

    def compressed(z):
        # The problem as the square system it is to a Gauss-Newton solver: with
        # J^T J = R^T R, the residuals [c, rho] (R^T c = J^T r, rho^2 = |r|^2 - |c|^2) have
        # the same cost, gradient J^T r and Gauss-Newton matrix at z, so SciPy's trust region
        # works on (m + 1) rows instead of the tall, block-sparse J (whose dense SVD would
        # cost more than the simulations).
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            r, j = problem.evaluate(z, True)
            w, v = np.linalg.eigh(j.gram())
            keep = w > w[-1] * 1e-15
            rt = (v[:, keep] * np.sqrt(w[keep])).T
            c = (v[:, keep].T @ j.rmatvec(r)) / np.sqrt(w[keep])
            rho = math.sqrt(max(float(r @ r) - float(c @ c), 0.0))
            cache[key] = (np.append(c, rho), np.vstack([rt, np.zeros((1, j.shape[1]))]))
        return cache[key]

    def plain(z):
        return problem.evaluate(z, False)[0]

    if jacobian == "sensitivity":
        fun, jac = (lambda z: compressed(z)[0]), (lambda z: compressed(z)[1])
    else:
        fun, jac = plain, "2-point"

    try:
        sol = least_squares(fun, z0, jac=jac, bounds=(lo, hi), x_scale="jac", method="trf", max_nfev=max_nfev,
                            xtol=tol, ftol=tol, gtol=tol)
    except ValueError as e:
        if "valid state range" in str(e):
            raise ValueError(f"the fit diverged: a simulation left the model's valid range ({e}); start from "
                             "parameters closer to the rig's, or shorten segment") from None
        raise
    return _result(problem, sol, exps, dropped)


def identify(experiments: Any, params: Params | None = None, free: Sequence[str] = ("J_p", "B_p", "B_r"),
             **options: Any) -> Fit:
    with _one_blas_thread():
        return _identify(experiments, params, free, **options)


identify.__doc__ = _identify.__doc__


def _reduce(variables: list[_Var], structural: list[list[str]], base: Params) -> tuple[list[_Var], list[list[str]]]:
    """The identifiable subset: per unidentifiable group, its group variable when one exists
    (kv, br_eff), else its first member; members not entering the model dropped."""
    keep = list(variables)
    dropped = []
    for g in structural:
        ks = _constants_of(g, base)
        members = [v for v in keep if v.name in g]
        if not ks:
            keep = [v for v in keep if v.name not in g]
            dropped.append(g)
            continue
        repl = [k for k in ks if k in GROUPS]
        keep = [v for v in keep if v.name not in g]
        if repl and all(not (set(GROUPS[r]) & {p for v in keep for p in v.powers}) for r in repl):
            keep += [_Var(r, base, dict(GROUPS[r])) for r in repl[: len(members) - 1 or 1]]
        else:
            keep.append(members[0])
        dropped.append(g)
    return keep, dropped


def _data_rank(jac: _BlockJacobian, m: int, names: list[str], row_scale: np.ndarray | None = None
               ) -> tuple[float, list[list[str]]]:
    """Condition number and null groups of the parameters' sensitivities once the initial
    states are projected out (the Schur complement of the Gram matrix J^T J: small, so the
    test costs one product of the tall Jacobian)."""
    g = jac.gram(row_scale)
    gpp, gps, gss = g[:m, :m], g[:m, m:], g[m:, m:]
    schur = gpp - gps @ np.linalg.pinv(gss, rcond=1e-13, hermitian=True) @ gps.T if gss.size else gpp
    d = np.sqrt(np.clip(np.diag(schur), 0.0, None))
    zero = np.flatnonzero(d <= 1e-300)
    if zero.size:
        return math.inf, [[names[j]] for j in zero]
    s = schur / np.outer(d, d)
    w, v = np.linalg.eigh(s)
    w = np.clip(w, 0.0, None)
    sv = np.sqrt(w[::-1])
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    # A square root of the normalized Schur complement has the same null space as the
    # projected sensitivities.
    root = (v * np.sqrt(w)) @ v.T
    groups = _null_groups(root, names, 1e-6)
    return cond, groups


def _result(problem: _Problem, sol, exps: list[Experiment], dropped) -> Fit:
    variables = problem.vars
    m = len(variables)
    z = sol.x
    params = _realize(problem.base, variables, z[:m])
    r, j = problem.evaluate(z, True)
    # Per-channel noise from the residuals themselves (rad), to weight the covariance.
    resid: dict[str, dict[str, np.ndarray]] = {}
    simulated: dict[str, dict[str, np.ndarray]] = {}
    x0s: dict[str, np.ndarray] = {}
    for e in exps:
        resid[e.name] = {ch: np.full(e.t.size, np.nan) for ch in e.channels}
        simulated[e.name] = {ch: np.full(e.t.size, np.nan) for ch in e.channels}
    ss = {ch: [0.0, 0] for ch in CHANNELS}
    for kind, si, what, start, count in problem.layout:
        if kind != "y":
            continue
        sg = problem.segments[si]
        e = exps[sg.exp]
        raw = r[start:start + count] * problem.sigma[what]
        resid[e.name][what][sg.rows] = raw
        simulated[e.name][what][sg.rows] = e.y[what][sg.rows] + raw
        ss[what][0] += float(raw @ raw)
        ss[what][1] += count
    for sg in problem.segments:
        e = exps[sg.exp]
        if e.name not in x0s:
            x0s[e.name] = problem.states_of(z, sg)
    n_obs = sum(c for _, c in ss.values())
    dof = max(n_obs - problem.n_unknown, 1)
    sigma_hat = {ch: math.sqrt(s / max(c, 1) * n_obs / dof) if c else 1.0 for ch, (s, c) in ss.items()}
    # Reweight the Jacobian's rows: the fit's sigma to the residuals' own.
    row_scale = np.ones(problem.n_rows)
    for kind, _si, what, start, count in problem.layout:
        if kind == "y":
            row_scale[start:start + count] = problem.sigma[what] / sigma_hat[what]
    cov_full = np.linalg.pinv(j.gram(row_scale), rcond=1e-15, hermitian=True)
    cov = cov_full[:m, :m]
    scales = np.array([v.base[next(iter(v.powers))] if len(v.powers) == 1 else 1.0 for v in variables])
    values, stderr = {}, {}
    for i, v in enumerate(variables):
        if v.name in GROUPS:
            k = _core.identifiable_constants(params)[v.name]
            # the constant is proportional to s (kv) or affine in it (br_eff); its SE from s's
            dk = _constant_derivative(problem.base, v, float(z[i]))
            values[v.name], stderr[v.name] = k, abs(dk) * math.sqrt(cov[i, i])
        else:
            values[v.name] = float(params[v.name])
            stderr[v.name] = float(scales[i] * math.sqrt(max(cov[i, i], 0.0)))
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(d, d)
    nrmse = {}
    for e in exps:
        nrmse[e.name] = {}
        for ch in e.channels:
            ok = np.isfinite(resid[e.name][ch])
            y = e.y[ch][ok]
            nrmse[e.name][ch] = float(np.linalg.norm(resid[e.name][ch][ok]) / max(np.linalg.norm(y - y.mean()), 1e-300))
    constants = _constants_with_errors(problem.base, variables, z[:m], cov)
    cond, _ = _data_rank(j, m, [v.name for v in variables])
    return Fit(params=params, free=[v.name for v in variables], values=values, stderr=stderr, correlation=corr,
               nrmse=nrmse, residuals=resid, simulated=simulated, x0=x0s, constants=constants, condition=cond,
               cost=float(sol.cost), nfev=int(sol.nfev), njev=int(sol.njev or 0), message=str(sol.message),
               experiments=exps, dropped=dropped)


def _constant_derivative(base: Params, v: _Var, s: float) -> float:
    p = base.replace(**v.apply(s))
    dk = _core.constants_jacobian(p)
    k = CONSTANT_NAMES.index(v.name)
    return float(sum(dk[k, PARAM_NAMES.index(n)] * d for n, d in v.dparams(s).items()))


def _constants_with_errors(base: Params, variables: list[_Var], s: np.ndarray, cov: np.ndarray) -> dict:
    p = _realize(base, variables, s)
    k = _core.identifiable_constants(p)
    dk = _core.constants_jacobian(p)
    dks = np.zeros((len(CONSTANT_NAMES), len(variables)))
    for j, v in enumerate(variables):
        for n, d in v.dparams(float(s[j])).items():
            dks[:, j] += dk[:, PARAM_NAMES.index(n)] * d
    cov_k = dks @ cov @ dks.T
    return {name: (float(k[name]), float(math.sqrt(max(cov_k[i, i], 0.0)))) for i, name in enumerate(CONSTANT_NAMES)}
