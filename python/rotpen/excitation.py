"""Excitation signals for identification experiments on a rig: chirp, PRBS, multisine, steps
and a free swing, each within the motor's voltage limit, optionally with a weak feedback on
theta that keeps the arm within a range (so a real arm does not hit its stops or wind its
cable). Each writes the voltage to play as a CSV; `Excitation.simulate` plays it on the model
(with the encoder, noise and delay of a rig) to try a fit before the rig."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .experiment import Experiment, quantize
from .params import Params

__all__ = ["Excitation", "chirp", "free_swing", "multisine", "prbs", "steps"]


def _pos(v: Any, name: str, allow_zero: bool = False) -> float:
    if isinstance(v, (bool, str, bytes, complex)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {v!r}")
    f = float(v)
    if not math.isfinite(f) or f < 0 or (f == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else 'positive'} and finite, got {v!r}")
    return f


@dataclass(frozen=True)
class Excitation:
    """A voltage sequence u[i] held on [t[i], t[i] + dt), plus an optional weak arm feedback:
    the rig applies clip(u[i] - k_theta * theta, -V_max, V_max) (``k_theta`` in V/rad, 0: open
    loop). The logged voltage, not this one, is what the fit reads."""

    name: str
    t: np.ndarray
    u: np.ndarray
    dt: float
    v_max: float
    k_theta: float = 0.0
    theta_range: float | None = None

    def write_csv(self, path: str | Path) -> Path:
        """Writes t,u (s, V) with a header comment stating the feedback law, atomically."""
        from .record import write_atomic

        def rows(f) -> None:
            if self.k_theta:
                f.write(f"# apply u_rig = clip(u - {self.k_theta!r} * theta, -{self.v_max!r}, {self.v_max!r}) "
                        f"(theta in rad); log the applied voltage\n")
            f.write("t,u\n")
            for ti, ui in zip(self.t, self.u):
                f.write(f"{ti!r},{ui!r}\n")

        return write_atomic(Path(path), rows, newline="")

    def simulate(self, params: Params | None = None, x0: Any = (0.0, math.pi, 0.0, 0.0), *,
                 counts_per_rev: int | None = 2048, noise_std: float = 0.0, delay: float = 0.0,
                 substeps: int = 8, seed: int = 0, name: str | None = None) -> Experiment:
        """Plays the excitation (with its feedback) on the model and returns what a rig would
        log: the applied voltage and the angles delayed by ``delay``, quantized to the
        encoder's counts and with Gaussian noise. The plant integrates on a grid ``substeps``
        times finer than the samples (rotpen's Plant), so a fit does not share its integrator."""
        from . import _core

        p = Params.paper() if params is None else params
        if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 1000:
            raise ValueError(f"substeps must be an integer in 1..1000, got {substeps!r}")
        delay = _pos(delay, "delay", allow_zero=True)
        noise_std = _pos(noise_std, "noise_std", allow_zero=True)
        plant = _core.Plant(p, x0=list(x0), substeps=1)  # one RK4 step per recorded point of the fine grid
        h = self.dt / substeps
        n = self.t.size
        fine = np.empty((n * substeps + 1, 4))
        fine[0] = plant.state
        applied = np.empty(n)
        for i in range(n):
            u = self.u[i] - self.k_theta * fine[i * substeps, 0]
            applied[i] = min(max(u, -self.v_max), self.v_max)
            fine[i * substeps + 1:(i + 1) * substeps + 1] = plant.run(np.full(substeps, applied[i]), h)
        t_fine = self.t[0] + h * np.arange(fine.shape[0])
        tau = np.maximum(self.t - delay, self.t[0])
        rng = np.random.default_rng(seed)
        y = {}
        for i, ch in enumerate(("theta", "alpha")):
            a = np.interp(tau, t_fine, fine[:, i]) + noise_std * rng.standard_normal(n)
            y[ch] = quantize(a, counts_per_rev) if counts_per_rev else a
        return Experiment(self.t, applied, y["theta"], y["alpha"], name=name or self.name,
                          counts_per_rev=counts_per_rev, noise_std=noise_std, delay=delay)


def _grid(duration: Any, dt: Any) -> np.ndarray:
    duration, dt = _pos(duration, "duration"), _pos(dt, "dt")
    n = int(round(duration / dt))
    if n < 2:
        raise ValueError(f"duration = {duration!r} s is shorter than two sample periods of dt = {dt!r} s")
    return dt * np.arange(n)


def _limits(amplitude: Any, params: Params | None, k_theta: Any,
            theta_range: Any) -> tuple[float, float, float, float | None]:
    v_max = (Params.paper() if params is None else params).V_max
    amp = _pos(amplitude, "amplitude")
    if amp > v_max:
        raise ValueError(f"amplitude = {amp:g} V is beyond the motor's limit V_max = {v_max:g} V")
    k = 0.0
    rng = None
    if theta_range is not None:
        rng = _pos(theta_range, "theta_range")
        # At the edge of the range the feedback alone asks for the full voltage: a steady
        # excitation of amplitude A holds the arm within A / V_max of the range.
        k = v_max / rng if k_theta is None else _pos(k_theta, "k_theta", allow_zero=True)
    elif k_theta is not None:
        k = _pos(k_theta, "k_theta", allow_zero=True)
    return amp, v_max, k, rng


def chirp(duration: float = 10.0, dt: float = 0.002, amplitude: float = 2.0, f0: float = 0.2, f1: float = 5.0,
          *, params: Params | None = None, theta_range: float | None = None,
          k_theta: float | None = None) -> Excitation:
    """A linear chirp from f0 to f1 Hz of the given amplitude (V)."""
    t = _grid(duration, dt)
    f0, f1 = _pos(f0, "f0"), _pos(f1, "f1")
    if f1 >= 0.5 / dt:
        raise ValueError(f"f1 = {f1:g} Hz must be below the Nyquist frequency {0.5 / dt:g} Hz")
    amp, v_max, k, rng = _limits(amplitude, params, k_theta, theta_range)
    T = t[-1] if t[-1] > 0 else dt
    u = amp * np.sin(2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / T * t * t))
    return Excitation("chirp", t, u, float(dt), v_max, k, rng)


def prbs(duration: float = 10.0, dt: float = 0.002, amplitude: float = 2.0, hold: float = 0.05, *,
         seed: int = 0, params: Params | None = None, theta_range: float | None = None,
         k_theta: float | None = None) -> Excitation:
    """A pseudo-random binary sequence of +-amplitude, each level held ``hold`` seconds."""
    t = _grid(duration, dt)
    hold = _pos(hold, "hold")
    amp, v_max, k, rng = _limits(amplitude, params, k_theta, theta_range)
    per = max(int(round(hold / dt)), 1)
    bits = np.random.default_rng(seed).integers(0, 2, size=t.size // per + 1)
    u = amp * (2.0 * np.repeat(bits, per)[: t.size] - 1.0)
    return Excitation("prbs", t, u, float(dt), v_max, k, rng)


def multisine(duration: float = 10.0, dt: float = 0.002, amplitude: float = 2.0, f_min: float = 0.2,
              f_max: float = 5.0, n_tones: int = 12, *, params: Params | None = None,
              theta_range: float | None = None, k_theta: float | None = None) -> Excitation:
    """A sum of ``n_tones`` log-spaced sines between f_min and f_max (Schroeder phases, for a
    low crest factor) scaled to the amplitude's peak."""
    t = _grid(duration, dt)
    if isinstance(n_tones, bool) or not isinstance(n_tones, int) or not 1 <= n_tones <= 1000:
        raise ValueError(f"n_tones must be an integer in 1..1000, got {n_tones!r}")
    f_min, f_max = _pos(f_min, "f_min"), _pos(f_max, "f_max")
    if not f_min < f_max < 0.5 / dt:
        raise ValueError(f"need f_min < f_max < the Nyquist frequency {0.5 / dt:g} Hz, got {f_min:g}, {f_max:g}")
    amp, v_max, k, rng = _limits(amplitude, params, k_theta, theta_range)
    f = np.geomspace(f_min, f_max, n_tones)
    phase = -math.pi * np.arange(n_tones) * (np.arange(n_tones) + 1) / n_tones
    u = np.sin(2 * math.pi * f[None, :] * t[:, None] + phase[None, :]).sum(axis=1)
    u *= amp / np.max(np.abs(u))
    return Excitation("multisine", t, u, float(dt), v_max, k, rng)


def steps(levels: Any = (1.0, -1.0, 2.0, -2.0, 0.0), hold: float = 1.0, dt: float = 0.002, *,
          params: Params | None = None, theta_range: float | None = None, k_theta: float | None = None) -> Excitation:
    """A sequence of voltage levels, each held ``hold`` seconds."""
    lv = np.asarray(levels, dtype=float) if not isinstance(levels, (str, bytes)) else None
    if lv is None or lv.ndim != 1 or lv.size == 0 or not np.all(np.isfinite(lv)):
        raise ValueError(f"levels must be a list of finite voltages, got {levels!r}")
    hold = _pos(hold, "hold")
    t = _grid(hold * lv.size, dt)
    amp, v_max, k, rng = _limits(float(np.max(np.abs(lv))) or 1e-12, params, k_theta, theta_range)
    per = max(int(round(hold / dt)), 1)
    u = np.repeat(lv, per)[: t.size]
    u = np.pad(u, (0, t.size - u.size), mode="edge")
    return Excitation("steps", t, u, float(dt), v_max, k, rng)


def free_swing(duration: float = 10.0, dt: float = 0.002, *, params: Params | None = None) -> Excitation:
    """Zero voltage: release the pendulum from an angle and log it swinging down and out."""
    t = _grid(duration, dt)
    v_max = (Params.paper() if params is None else params).V_max
    return Excitation("free_swing", t, np.zeros(t.size), float(dt), v_max)
