"""The numbers a control engineer reads off a run, and the paper's requirements (Sec. V-A)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .scenario import Run

DEG = np.pi / 180.0
#: The paper's requirements: |alpha| < 15 deg, |V| < 6 V, 5 % overshoot, 2 s settling.
REQUIREMENTS = {"max_alpha_deg": 15.0, "max_voltage": 6.0, "overshoot": 0.05, "settling_time": 2.0}
SETTLING_BAND = 0.02


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    w = np.mod(np.asarray(a) + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def waypoint_metrics(t: np.ndarray, theta: np.ndarray, index: np.ndarray, waypoints: np.ndarray) -> list[dict]:
    """Per waypoint: when it became active, whether it was left for the next (reached), the
    overshoot beyond it (fraction of the step) and the 2 % settling time from its start."""
    out = []
    valid = np.isfinite(index)
    for i, wp in enumerate(waypoints):
        active = np.nonzero(valid & (index == i))[0]
        if active.size == 0:
            out.append({"index": i, "waypoint_deg": float(wp / DEG), "started": None, "reached": False})
            continue
        k0, k1 = active[0], active[-1]
        prev = waypoints[i - 1] if i > 0 else theta[k0]
        step = wp - prev
        seg_t, seg = t[k0 : k1 + 1], theta[k0 : k1 + 1]
        err = seg - wp
        overshoot = float(max(0.0, np.max(np.sign(step) * err)) / abs(step)) if step != 0 else 0.0
        outside = np.nonzero(np.abs(err) > SETTLING_BAND * abs(step))[0]
        if outside.size == 0:
            settling = 0.0
        elif outside[-1] == seg.size - 1:
            settling = None  # never settled within the band
        else:
            settling = float(seg_t[outside[-1] + 1] - seg_t[0])
        out.append(
            {
                "index": i,
                "waypoint_deg": float(wp / DEG),
                "started": float(t[k0]),
                "reached": bool(i + 1 < len(waypoints) and np.any(index == i + 1)),
                "step_deg": float(step / DEG),
                "overshoot": overshoot,
                "settling_time": settling,
            }
        )
    return out


def compute(run: Run) -> dict[str, Any]:
    d, sc = run.data, run.scenario
    t = d["t"]
    m: dict[str, Any] = {"steps": int(t.size), "error": run.info.get("error"),
                         "reference_finished": bool(run.info.get("reference_finished"))}
    m["max_abs_u"] = float(np.max(np.abs(d["u"])))
    alpha_w = wrap(d["alpha"])
    balance_from = 0
    swing = sc["swing_up"]["enabled"]
    if swing:
        mode = d["mode"]
        caught = np.nonzero(mode == 1)[0]
        m["caught"] = bool(caught.size)
        m["catch_time"] = float(t[caught[0]]) if caught.size else None
        if caught.size:
            after = mode[caught[0] :]
            m["lost_after_catch"] = bool(np.any(after == 0) or np.any(np.abs(alpha_w[caught[0] :]) > 90 * DEG))
            m["catches"] = int(np.sum(np.diff(mode) > 0) + (mode[0] == 1))
            balance_from = caught[0]
        else:
            m["lost_after_catch"] = None
            balance_from = t.size
    if balance_from < t.size:
        m["max_abs_alpha_deg"] = float(np.max(np.abs(alpha_w[balance_from:])) / DEG)
        m["max_abs_u_balance"] = float(np.max(np.abs(d["u"][balance_from:])))
    else:
        m["max_abs_alpha_deg"] = None
        m["max_abs_u_balance"] = None
    m["upright_throughout"] = bool(
        balance_from < t.size and np.all(np.abs(alpha_w[balance_from:]) < REQUIREMENTS["max_alpha_deg"] * DEG)
    )
    if sc["controller"]["type"] == "state_feedback":
        wps = np.asarray(sc["reference"]["waypoints_deg"]) * DEG
        m["waypoints"] = waypoint_metrics(t, d["theta"], d["waypoint"], wps)
        m["waypoints_reached"] = int(sum(w["reached"] for w in m["waypoints"])) + int(m["reference_finished"])
    if sc["estimator"]["type"] != "none":
        names = ("theta", "alpha", "theta_dot", "alpha_dot")
        err = np.column_stack([d[n] - d[n + "_hat"] for n in names])
        err[:, 1] = wrap(err[:, 1])
        late = t >= 1.0
        m["estimator_rms_after_1s"] = {n: float(np.sqrt(np.mean(err[late, i] ** 2))) for i, n in enumerate(names)}
        angle_err = np.max(np.abs(err[:, :2]), axis=1)
        above = np.nonzero(angle_err >= 1e-3)[0]
        if above.size == 0:
            m["estimator_converged_1e-3_at"] = 0.0
        elif above[-1] == t.size - 1:
            m["estimator_converged_1e-3_at"] = None
        else:
            m["estimator_converged_1e-3_at"] = float(t[above[-1] + 1])
        m["estimator_warnings"] = int(run.info.get("estimator_warnings", 0))
    m["requirements"] = requirements(m, swing)
    return m


def requirements(m: dict[str, Any], swing: bool) -> dict[str, bool]:
    """The paper's requirements, judged on the balancing phase of a run's metrics."""
    req: dict[str, bool] = {}
    if m["max_abs_alpha_deg"] is not None:
        req["alpha_below_15deg"] = m["max_abs_alpha_deg"] < REQUIREMENTS["max_alpha_deg"]
        # The swing-up saturates at the limit by design; |V| <= 6 there, < 6 when balancing.
        limit_ok = m["max_abs_u"] <= REQUIREMENTS["max_voltage"] + 1e-12
        req["voltage_within_6V"] = bool(limit_ok if swing else m["max_abs_u"] < REQUIREMENTS["max_voltage"])
    wp = [w for w in m.get("waypoints", []) if w.get("started") is not None]
    if wp:
        req["overshoot_below_5pct"] = all(w["overshoot"] <= REQUIREMENTS["overshoot"] for w in wp)
        req["settling_below_2s"] = all(
            w["settling_time"] is not None and w["settling_time"] <= REQUIREMENTS["settling_time"] for w in wp
        )
    return req
