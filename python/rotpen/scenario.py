"""Scenarios: the paper's experiments as editable TOML files, run wholly in Rust.

A scenario names the plant parameters, the controller (designed here with python-control),
the estimator, the reference, the sensor and the swing-up. `load` merges a file over the
defaults below, `build` turns it into the Rust loop configuration, `run` runs it and returns a
`Run` with every signal and the metrics.
"""

from __future__ import annotations

import copy
import csv
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _core, design
from .model import linearize
from .params import PARAM_NAMES, Params

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).parent / "scenarios"
DEG = np.pi / 180.0

#: Every field a scenario may set, with the paper's values as defaults.
DEFAULTS: dict[str, Any] = {
    "name": "custom",
    "title": "",
    "description": "",
    "figures": [],
    "duration": 20.0,
    "dt": 1e-3,
    "plant_substeps": 2,
    "x0": [0.0, 0.0, 0.0, 0.0],
    "params": {"preset": "paper"},
    "controller": {
        "type": "state_feedback",  # or "none": open loop, only the pulses drive the plant
        "overshoot": 0.05,
        "settling_time": 2.0,
        "extra_poles": [-30.0, -40.0],
        "K": None,  # an explicit gain overrides the design
        "v_max": None,  # None: the motor limit params.V_max
        "feedback": "true",  # "true" state, "measured" angles + true rates, or "estimate"
    },
    "reference": {
        "waypoints_deg": [30.0, -60.0, 45.0, -30.0],
        "position_tol_deg": 3.0,
        "alpha_tol_deg": 3.0,
        "speed_tol": 0.1,
        "hold_time": 3.0,
        "filter_bandwidth": 5.0,
    },
    "sensor": {"noise_std": [0.0, 0.0], "quantization": 0.0, "seed": 1},
    "estimator": {
        "type": "none",  # "linear", "nonlinear" or "ekf"
        "poles": [-4.0, -4.5, -5.0, -5.5],
        "L": None,  # an explicit linear observer gain overrides the design
        "x0": [0.0, 0.0, 0.0, 0.0],
        "substeps": 1,
        "ekf_q": [1e-6, 1e-6, 1e-2, 1e-2],
        "ekf_r": [1e-4, 1e-4],
        "ekf_p0": [1.0, 1.0, 1.0, 1.0],
    },
    "swing_up": {
        "enabled": False,
        "mu": 1000.0,
        "u_max": 6.0,
        "catch_angle_deg": 10.0,
        "catch_energy_tol": 0.1,
        "catch_max_arm_speed": 4.0,
        "release_angle_deg": 30.0,
        "paper_switch": False,  # True: the paper's bare |alpha| < 10 deg switch
    },
    "pulses": [],  # [{start, duration, amplitude}] volts added to the plant input
    "compare_linear": False,  # also simulate the linearization (Fig. 3)
}


def available() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _merge(base: dict, over: dict, path: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        where = f"{path}{key}"
        if key not in base:
            if path == "params.":
                if key not in PARAM_NAMES:
                    raise ValueError(f"unknown parameter {where!r}; known: {list(PARAM_NAMES)}")
                out[key] = value
                continue
            raise ValueError(f"unknown scenario field {where!r}")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ValueError(f"scenario field {where!r} must be a table")
            out[key] = _merge(base[key], value, where + ".")
        else:
            out[key] = value
    return out


def load(scenario: str | Path | dict) -> dict:
    """A complete scenario dict from a shipped name, a TOML path, or a (partial) dict."""
    if isinstance(scenario, dict):
        data = scenario
    else:
        path = Path(scenario)
        if not path.suffix and not path.exists():
            path = SCENARIO_DIR / f"{scenario}.toml"
        if not path.exists():
            raise ValueError(f"no scenario {str(scenario)!r}; shipped: {available()}")
        with open(path, "rb") as f:
            data = tomllib.load(f)
        data.setdefault("name", path.stem)
    return _merge(DEFAULTS, data)


def params_of(sc: dict) -> Params:
    p = dict(sc["params"])
    preset = p.pop("preset", "paper")
    if preset not in ("paper", "table1"):
        raise ValueError(f"params.preset must be 'paper' or 'table1', got {preset!r}")
    base = Params.paper() if preset == "paper" else Params.table1()
    return base.replace(**p) if p else base


@dataclass
class Design:
    """The gains a scenario runs with, and where they came from."""

    K: np.ndarray | None
    controller_poles: np.ndarray | None
    L: np.ndarray | None
    observer_poles: np.ndarray
    A: np.ndarray
    B: np.ndarray


def design_gains(sc: dict, params: Params) -> Design:
    sys_ = linearize(params)
    ctl = sc["controller"]
    K = poles = None
    if ctl["type"] == "state_feedback":
        if ctl["K"] is not None:
            K = np.asarray(ctl["K"], dtype=float).reshape(1, 4)
        else:
            poles = design.poles_from_specs(ctl["overshoot"], ctl["settling_time"], ctl["extra_poles"])
            K = design.state_feedback(sys_, poles)
    elif ctl["type"] != "none":
        raise ValueError(f"controller.type must be 'state_feedback' or 'none', got {ctl['type']!r}")
    est = sc["estimator"]
    obs_poles = np.asarray(est["poles"], dtype=complex)
    L = None
    if est["type"] == "linear":
        L = np.asarray(est["L"], dtype=float) if est["L"] is not None else design.observer_gain(sys_, obs_poles)
    return Design(K, poles, L, obs_poles, np.asarray(sys_.A), np.asarray(sys_.B))


def build(sc: dict, params: Params | None = None) -> tuple[Params, Design, dict]:
    """(params, gains, the Rust loop configuration) for a complete scenario dict."""
    params = params or params_of(sc)
    g = design_gains(sc, params)
    ctl, est, ref, sen, sw = (sc[k] for k in ("controller", "estimator", "reference", "sensor", "swing_up"))
    v_max = float(params.V_max if ctl["v_max"] is None else ctl["v_max"])
    dt = float(sc["dt"])
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0, got {dt}")
    duration = float(sc["duration"])
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0, got {duration}")
    cfg: dict[str, Any] = {
        "dt": dt,
        "steps": int(round(duration / dt)),
        "plant_substeps": int(sc["plant_substeps"]),
        "x0": [float(v) for v in sc["x0"]],
        "noise_std": sen["noise_std"],
        "quantization": sen["quantization"],
        "seed": int(sen["seed"]),
        "v_max": v_max,
        "feedback": ctl["feedback"],
        "estimator": est["type"],
        "estimator_x0": est["x0"],
        "estimator_substeps": int(est["substeps"]),
        "reference": {
            "waypoints": [w * DEG for w in ref["waypoints_deg"]],
            "position_tol": ref["position_tol_deg"] * DEG,
            "alpha_tol": ref["alpha_tol_deg"] * DEG,
            "speed_tol": ref["speed_tol"],
            "hold_time": ref["hold_time"],
            "filter_bandwidth": ref["filter_bandwidth"],
        },
        "pulses": [[p["start"], p["duration"], p["amplitude"]] for p in sc["pulses"]],
    }
    if g.K is not None:
        cfg["K"] = g.K.ravel().tolist()
    if est["type"] == "linear":
        cfg.update(A=g.A, B=g.B.ravel(), L=g.L)
    elif est["type"] == "nonlinear":
        cfg["observer_poles"] = list(g.observer_poles)
    elif est["type"] == "ekf":
        cfg.update(ekf_q=est["ekf_q"], ekf_r=est["ekf_r"], ekf_p0=est["ekf_p0"])
    if sw["enabled"]:
        catch = sw["catch_angle_deg"] * DEG
        cfg["swing_up"] = {
            "mu": sw["mu"],
            "u_max": sw["u_max"],
            "v_max": v_max,
            "catch_angle": catch,
            "catch_energy_tol": float("inf") if sw["paper_switch"] else sw["catch_energy_tol"],
            "catch_max_arm_speed": float("inf") if sw["paper_switch"] else sw["catch_max_arm_speed"],
            "release_angle": catch if sw["paper_switch"] else sw["release_angle_deg"] * DEG,
        }
    return params, g, cfg


COLUMNS: tuple[str, ...] = tuple(_core.LOOP_COLUMNS)


@dataclass
class Run:
    """One scenario run: the scenario, its gains, every signal, and the metrics."""

    scenario: dict
    params: Params
    gains: Design
    data: dict[str, np.ndarray]
    info: dict
    metrics: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.scenario["name"]

    def __getitem__(self, column: str) -> np.ndarray:
        return self.data[column]

    def csv_columns(self) -> list[str]:
        cols = ["t", "theta", "alpha", "theta_dot", "alpha_dot", "u", "theta_ref"]
        if self.scenario["estimator"]["type"] != "none":
            cols += ["theta_hat", "alpha_hat", "theta_dot_hat", "alpha_dot_hat"]
        if self.scenario["estimator"]["type"] != "none" or any(self.scenario["sensor"]["noise_std"]):
            cols += ["y_theta", "y_alpha"]
        if self.scenario["swing_up"]["enabled"]:
            cols += ["mode"]
        cols += ["waypoint"]
        cols += [c for c in self.data if c.endswith("_lin")]
        return cols

    def write(self, out_dir: str | Path, figures: bool = True) -> list[Path]:
        """Writes NAME.csv, NAME.json and the scenario's figures into out_dir."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        cols = self.csv_columns()
        csv_path = out / f"{self.name}.csv"
        with open(csv_path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            block = np.column_stack([self.data[c] for c in cols])
            for row in block:
                w.writerow([repr(float(v)) for v in row])
        json_path = out / f"{self.name}.json"
        with open(json_path, "w") as f:
            json.dump({"scenario": self.scenario, "gains": _gains_json(self.gains), "info": self.info,
                       "metrics": self.metrics}, f, indent=2, default=_json_default)
        paths = [csv_path, json_path]
        if figures:
            from .figures import draw

            paths += draw(self, out)
        return paths


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return _json_default(o.tolist()) if o.dtype.kind == "c" else o.tolist()
    if isinstance(o, (complex, np.complexfloating)):
        return [float(np.real(o)), float(np.imag(o))]
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, list):
        return [_json_default(v) if isinstance(v, (complex, np.generic)) else v for v in o]
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _gains_json(g: Design) -> dict:
    def c(v):
        return None if v is None else [[float(np.real(x)), float(np.imag(x))] for x in np.ravel(v)]

    return {
        "K": None if g.K is None else g.K.ravel().tolist(),
        "controller_poles": c(g.controller_poles),
        "L": None if g.L is None else g.L.tolist(),
        "observer_poles": c(g.observer_poles),
    }


def _linear_response(g: Design, x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    from scipy.linalg import expm

    m = expm(np.block([[g.A, g.B], [np.zeros((1, 5))]]) * dt)
    ad, bd = m[:4, :4], m[:4, 4]
    x = np.array(x0, dtype=float)
    out = np.empty((u.size, 4))
    for k, uk in enumerate(u):
        out[k] = x
        x = ad @ x + bd * uk
    return out


def run(scenario: str | Path | dict, params: Params | None = None) -> Run:
    """Runs a scenario (shipped name, TOML path or dict) and computes its metrics."""
    from .metrics import compute

    sc = load(scenario)
    params, g, cfg = build(sc, params)
    rows, info = _core.run_loop(params, cfg)
    if rows.shape[0] == 0:
        raise ValueError(f"scenario {sc['name']!r} did not run: {info['error']}")
    data = {name: rows[:, i].copy() for i, name in enumerate(COLUMNS)}
    if sc["compare_linear"]:
        lin = _linear_response(g, np.asarray(sc["x0"]), data["u"], sc["dt"])
        for i, n in enumerate(("theta", "alpha", "theta_dot", "alpha_dot")):
            data[f"{n}_lin"] = lin[:, i]
    r = Run(sc, params, g, data, dict(info))
    r.metrics = compute(r)
    return r
