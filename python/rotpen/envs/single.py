"""`RotpenEnv`: one rotary pendulum as a gymnasium env, the class both registered tasks
(`SwingUpEnv`, `BalanceEnv`) are; its step is the vector env's Rust code with N = 1."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from .. import _core
from ..params import Params, resolve
from .core import (
    atomic,
    check_render_mode,
    env_config,
    make_spaces,
    params_row,
    real,
    seed_arg,
    state_option,
    stream,
)
from .randomize import Randomizer, valid_model
from .render import Renderer


class RotpenEnv(gym.Env):
    """One rotary pendulum as a gymnasium env on the Rust plant, on task `task` ("swing_up":
    `SwingUpEnv`, "balance": `BalanceEnv`, whose docstrings give each task's numbers).
    ``env.unwrapped.state`` is the true state, ``env.unwrapped.params`` this episode's
    parameters. N single envs with seeds s, s + 1, ... give exactly the vector env's
    (`RotpenVectorEnv`) episodes for ``reset(seed=s)``. The user guide: docs/guide/rl.md.

    ## Action Space

    The motor voltage, Box([-V_max], [V_max]) (clamped to the episode's V_max); with
    ``action="normalized"``, Box([-1], [1]) applied as a V_max.

    ## Observation Space

    From the sensor's measurement y = quantize([theta, alpha]) + noise (``noise_std``,
    ``quantization``; exact by default) and the true rates (``observation=``):

        "sincos" (default)  [cos y_theta, sin y_theta, cos y_alpha, sin y_alpha, theta_dot, alpha_dot]
        "angles"            [y_theta, wrap(y_alpha), theta_dot, alpha_dot]
        "measured"          [y_theta, wrap(y_alpha)]: encoder angles only, as a rig gives them

    plus, with ``last_action=True``, the voltage applied over the step. The observation
    returned by ``step(a)`` is measured on the state *after* the step that a caused; with
    ``obs_delay=d`` it carries the measurement of d steps earlier (a rig's sensor latency; the
    last action is not delayed). One step is one control period ``dt`` (default 10 ms; RK4
    with ``substeps``, default 2) on the state x = [theta, alpha, theta_dot, alpha_dot]
    (alpha = 0 upright).

    ## Rewards

        reward = w_upright (1 + cos alpha) / 2 + w_upright_linear (1 - |wrap(alpha)| / pi)
                 - w_voltage (u / V_max)^2 - w_arm_speed theta_dot^2 - w_arm_travel (1 - cos theta) / 2

    on the state the step reached: a function of the observation and the action (the weights:
    ``reward={...}``, each task's defaults in its class).

    ## Starting State

    ``x0`` plus a uniform draw within +- ``x0_spread`` (each task's in its class), or
    ``reset(options={"state": x})``.

    ## Episode End

        terminated = |wrap(alpha)| > alpha_limit or |theta| > theta_limit (each if set)
        truncated  = the episode has taken max_episode_steps steps (the spec's, 500; through
                     gymnasium's TimeLimit)

    ``info``: is_success (caught below catch_angle = 10 deg, never past lost_angle = 90 deg
    after, not terminated, held >= hold_time = 1 s), catch_time and max_abs_alpha_after_catch
    (every step, the catch diagnostics once there is a catch); the randomized params at resets.

    ## Arguments

    Keyword arguments of ``gymnasium.make``: ``dt``, ``substeps``, ``max_episode_steps``,
    ``action``, ``x0`` and ``x0_spread``, ``alpha_limit``, ``theta_limit``, ``reward``,
    ``observation``, ``last_action``, ``obs_delay``, ``noise_std``, ``quantization``,
    ``autoreset`` (accepted so that make and make_vec take the same options: a single env
    never resets itself); ``params`` (as `rotpen.params.resolve` takes them: "paper",
    "table1", a params .toml file, a `rotpen.Params` or {"preset": ..., NAME: value});
    ``randomize`` ({NAME: spec}: any `Params` field drawn per episode with
    `rotpen.distributions`' vocabulary, e.g. {"m_p": {"rel_pct": 10}, "R_m": {"uniform":
    [7.5, 9.5]}}; a draw the core refuses as a model, a parameter outside its range, a
    singular mass matrix or one too stiff for the RK4 substep dt / substeps, is drawn again;
    the core recomputes every derived constant); ``render_mode`` ("rgb_array" or "human").
    `rotpen.envs.OPTIONS` lists the Rust-side options with units, defaults and docs (from the
    core's schema).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}
    #: The task when none is given (a task's class fixes its own).
    TASK = "swing_up"

    def __init__(self, task: str | None = None, *, params: Any = "paper", randomize: dict | None = None,
                 render_mode: str | None = None, max_episode_steps: int | None = None, **options: Any) -> None:
        check_render_mode(render_mode)
        task = self.TASK if task is None else task
        self.task = task
        self.nominal = resolve(params, "params")
        self._rand = Randomizer(self.nominal, randomize)
        self._init_args = {"task": task, "params": self.nominal, "randomize": randomize,
                           "render_mode": render_mode, "max_episode_steps": max_episode_steps, **options}
        # A single env never resets itself (gymnasium's contract); `autoreset` is accepted and
        # checked so that make and make_vec take the same options, and applies to vectors only.
        # Its episode length is gymnasium's TimeLimit's (the spec's max_episode_steps, which
        # gym.make applies); given here, the env truncates by itself.
        self._options = {**options, "max_episode_steps": max_episode_steps}
        env_config(task, **self._options)
        single = {**self._options, "autoreset": "disabled"}
        self._core = _core.VecEnv(task, single, self.nominal, 1, per_env=self._rand.active, threads=1)
        self.config = self._core.config
        self.dt = self.config["dt"]
        self._substep = self.dt / self.config["substeps"]
        self.action_space, self.observation_space = make_spaces(self.config, self.nominal, self._rand)
        self._normalized = self.config["action"] == "normalized"
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.dt}
        self._obs = np.zeros((1, self._core.obs_dim), np.float32)
        self._streamed = False
        self._started = False
        self._last_u = 0.0
        self._renderer = None

    _PICKLED = ("_np_random", "_np_random_seed", "_streamed", "_started", "_last_u", "_obs", "spec")

    def __getstate__(self) -> dict[str, Any]:
        """Pickle and deepcopy: the construction arguments, the core's complete snapshot (state,
        parameters, counters, generators, pending parameters, delay line) and the Python-side
        generator; the renderer is rebuilt on demand."""
        return {"init": self._init_args, "core": self._core.snapshot(),
                "extra": {k: getattr(self, k, None) for k in self._PICKLED}}

    def __setstate__(self, state: dict[str, Any]) -> None:
        type(self).__init__(self, **state["init"])
        self._core.restore(state["core"])
        for k, v in state["extra"].items():
            setattr(self, k, v)

    @property
    def state(self) -> np.ndarray:
        """The true state [theta, alpha, theta_dot, alpha_dot] (a copy)."""
        return self._core.state[0]

    @property
    def params(self) -> Params:
        """This episode's parameters."""
        return Params.from_values(self._core.params(0))

    @property
    def time(self) -> float:
        """Time into the episode, s."""
        return float(self._core.episode_steps[0]) * self.dt

    def _reset_info(self) -> dict[str, Any]:
        if not self._rand.active:
            return {}
        values = self._core.params(0)
        return {"params": {name: values[i] for i, name, _ in self._rand.specs}}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        seed = seed_arg(seed)
        states = row = None
        if options is not None:
            if not isinstance(options, dict):
                raise ValueError(f"options must be a dict, got {type(options).__name__}")
            unknown = sorted(set(options) - {"state", "params"})
            if unknown:
                raise ValueError(f"options: unknown key(s) {unknown}; known: ['params', 'state']")
            if options.get("state") is not None:
                states = state_option(options["state"], (1, 4))
            if options.get("params") is not None:
                row = params_row(options["params"], "options['params']")
                if not self._rand.active and not np.array_equal(row, self.nominal.values):
                    raise ValueError("options['params']: this env shares its nominal parameters; make it with "
                                     "randomize=... to give an episode its own")
                if not valid_model(row, self._substep):
                    raise ValueError("options['params'] is not a model this env can step (a parameter out of "
                                     "range, a singular mass matrix, or too stiff for the RK4 substep "
                                     f"{self._substep:g} s)")
        with atomic(self):
            return self._reset(seed, states, row)

    def _reset(self, seed: int | None, states: np.ndarray | None, row: np.ndarray | None):
        super().reset(seed=seed)
        if seed is not None or not self._streamed:
            self._core.seed([0], [stream(self.np_random)])
            self._streamed = True
        if self._rand.active:
            # Drawn even when given, so that later episodes do not depend on whether it was.
            drawn = self._rand.draw(self.np_random, self._substep)
            self._core.set_pending([0], (drawn if row is None else row)[None])
        self._core.reset(self._obs, None, states)
        self._started = True
        self._last_u = 0.0
        if self.render_mode == "human":
            self.render()
        return self._obs[0].copy(), self._reset_info()

    def step(self, action: Any):
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = real(action, "action")
        if a.size != 1:
            raise ValueError(f"action must be one value, got shape {a.shape}")
        u = float(a.reshape(-1)[0])
        if not math.isfinite(u):
            raise ValueError(f"action = {u} is not finite")
        obs, reward, terminated, truncated, success, catch_time, max_after = self._core.step1(u)
        self._last_u = u
        if self.render_mode == "human":
            self.render()
        # The catch diagnostics once there is a catch (no NaN placeholders before it).
        info: dict[str, Any] = {"is_success": success}
        if not math.isnan(catch_time):
            info["catch_time"] = catch_time
            info["max_abs_alpha_after_catch"] = max_after
        return obs, reward, terminated, truncated, info

    def _applied(self) -> float:
        return float(self._core.last_u[0])

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: make the env with render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:
            self._renderer = Renderer(self.nominal, self.render_mode, self.task.replace("_", "-"), self.dt)
        if self.render_mode == "human":
            self._renderer.show(self.time, self.state, self._applied())
            return None
        return self._renderer.frame(self.time, self.state, self._applied())

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
