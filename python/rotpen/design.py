"""Gain design on python-control StateSpace objects (the design side of the paper, Sec. V)."""

from __future__ import annotations

from typing import Any

import control
import numpy as np

from . import _core


def _sys(sys: Any) -> control.StateSpace:
    if not isinstance(sys, control.StateSpace):
        raise ValueError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    return sys


def damping_from_overshoot(overshoot: float) -> float:
    """zeta with exp(-zeta pi / sqrt(1 - zeta^2)) = overshoot (Eq. 28)."""
    if not 0.0 < overshoot < 1.0:
        raise ValueError(f"overshoot must be in (0, 1), got {overshoot}")
    ln = np.log(overshoot)
    return float(-ln / np.sqrt(np.pi**2 + ln**2))


def poles_from_specs(
    overshoot: float = 0.05,
    settling_time: float = 2.0,
    extra: Any = (-30.0, -40.0),
    round_zeta: float | None = 0.1,
) -> np.ndarray:
    """Dominant pair from overshoot (Eq. 28) and settling time (T_s = 4 / (zeta w_n), Eq. 30),
    followed by the two ``extra`` poles: the core's design rule (the one the scenarios use).

    The paper rounds zeta = 0.690 (5 % overshoot) up to 0.7 (Eq. 29), which gives its
    -2 +- 2.04j. ``round_zeta`` rounds zeta *up* to that step (more damping, so the overshoot
    spec still holds; the core's ``zeta_step``); ``None`` keeps the exact zeta.
    """
    if round_zeta is not None and not round_zeta > 0:
        raise ValueError(f"round_zeta must be > 0 or None, got {round_zeta}")
    extra = np.atleast_1d(np.asarray(extra, dtype=complex))
    if not np.all(np.isfinite(extra)):
        raise ValueError("extra poles must be finite")
    poles = _core.poles_from_specs(overshoot, settling_time, extra.tolist(), 0.0 if round_zeta is None else round_zeta)
    return np.asarray(poles, dtype=complex)


def controllable(sys: Any) -> bool:
    """Rank of the reachability matrix equals the state dimension."""
    s = _sys(sys)
    return bool(np.linalg.matrix_rank(control.ctrb(s.A, s.B)) == s.nstates)


def observable(sys: Any) -> bool:
    """Rank of the observability matrix equals the state dimension."""
    s = _sys(sys)
    return bool(np.linalg.matrix_rank(control.obsv(s.A, s.C)) == s.nstates)


def _poles(poles: Any, n: int) -> np.ndarray:
    p = np.atleast_1d(np.asarray(poles, dtype=complex))
    if p.shape != (n,):
        raise ValueError(f"poles must have {n} entries, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("poles must be finite")
    return p


def _checked(gain: np.ndarray, closed: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """`gain` if the closed loop's eigenvalues are the requested `poles` (the core's check
    of every placed gain, tolerance `rotpen._core.POLE_TOL`); else a ValueError naming
    ``poles``."""
    _core.check_poles("poles", np.linalg.eigvals(closed).astype(complex).tolist(), poles.tolist())
    return gain


def state_feedback(sys: Any, poles: Any) -> np.ndarray:
    """K (1 x n) with eig(A - B K) = poles, by python-control's place (u = K (r - x)), checked
    by the poles it achieves (a ValueError naming ``poles`` when they are out of reach)."""
    s = _sys(sys)
    p = _poles(poles, s.nstates)
    k = np.asarray(control.place(s.A, s.B, p))
    return _checked(k, s.A - s.B @ k, p)


def observer_gain(sys: Any, poles: Any) -> np.ndarray:
    """L (n x p) with eig(A - L C) = poles (duality), checked like `state_feedback`.
    Multi-output L is not unique: check it by the eigenvalues of A - L C, not entry by entry."""
    s = _sys(sys)
    p = _poles(poles, s.nstates)
    lg = np.asarray(control.place(s.A.T, s.C.T, p)).T
    return _checked(lg, s.A - lg @ s.C, p)


def place(a: Any, b: Any, poles: Any) -> np.ndarray:
    """K with eig(A - B K) = poles by the Rust pole placement (Kautsky-Nichols-Van Dooren),
    the one the nonlinear observer calls at every step; A is 4x4, B is 4x1 or 4x2."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != (4, 4):
        raise ValueError(f"a must be 4x4, got shape {a.shape}")
    return _core.place_poles(a, b, _poles(poles, 4))
