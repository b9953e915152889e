"""The plant's equations once in Python, for the contenders that are Python, NumPy or numba
integrators of it (the alternatives to the Rust core being compared). The constants are the
core's (`constants`); `make_rk4(sin, cos)` builds one RK4 step from these equations for
Python floats (`math`), NumPy arrays (`numpy`) or numba (`math`, then ``numba.njit``)."""

from __future__ import annotations

import math
from typing import Any, Callable

from .. import _core
from ..params import Params


def constants(p: Params) -> tuple[float, ...]:
    """(a1, c1, h12, h22, gt, kv, br_eff, bp): the model constants as the Rust core computes
    them (``rotpen_core::model::ModelConstants``, the one place they are derived)."""
    return tuple(_core.model_constants(p).values())


def make_deriv(sin: Callable[[Any], Any] = math.sin, cos: Callable[[Any], Any] = math.cos) -> Callable[..., tuple]:
    """x_dot = f(x, u) of the nonlinear plant as deriv(c, theta, alpha, theta_dot, alpha_dot, u)
    with the constants c = `constants` (a sequence of 8 numbers or of 8 arrays)."""

    def deriv(c, th, al, td, ad, u):
        """(theta_dot, alpha_dot, theta_ddot, alpha_ddot) at this state and input."""
        s, co = sin(al), cos(al)
        s2 = 2.0 * s * co
        r1 = c[5] * u - c[6] * td - c[1] * s2 * ad * td - c[2] * s * ad * ad
        r2 = 0.5 * c[1] * s2 * td * td - c[7] * ad + c[4] * s
        h11 = c[0] + c[1] * s * s
        h12 = -c[2] * co
        inv = 1.0 / (h11 * c[3] - h12 * h12)
        return td, ad, (c[3] * r1 - h12 * r2) * inv, (h11 * r2 - h12 * r1) * inv

    return deriv


def make_rk4(deriv: Callable[..., tuple]) -> Callable[..., tuple]:
    """One classical RK4 step of `deriv` with u held: rk4(c, th, al, td, ad, u, dt)."""

    def rk4(c, th, al, td, ad, u, dt):
        """The state after dt with u held."""
        h2, h6 = 0.5 * dt, dt / 6.0
        a0, a1, a2, a3 = deriv(c, th, al, td, ad, u)
        b0, b1, b2, b3 = deriv(c, th + h2 * a0, al + h2 * a1, td + h2 * a2, ad + h2 * a3, u)
        e0, e1, e2, e3 = deriv(c, th + h2 * b0, al + h2 * b1, td + h2 * b2, ad + h2 * b3, u)
        f0, f1, f2, f3 = deriv(c, th + dt * e0, al + dt * e1, td + dt * e2, ad + dt * e3, u)
        return (
            th + (a0 + 2.0 * (b0 + e0) + f0) * h6,
            al + (a1 + 2.0 * (b1 + e1) + f1) * h6,
            td + (a2 + 2.0 * (b2 + e2) + f2) * h6,
            ad + (a3 + 2.0 * (b3 + e3) + f3) * h6,
        )

    return rk4


#: f(x, u) and one RK4 step on Python floats.
deriv = make_deriv()
rk4 = make_rk4(deriv)


def py_rk4_run(c: tuple[float, ...], x: tuple[float, ...], us: list[float], dt: float) -> list[tuple]:
    """The pure-Python contender: RK4 over the inputs `us`, the states recorded."""
    th, al, td, ad = x
    out = []
    for u in us:
        th, al, td, ad = rk4(c, th, al, td, ad, u, dt)
        out.append((th, al, td, ad))
    return out


def np_rk4_batch(c: list, x: Any, U: Any, dt: float) -> tuple:
    """The NumPy contender: x is (4, N) (structure of arrays), U (steps, N); c: 8 arrays of N."""
    import numpy as np

    step = make_rk4(make_deriv(np.sin, np.cos))
    th, al, td, ad = x
    for u in U:
        th, al, td, ad = step(c, th, al, td, ad, u, dt)
    return th, al, td, ad


def numba_kernels() -> dict[str, Any] | None:
    """The numba contenders (None without numba): scalar_run(c, x0, us, dt, out),
    batch_run(C, X, U, dt), batch_run_par(C, X, U, dt), each over `make_rk4` compiled."""
    try:
        import numba
    except ImportError:
        return None
    njit = numba.njit
    step = njit(inline="always")(make_rk4(njit(inline="always")(make_deriv())))

    @njit
    def scalar_run(c, x0, us, dt, out):
        th, al, td, ad = x0[0], x0[1], x0[2], x0[3]
        for k in range(us.shape[0]):
            th, al, td, ad = step(c, th, al, td, ad, us[k], dt)
            out[k, 0], out[k, 1], out[k, 2], out[k, 3] = th, al, td, ad

    @njit
    def batch_run(C, X, U, dt):
        for k in range(U.shape[0]):
            for i in range(X.shape[0]):
                X[i, 0], X[i, 1], X[i, 2], X[i, 3] = step(C[i], X[i, 0], X[i, 1], X[i, 2], X[i, 3], U[k, i], dt)

    @njit(parallel=True)
    def batch_run_par(C, X, U, dt):
        # One fork for the whole run: each pendulum runs all its steps (a per-step prange
        # forks steps times and is far slower).
        for i in numba.prange(X.shape[0]):
            th, al, td, ad = X[i, 0], X[i, 1], X[i, 2], X[i, 3]
            for k in range(U.shape[0]):
                th, al, td, ad = step(C[i], th, al, td, ad, U[k, i], dt)
            X[i, 0], X[i, 1], X[i, 2], X[i, 3] = th, al, td, ad

    return {"scalar": scalar_run, "batch": batch_run, "batch_par": batch_run_par, "version": numba.__version__}
