"""An independent NumPy statement of the paper's corrected equations (Eq. 13-19), written
from the paper and docs/paper-notes.md without the Rust code, to check the Rust plant against."""

from __future__ import annotations

import numpy as np

# The smoothed Coulomb law of docs/guide/identification.md: tau = -F tanh(omega / OMEGA_S).
OMEGA_S = 0.01


def friction(p, thd, ald):
    """The joints' Coulomb friction torques (arm, pendulum), opposing the motion."""
    return -p.Fc_r * np.tanh(thd / OMEGA_S), -p.Fc_p * np.tanh(ald / OMEGA_S)


def f_numpy(p, x, u):
    th, al, thd, ald = x
    s, c = np.sin(al), np.cos(al)
    eta = p.eta_m * p.eta_g
    H = np.array(
        [
            [p.J_r + 0.25 * p.m_p * p.L_p**2 * s**2 + p.m_p * p.L_r**2, -0.5 * p.m_p * p.L_p * p.L_r * c],
            [-0.5 * p.m_p * p.L_p * p.L_r * c, p.J_p + 0.25 * p.m_p * p.L_p**2],
        ]
    )
    C = np.array(
        [
            [
                0.25 * p.m_p * p.L_p**2 * np.sin(2 * al) * ald
                + eta * p.K_g**2 * p.k_t * p.k_m / p.R_m
                + p.B_r,
                0.5 * p.m_p * p.L_r * p.L_p * s * ald,
            ],
            [-0.125 * p.m_p * p.L_p**2 * np.sin(2 * al) * thd, p.B_p],
        ]
    )
    G = np.array([0.0, -0.5 * p.m_p * p.L_p * p.g * s])
    B = np.array([eta * p.K_g * p.k_t / p.R_m, 0.0])
    qdd = np.linalg.solve(H, B * u - C @ np.array([thd, ald]) - G + np.array(friction(p, thd, ald)))
    return np.array([thd, ald, qdd[0], qdd[1]])


def energy_numpy(p, x):
    th, al, thd, ald = x
    v2 = 0.25 * p.L_p**2 * ald**2 - p.L_p * p.L_r * np.cos(al) * ald * thd + (
        p.L_r**2 + 0.25 * p.L_p**2 * np.sin(al) ** 2
    ) * thd**2
    T = 0.5 * p.J_r * thd**2 + 0.5 * p.J_p * ald**2 + 0.5 * p.m_p * v2  # Eq. 6-7, corrected
    V = 0.5 * p.m_p * p.g * p.L_p * np.cos(al)  # Eq. 8, corrected
    return T + V


def f_numpy_batch(p, x, u):
    """f for many states at once: x (n, 4), u (n,), with the 2x2 solve written out."""
    th, al, thd, ald = x.T
    s, c = np.sin(al), np.cos(al)
    eta = p.eta_m * p.eta_g
    h11 = p.J_r + 0.25 * p.m_p * p.L_p**2 * s**2 + p.m_p * p.L_r**2
    h12 = -0.5 * p.m_p * p.L_p * p.L_r * c
    h22 = p.J_p + 0.25 * p.m_p * p.L_p**2
    c11 = 0.25 * p.m_p * p.L_p**2 * np.sin(2 * al) * ald + eta * p.K_g**2 * p.k_t * p.k_m / p.R_m + p.B_r
    c12 = 0.5 * p.m_p * p.L_r * p.L_p * s * ald
    c21 = -0.125 * p.m_p * p.L_p**2 * np.sin(2 * al) * thd
    f1, f2 = friction(p, thd, ald)
    r1 = eta * p.K_g * p.k_t / p.R_m * u - c11 * thd - c12 * ald + f1
    r2 = -c21 * thd - p.B_p * ald + 0.5 * p.m_p * p.L_p * p.g * s + f2
    det = h11 * h22 - h12 * h12
    return np.column_stack([thd, ald, (h22 * r1 - h12 * r2) / det, (h11 * r2 - h12 * r1) / det])
