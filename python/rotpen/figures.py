"""The paper's figures, drawn with matplotlib from a scenario run (units on every axis)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:
    from .scenario import Run

DEG = 180.0 / np.pi


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.mod(a + np.pi, 2 * np.pi) - np.pi) * DEG


def _mark_catch(ax, run: Run) -> None:
    t = run.metrics.get("catch_time")
    if t is not None:
        ax.axvline(t, color="0.5", ls=":", lw=1, label=f"catch at {t:.2f} s")


def fig3(run: Run, plt):
    d = run.data
    fig, axs = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    axs[0].plot(d["t"], d["theta"] * DEG, label="nonlinear")
    axs[0].plot(d["t"], d["theta_lin"] * DEG, "--", label="linear")
    axs[0].set_ylabel(r"$\theta$ [deg]")
    axs[1].plot(d["t"], d["alpha"] * DEG, label="nonlinear")
    axs[1].plot(d["t"], d["alpha_lin"] * DEG, "--", label="linear")
    axs[1].set_ylabel(r"$\alpha$ [deg]")
    axs[1].set_ylim(-200, 200)
    axs[1].set_xlabel("t [s]")
    axs[0].legend()
    fig.suptitle("Fig. 3: linear vs nonlinear open-loop response (0.5 V, 50 ms pulse)")
    return fig


def _tracking(run: Run, plt, title: str):
    d = run.data
    fig, axs = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    axs[0].plot(d["t"], d["theta"] * DEG, label=r"$\theta$")
    axs[0].plot(d["t"], d["theta_ref"] * DEG, "--", label=r"$\theta_{ref}$")
    axs[0].set_ylabel(r"$\theta$ [deg]")
    axs[0].legend()
    axs[1].plot(d["t"], _wrap_deg(d["alpha"]), color="C2")
    axs[1].set_ylabel(r"$\alpha$ [deg]")
    axs[1].set_xlabel("t [s]")
    for ax in axs:
        _mark_catch(ax, run)
    fig.suptitle(title)
    return fig


def fig4(run: Run, plt):
    return _tracking(run, plt, "Fig. 4: closed-loop response of the nonlinear plant")


def _voltage(run: Run, plt, title: str):
    d = run.data
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot(d["t"], d["u"], lw=0.8)
    vmax = run.scenario["controller"]["v_max"] or run.params.V_max
    ax.axhline(vmax, color="r", ls=":", lw=1)
    ax.axhline(-vmax, color="r", ls=":", lw=1)
    ax.set_ylabel(r"$V_m$ [V]")
    ax.set_xlabel("t [s]")
    _mark_catch(ax, run)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig5(run: Run, plt):
    return _voltage(run, plt, "Fig. 5: controller output")


def fig6(run: Run, plt):
    sd = run.scenario["sensor"]["noise_std"]
    return _tracking(run, plt, f"Fig. 6: closed loop with white measurement noise (std {sd[0]:g} rad)")


def fig8(run: Run, plt):
    d = run.data
    fig, axs = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    axs[0].plot(d["t"], d["y_theta"] * DEG, lw=0.5, alpha=0.6, label=r"measured $y_\theta$")
    axs[0].plot(d["t"], d["theta_hat"] * DEG, label=r"estimate $\hat\theta$")
    axs[0].set_ylabel(r"$\theta$ [deg]")
    axs[0].legend()
    axs[1].plot(d["t"], d["y_alpha"] * DEG, lw=0.5, alpha=0.6, label=r"measured $y_\alpha$")
    axs[1].plot(d["t"], d["alpha_hat"] * DEG, label=r"estimate $\hat\alpha$")
    axs[1].set_ylabel(r"$\alpha$ [deg]")
    axs[1].set_xlabel("t [s]")
    axs[1].legend()
    fig.suptitle("Fig. 8: measured output y and the linear observer's estimate")
    return fig


def fig12(run: Run, plt):
    return _tracking(run, plt, f"Fig. 12: swing-up, catch and tracking ({run.name})")


def fig13(run: Run, plt):
    d = run.data
    fig = _voltage(run, plt, f"Fig. 13: controller effort during swing-up ({run.name})")
    ax2 = fig.axes[0].twinx()
    ax2.plot(d["t"], d["mode"], color="C3", lw=1, alpha=0.6)
    ax2.set_ylabel("mode (0 swing-up, 1 balance)")
    ax2.set_ylim(-0.1, 3)
    return fig


def _estimate(run: Run, plt, names, unit: str, title: str, scale: float):
    d = run.data
    fig, axs = plt.subplots(len(names), 1, sharex=True, figsize=(7, 5))
    for ax, (n, label) in zip(axs, names):
        ax.plot(d["t"], d[n] * scale, label="true")
        ax.plot(d["t"], d[n + "_hat"] * scale, "--", label="estimate")
        ax.set_ylabel(f"{label} [{unit}]")
        _mark_catch(ax, run)
    axs[0].legend()
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    return fig


ANGLES = [("theta", r"$\theta$"), ("alpha", r"$\alpha$")]
RATES = [("theta_dot", r"$\dot\theta$"), ("alpha_dot", r"$\dot\alpha$")]


def fig15(run: Run, plt):
    return _estimate(run, plt, ANGLES, "rad", "Fig. 15: nonlinear observer, angles, pendulum falling", 1.0)


def fig16(run: Run, plt):
    return _estimate(run, plt, RATES, "rad/s", "Fig. 16: nonlinear observer, rates, pendulum falling", 1.0)


def fig18(run: Run, plt):
    est = run.scenario["estimator"]["type"]
    return _estimate(run, plt, RATES, "rad/s", f"Fig. 18: {est} estimator during the swing-up, rates", 1.0)


def fig19(run: Run, plt):
    est = run.scenario["estimator"]["type"]
    return _estimate(run, plt, ANGLES, "rad", f"Fig. 19: {est} estimator during the swing-up, angles", 1.0)


FIGURES: dict[str, Callable] = {
    "fig3": fig3, "fig4": fig4, "fig5": fig5, "fig6": fig6, "fig8": fig8, "fig12": fig12,
    "fig13": fig13, "fig15": fig15, "fig16": fig16, "fig18": fig18, "fig19": fig19,
}


def draw(run: Run, out_dir: str | Path) -> list[Path]:
    """Draws the scenario's figures into out_dir as SCENARIO_figN.png; returns the paths."""
    plt = _plt()
    out = Path(out_dir)
    paths = []
    for name in run.scenario["figures"]:
        if name not in FIGURES:
            raise ValueError(f"unknown figure {name!r}; known: {sorted(FIGURES)}")
        fig = FIGURES[name](run, plt)
        path = out / f"{run.name}_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
