"""Gymnasium environments on the Rust plant: ``import rotpen.envs`` registers

- ``rotpen/SwingUp-v0``: from hanging (alpha = pi), 500-step (5 s) episodes, no termination;
- ``rotpen/Balance-v0``: from near upright, terminated when |alpha| passes 0.35 rad;

(the user guide: docs/guide/rl.md)

so that ``gymnasium.make("rotpen/SwingUp-v0")`` and ``gymnasium.make_vec("rotpen/SwingUp-v0",
num_envs=N, vectorization_mode="vector_entry_point")`` work (``pip install "rotpen[gym]"``).
The single env is the vector env's Rust code with N = 1, so N single envs with seeds
s, s + 1, ... give exactly the vector env's episodes for ``reset(seed=s)``.

Action: the motor voltage, Box([-V_max], [V_max]) (clamped to the episode's V_max); with
``action="normalized"``, Box([-1], [1]) applied as a V_max.

One step (control period ``dt``, default 10 ms; RK4 with ``substeps``, default 2), on the
state x = [theta, alpha, theta_dot, alpha_dot] the step reached (alpha = 0 upright):

    reward     = w_upright (1 + cos alpha) / 2 + w_upright_linear (1 - |wrap(alpha)| / pi)
                 - w_voltage (u / V_max)^2 - w_arm_speed theta_dot^2 - w_arm_travel (1 - cos theta) / 2
                 (SwingUp-v0: 0, 1, 0.01, 0.0005 s^2/rad^2, 0.1; Balance-v0: 1, 0, 0.05, 0.002, 0.08;
                 ``reward={...}``): a function of the observation and the action
    terminated = |wrap(alpha)| > alpha_limit or |theta| > theta_limit (each if set;
                 Balance-v0: alpha_limit = 0.35 rad)
    truncated  = the episode has taken max_episode_steps steps (the spec's, 500; the single env's
                 through gymnasium's TimeLimit, the vector env's by itself)
    info       = is_success (caught below catch_angle = 10 deg, never past lost_angle = 90 deg
                 after, not terminated, held >= hold_time = 1 s), catch_time and
                 max_abs_alpha_after_catch (the single env every step; the vector env at episode
                 ends, as arrays with "_key" masks); the randomized params at resets

Observation (``observation=``), from the sensor's measurement y = quantize([theta, alpha]) +
noise (``noise_std``, ``quantization``; exact by default) and the true rates:

    "sincos" (default)  [cos y_theta, sin y_theta, cos y_alpha, sin y_alpha, theta_dot, alpha_dot]
    "angles"            [y_theta, wrap(y_alpha), theta_dot, alpha_dot]
    "measured"          [y_theta, wrap(y_alpha)]: encoder angles only, as a rig gives them

plus, with ``last_action=True``, the voltage applied over the step. Timing: the observation
returned by ``step(a)`` is measured on the state *after* the step that a caused; with
``obs_delay=d`` it carries the measurement of d steps earlier (a rig's sensor latency; the
last action is not delayed).

Options (keyword arguments of ``make``/``make_vec``): ``dt``, ``substeps``, ``max_episode_steps``, ``action``,
``x0`` and ``x0_spread`` (uniform start), ``alpha_limit``, ``theta_limit``, ``reward``,
``observation``, ``last_action``, ``obs_delay``, ``noise_std``, ``quantization``,
``autoreset`` (the vector env's: "next_step", the default, "same_step" or "disabled"; a
single env never resets itself); ``params``
("paper", "table1", a `rotpen.Params` or {"preset": ..., NAME: value}); ``randomize``
({NAME: spec}: any `Params` field drawn per episode with `rotpen.distributions`' vocabulary,
e.g. {"m_p": {"rel_pct": 10}, "R_m": {"uniform": [7.5, 9.5]}}; a draw the core refuses as a
model, a parameter outside its range, a singular mass matrix or one too stiff for the RK4
substep dt / substeps, is drawn again; the core recomputes every derived constant);
``render_mode`` ("rgb_array" or "human"); for the vector env ``threads``.
`OPTIONS` lists the Rust-side options with units, defaults and docs (from the core's schema).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.utils import seeding
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as e:  # pragma: no cover - depends on the installation
    raise ImportError("rotpen.envs needs gymnasium 1.x: pip install 'rotpen[gym]'") from e

from .. import _core, distributions
from ..params import PARAM_NAMES, PRESET_NAMES, Params

__all__ = ["IDS", "OPTIONS", "RotpenEnv", "RotpenVectorEnv", "Randomizer", "bench", "env_config", "register"]

#: The registered ids and their tasks.
IDS = {"rotpen/SwingUp-v0": "swing_up", "rotpen/Balance-v0": "balance"}

#: Steps per episode of both tasks (5 s at the default dt = 10 ms): the registered spec's
#: ``max_episode_steps``, from the core's schema.
MAX_EPISODE_STEPS: int = _core.env_config("swing_up")["max_episode_steps"]

#: The Rust-side options: one dict per field (path, kind, unit, doc, default of SwingUp-v0).
OPTIONS: list[dict[str, Any]] = _core.env_schema()

def _valid(values: np.ndarray, h: float) -> bool:
    """Whether the core accepts these values (one per parameter) as an env's model: each parameter in its range,
    the derived constants finite, the mass matrix regular, and the RK4 substep h within the
    model's stability limit (the checks the env makes when it takes them)."""
    try:
        return h <= _core.Plant(values.tolist()).h_max
    except ValueError:
        return False


def env_config(task: str = "swing_up", **options: Any) -> dict[str, Any]:
    """The complete, checked configuration of a task with these options (a ConfigError, a
    ValueError, naming a bad field)."""
    return _core.env_config(task, options)


def _params(params: Any) -> Params:
    if isinstance(params, Params):
        return params
    if isinstance(params, str) and params in PRESET_NAMES:
        return Params.preset(params)
    if isinstance(params, (str, Path)) and str(params).endswith(".toml"):
        return Params.from_file(params)
    if isinstance(params, dict):
        from ..scenario import params_of

        return params_of(params, "params")
    raise ValueError(f"params must be a preset name {list(PRESET_NAMES)}, a params .toml file, a rotpen.Params "
                     "or a table "
                     f"{{'preset': ..., NAME: value}}, got {params!r}")


class Randomizer:
    """Per-episode parameters: each field of `randomize` drawn with `rotpen.distributions`
    around the nominal `params` (the default of the relative distributions)."""

    def __init__(self, params: Params, randomize: dict[str, Any] | None) -> None:
        self.nominal = params
        self.specs: list[tuple[int, str, distributions.Spec]] = []
        if randomize is None:
            return
        if not isinstance(randomize, dict):
            raise ValueError(f"randomize must be a dict {{NAME: spec}}, got {randomize!r}")
        unknown = sorted(set(randomize) - set(PARAM_NAMES))
        if unknown:
            raise ValueError(f"randomize: unknown parameter(s) {unknown}; known: {list(PARAM_NAMES)}")
        for i, name in enumerate(PARAM_NAMES):
            if name not in randomize:
                continue
            where = f"randomize.{name}"
            spec = distributions.parse(randomize[name], where, params[name])
            if spec.is_grid:
                raise ValueError(f"{where}: give a distribution ({', '.join(distributions.DISTRIBUTIONS)}); "
                                 "a fixed value belongs in params")
            self.specs.append((i, name, spec))

    @property
    def active(self) -> bool:
        """Whether any parameter is randomized."""
        return bool(self.specs)

    def randomizes(self, name: str) -> bool:
        """Whether parameter `name` is randomized."""
        return any(n == name for _, n, _ in self.specs)

    def draw(self, rng: np.random.Generator, h: float, tries: int = 1000) -> np.ndarray:
        """One episode's parameter values in table order; a draw the env would refuse as a model (a
        parameter outside its range, a singular mass matrix, or too stiff for the RK4 substep
        h) is drawn again."""
        values = np.array(self.nominal.values, dtype=float)
        for _ in range(tries):
            for i, name, spec in self.specs:
                values[i] = float(spec.sample(rng, 1, self.nominal[name])[0])
            if _valid(values, h):
                return values
        raise ValueError(f"randomize: no valid draw in {tries} tries (each must lie in its parameter's "
                         f"range, give a regular mass matrix and a model RK4 can step at {h:g} s); "
                         f"narrow the distributions of {[n for _, n, _ in self.specs]}")


def _real(value: Any, name: str) -> np.ndarray:
    """`value` as a float array: refused (a ValueError naming `name`) unless it holds real
    numbers: strings, bytes, bools, complex numbers and objects are never coerced."""
    if isinstance(value, (str, bytes, bytearray, bool, np.bool_, complex, np.complexfloating)):
        raise ValueError(f"{name} must be real numbers, got {type(value).__name__} {value!r:.60}")
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be an array of real numbers: {e}") from None
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be real numbers, got an array of dtype {a.dtype}")
    if isinstance(value, (list, tuple)):
        # numpy turns [0, True] into integers and [1, 1j] into complex: look at the items.
        for item in np.asarray(value, dtype=object).reshape(-1):
            if isinstance(item, (bool, np.bool_, str, bytes, complex, np.complexfloating)):
                raise ValueError(f"{name} must be real numbers, got {type(item).__name__} {item!r:.60} in it")
    return a.astype(float, copy=False)


def _seed(seed: Any, name: str = "seed") -> int | None:
    """A gymnasium seed: None or a non-negative integer (a bool is not one)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be None or a non-negative integer, got {seed!r:.60}")
    return int(seed)


def _stream(rng: np.random.Generator) -> int:
    """The seed of an env's Rust episode stream, drawn from its generator."""
    return int(rng.integers(0, 2**64, dtype=np.uint64))


def _spaces(cfg: dict[str, Any], params: Params, rand: Randomizer) -> tuple[spaces.Box, spaces.Box]:
    v = params.V_max
    a = 1.0 if cfg["action"] == "normalized" else v
    action = spaces.Box(np.float32(-a), np.float32(a), shape=(1,), dtype=np.float32)
    inf, pi = np.inf, np.pi
    low, high = {
        "sincos": ([-1, -1, -1, -1, -inf, -inf], [1, 1, 1, 1, inf, inf]),
        "angles": ([-inf, -pi, -inf, -inf], [inf, pi, inf, inf]),
        "measured": ([-inf, -pi], [inf, pi]),
    }[cfg["observation"]]
    if cfg["last_action"]:
        # The applied voltage is clamped to the episode's V_max; randomized, it has no fixed bound.
        lim = inf if rand.randomizes("V_max") else v
        low, high = [*low, -lim], [*high, lim]
    obs = spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)
    return action, obs


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode not in (None, "rgb_array", "human"):
        raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', got {render_mode!r}")


class _Renderer:
    """Frames of an env's state (`rotpen.envs.render.FastScene`, the picture of
    `rotpen.animate`), shown in a window for 'human'. The window opens at the first frame
    shown; where none can open (no display), that is said once and showing does nothing."""

    def __init__(self, params: Params, mode: str, title: str, dt: float) -> None:
        from .render import FastScene

        self.mode = mode
        self.window: Any = None
        self.window_error: str | None = None
        self.scene = FastScene(params, title=title)
        self.dt = dt
        self.last = 0.0

    def frame(self, t: float, x: np.ndarray, u: float) -> np.ndarray:
        return self.scene.frame(t, float(x[0]), float(x[1]), u)

    def show(self, t: float, x: np.ndarray, u: float) -> None:
        import time

        if self.window is None and self.window_error is None:
            from ..animate import Window

            try:
                self.window = Window(self.scene.scene.fig.texts[0].get_text() if self.scene.scene.fig.texts
                                     else "rotpen")
            except RuntimeError as e:
                self.window_error = str(e)
                gym.logger.warn(f"{e}; render_mode='human' shows nothing on this machine (nothing else changes)")
        if self.window is None:
            return
        self.window.show(self.frame(t, x, u))
        # No faster than real time.
        wait = self.dt - (time.perf_counter() - self.last)
        if wait > 0:
            time.sleep(wait)
        self.last = time.perf_counter()

    def close(self) -> None:
        if self.window is not None:
            self.window.close()
            self.window = None


_STATS = ("is_success", "catch_time", "max_abs_alpha_after_catch")


class _atomic:
    """Undoes everything an env's call changed if it raises (the core's snapshot and the
    Python-side fields), so that a refused call leaves the env exactly as it was."""

    def __init__(self, env: Any) -> None:
        self.env = env

    def __enter__(self) -> None:
        import copy

        self.core = self.env._core.snapshot()
        self.extra = {k: copy.deepcopy(getattr(self.env, k, None)) for k in self.env._PICKLED}

    def __exit__(self, kind: Any, *_: Any) -> bool:
        if kind is not None:
            self.env._core.restore(self.core)
            for k, v in self.extra.items():
                setattr(self.env, k, v)
        return False


def _state_option(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    states = _real(value, "options['state']")
    if states.size != int(np.prod(shape)):
        raise ValueError(f"options['state'] must have {shape} values, got shape {states.shape}")
    states = states.reshape(shape)
    if not np.isfinite(states).all():
        raise ValueError("options['state'] must be finite")
    return states


def _params_row(value: Any, where: str) -> np.ndarray:
    """The parameter values in table order from a `Params`, a complete {NAME: value} dict or
    the values themselves."""
    if isinstance(value, Params):
        return np.array(value.values, dtype=float)
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(PARAM_NAMES))
        missing = sorted(set(PARAM_NAMES) - set(value))
        if unknown or missing:
            raise ValueError(f"{where}: a complete {{NAME: value}} table is needed "
                             f"(unknown {unknown}, missing {missing})")
        return np.array([float(_real(value[n], f"{where}.{n}")) for n in PARAM_NAMES])
    row = _real(value, where).reshape(-1)
    if row.size != len(PARAM_NAMES):
        raise ValueError(f"{where} must have {len(PARAM_NAMES)} values in table order, got {row.size}")
    return row


class RotpenEnv(gym.Env):
    """One rotary pendulum as a gymnasium env (see the module docs for the task's formulas).
    ``env.unwrapped.state`` is the true state, ``env.unwrapped.params`` this episode's
    parameters."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(self, task: str = "swing_up", *, params: Any = "paper", randomize: dict | None = None,
                 render_mode: str | None = None, max_episode_steps: int | None = None, **options: Any) -> None:
        _check_render_mode(render_mode)
        self.task = task
        self.nominal = _params(params)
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
        self.action_space, self.observation_space = _spaces(self.config, self.nominal, self._rand)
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
        seed = _seed(seed)
        states = row = None
        if options is not None:
            if not isinstance(options, dict):
                raise ValueError(f"options must be a dict, got {type(options).__name__}")
            unknown = sorted(set(options) - {"state", "params"})
            if unknown:
                raise ValueError(f"options: unknown key(s) {unknown}; known: ['params', 'state']")
            if options.get("state") is not None:
                states = _state_option(options["state"], (1, 4))
            if options.get("params") is not None:
                row = _params_row(options["params"], "options['params']")
                if not self._rand.active and not np.array_equal(row, self.nominal.values):
                    raise ValueError("options['params']: this env shares its nominal parameters; make it with "
                                     "randomize=... to give an episode its own")
                if not _valid(row, self._substep):
                    raise ValueError("options['params'] is not a model this env can step (a parameter out of "
                                     "range, a singular mass matrix, or too stiff for the RK4 substep "
                                     f"{self._substep:g} s)")
        with _atomic(self):
            return self._reset(seed, states, row)

    def _reset(self, seed: int | None, states: np.ndarray | None, row: np.ndarray | None):
        super().reset(seed=seed)
        if seed is not None or not self._streamed:
            self._core.seed([0], [_stream(self.np_random)])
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
        a = _real(action, "action")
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
            self._renderer = _Renderer(self.nominal, self.render_mode, self.task.replace("_", "-"), self.dt)
        if self.render_mode == "human":
            self._renderer.show(self.time, self.state, self._applied())
            return None
        return self._renderer.frame(self.time, self.state, self._applied())

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class RotpenVectorEnv(VectorEnv):
    """N rotary pendulums in one Rust call per step (GIL released): the states, rewards,
    terminations, sensor noise and autoresets of all of them. Sub-env i seeded with s + i is
    the single env seeded with s + i, bit for bit. ``metadata["autoreset_mode"]`` is the
    gymnasium mode (``autoreset=`` option: "next_step", "same_step" or "disabled").
    ``render()`` returns one frame per env (``render_envs``: only the first that many)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, num_envs: int = 1, task: str = "swing_up", *, params: Any = "paper",
                 randomize: dict | None = None, threads: int | None = None, render_mode: str | None = None,
                 render_envs: int | None = None, max_episode_steps: int | None = 500, **options: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode of the vector env must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.task = task
        self.nominal = _params(params)
        self._rand = Randomizer(self.nominal, randomize)
        self._init_args = {"num_envs": num_envs, "task": task, "params": self.nominal, "randomize": randomize,
                           "threads": threads, "render_mode": render_mode, "render_envs": render_envs,
                           "max_episode_steps": max_episode_steps, **options}
        self._core = _core.VecEnv(task, {**options, "max_episode_steps": max_episode_steps}, self.nominal,
                                  int(num_envs), per_env=self._rand.active, threads=threads)
        self.config = self._core.config
        self.num_envs = int(num_envs)
        self.dt = self.config["dt"]
        self._substep = self.dt / self.config["substeps"]
        self.single_action_space, self.single_observation_space = _spaces(self.config, self.nominal, self._rand)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.autoreset_mode = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
                               "disabled": AutoresetMode.DISABLED}[self.config["autoreset"]]
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode, "render_fps": 1.0 / self.dt}
        self.render_mode = render_mode
        n, od = self.num_envs, self._core.obs_dim
        self._obs = np.zeros((n, od), np.float32)
        self._final = np.zeros((n, od), np.float32)
        self._flags = np.zeros(n, bool)
        self._gens: list[np.random.Generator | None] = [None] * n
        self._started = False
        render_envs = n if render_envs is None else render_envs
        if isinstance(render_envs, bool) or not isinstance(render_envs, (int, np.integer)) or not 1 <= render_envs <= n:
            raise ValueError(f"render_envs must be an integer in 1..num_envs = {n}, got {render_envs!r}")
        self._render_envs = render_envs
        self._scene = None

    _PICKLED = ("_np_random", "_np_random_seed", "_gens", "_started", "_obs", "_final", "_flags", "spec")

    __getstate__ = RotpenEnv.__getstate__
    __setstate__ = RotpenEnv.__setstate__

    @property
    def state(self) -> np.ndarray:
        """The true states, (N, 4) (a copy)."""
        return self._core.state

    def params(self, i: int) -> Params:
        """Env i's parameters in its current episode."""
        return Params.from_values(self._core.params(i))

    #: Attributes with one value per env (`get_attr` and `call` answer for each env; `set_attr`
    #: of "params" sets each env's parameters for its next episode).
    PER_ENV = ("state", "params", "time", "episode_steps")

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Gymnasium's vector API: each env's value of `name` (per-env: the `PER_ENV` names;
        any other attribute belongs to the vector as a whole and stands for each env)."""
        n = self.num_envs
        if name == "state":
            return tuple(self._core.state)
        if name == "params":
            return tuple(self.params(i) for i in range(n))
        if name == "episode_steps":
            return tuple(int(k) for k in self._core.episode_steps)
        if name == "time":
            return tuple(float(k) * self.dt for k in self._core.episode_steps)
        if not isinstance(name, str) or not hasattr(self, name):
            raise ValueError(f"get_attr: the vector env has no attribute {name!r}")
        value = getattr(self, name)
        return (value,) * n

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Gymnasium's vector API: each env's result of calling `name` (a per-env attribute
        answers for each env; a method of the vector runs once and its result stands for each)."""
        if name in self.PER_ENV:
            if args or kwargs:
                raise ValueError(f"call: {name!r} takes no arguments (each env answers for itself)")
            return self.get_attr(name)
        if not isinstance(name, str) or not hasattr(self, name):
            raise ValueError(f"call: the vector env has no attribute {name!r}")
        attr = getattr(self, name)
        result = attr(*args, **kwargs) if callable(attr) else attr
        return (result,) * self.num_envs

    def set_attr(self, name: str, values: Any) -> None:
        """Gymnasium's vector API: "params" takes one `Params` (or its values) per env, the
        parameters of each env's next episode (an env made with ``randomize``); any other
        attribute is the vector's, so its values must agree."""
        n = self.num_envs
        if not isinstance(values, (list, tuple)) or len(values) != n:
            raise ValueError(f"set_attr: values must be a list of num_envs = {n} values")
        if name == "params":
            if not self._rand.active:
                raise ValueError("set_attr('params'): this vector shares one model; make it with randomize=... "
                                 "to give envs their own parameters")
            rows = np.array([_params_row(v, f"values[{i}]") for i, v in enumerate(values)])
            for i, row in enumerate(rows):
                if not _valid(row, self._substep):
                    raise ValueError(f"values[{i}] is not a model this env can step")
            self._core.set_pending(list(range(n)), rows)
            return
        if name in self.PER_ENV:
            raise ValueError(f"set_attr: {name!r} is read-only (give a state with reset(options={{'state': ...}}))")
        first = values[0]
        if any(v is not first and v != first for v in values[1:]):
            raise ValueError(f"set_attr: {name!r} is one attribute of the whole vector; give every env the same value")
        setattr(self, name, first)

    def _refill(self, idx: np.ndarray) -> None:
        """Draws the next episode's parameters of the envs `idx` from their generators."""
        if self._rand.active and len(idx):
            rows = np.array([self._rand.draw(self._gens[i], self._substep) for i in idx])
            self._core.set_pending([int(i) for i in idx], rows)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        n = self.num_envs
        base = None
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (list, tuple, np.ndarray)):
            seeds = [_seed(s, f"seed[{i}]") for i, s in enumerate(seed)]
            if len(seeds) != n:
                raise ValueError(f"seed: a list of seeds must have num_envs = {n} entries, got {len(seeds)}")
        else:
            base = _seed(seed)
            seeds = [base + i for i in range(n)]
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        states = options.pop("state", None)
        rows = options.pop("params", None)
        if options:
            raise ValueError(f"options: unknown key(s) {sorted(options)}; known: ['params', 'reset_mask', 'state']")
        if rows is not None:
            if not isinstance(rows, (list, tuple)) or len(rows) != n:
                raise ValueError(f"options['params'] must be a list of num_envs = {n} Params (or their values each)")
            rows = np.array([_params_row(v, f"options['params'][{i}]") for i, v in enumerate(rows)])
            if not self._rand.active:
                if not (rows == np.asarray(self.nominal.values)).all():
                    raise ValueError("options['params']: this vector shares its nominal parameters; make it with "
                                     "randomize=... to give episodes their own")
                rows = None
            else:
                for i, row in enumerate(rows):
                    if not _valid(row, self._substep):
                        raise ValueError(f"options['params'][{i}] is not a model this env can step")
        if states is not None:
            states = _state_option(states, (n, 4))
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != np.bool_ or mask.shape != (n,):
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},)")
            if not mask.any():
                raise ValueError("options['reset_mask'] must select at least one env")
        if mask is not None and not self._started:
            raise ValueError("the first reset must reset every env (no reset_mask)")
        with _atomic(self):
            return self._reset(base, seeds, mask, states, rows)

    def _reset(self, base, seeds, mask, states, rows):
        n = self.num_envs
        self._started = True
        if base is not None:
            super().reset(seed=base)
        idx = np.arange(n) if mask is None else np.flatnonzero(mask)
        reseed, streams = [], []
        for i in idx:
            if seeds[i] is not None or self._gens[i] is None:
                self._gens[i] = seeding.np_random(seeds[i])[0]
                reseed.append(int(i))
                streams.append(_stream(self._gens[i]))
        if reseed:
            self._core.seed(reseed, streams)
        # A reseeded env's pending parameters are its new generator's first draw; the others'
        # were drawn ahead at their last reset.
        self._refill(np.array(reseed, dtype=int))
        if rows is not None:
            self._core.set_pending([int(i) for i in idx], rows[idx])
        self._core.reset(self._obs, mask, states)
        info = self._reset_info(idx)
        self._refill(idx)
        return self._obs.copy(), info

    def _reset_info(self, idx: np.ndarray) -> dict[str, Any]:
        """The randomized parameters of the envs `idx`' new episodes: {"params": {NAME: (N,)},
        "_params": mask}, the gymnasium vector layout."""
        if not self._rand.active or not len(idx):
            return {}
        mask = np.zeros(self.num_envs, bool)
        mask[idx] = True
        table = np.full((self.num_envs, len(PARAM_NAMES)), np.nan)
        for i in idx:
            table[i] = self._core.params(int(i))
        return {"params": {name: table[:, j] for j, name, _ in self._rand.specs}, "_params": mask}

    def step(self, actions: Any):
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        n, od = self.num_envs, self._core.obs_dim
        obs = np.empty((n, od), np.float32)
        reward = np.empty(n)
        terminated = np.empty(n, bool)
        truncated = np.empty(n, bool)
        resets = self._core.step(actions, obs, reward, terminated, truncated, self._flags, self._final)
        self._obs = obs
        infos: dict[str, Any] = {}
        done = terminated | truncated
        if done.any():
            # The finished episodes' diagnostics, as arrays with gymnasium's "_key" masks; a
            # step that ends no episode pays nothing for them.
            success, catch_time, max_after = (np.empty(self.num_envs, bool), np.empty(self.num_envs),
                                              np.empty(self.num_envs))
            self._core.stats(success, catch_time, max_after, last=True)
            caught = done & ~np.isnan(catch_time)
            for key, value, mask in zip(_STATS, (success, catch_time, max_after), (done, caught, caught)):
                infos[key] = value
                infos["_" + key] = mask
        if resets:
            idx = np.flatnonzero(self._flags)
            # The new episodes' randomized parameters, as a reset reports them.
            infos.update(self._reset_info(idx))
            self._refill(idx)
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                # The layout gymnasium's SyncVectorEnv gives same-step infos (its _add_info per
                # env, built in one pass): final_obs rows of the reset envs, final_info with the
                # finished episodes' statistics.
                mask = self._flags.copy()
                final = np.zeros_like(self._final)
                final[mask] = self._final[mask]
                infos["final_obs"], infos["_final_obs"] = final, mask
                infos["final_info"] = {k: v for k, v in infos.items() if k.lstrip("_") in _STATS}
                infos["_final_info"] = mask
        return obs, reward, terminated, truncated, infos

    def render(self):
        if self.render_mode != "rgb_array":
            gym.logger.warn("render() without render_mode='rgb_array'")
            return None
        if self._scene is None:
            from .render import FastScene

            self._scene = FastScene(self.nominal, title=self.task.replace("_", "-"))
        x, steps, u = self._core.state, self._core.episode_steps, self._core.last_u
        return tuple(self._scene.frame(float(steps[i]) * self.dt, float(x[i, 0]), float(x[i, 1]), float(u[i]))
                     for i in range(self._render_envs))

    def close_extras(self, **kwargs: Any) -> None:
        self._scene = None


def register() -> None:
    """Registers the environments with gymnasium (done on import; repeated calls are no-ops)."""
    for env_id, task in IDS.items():
        if env_id not in gym.envs.registry:
            gym.register(id=env_id, entry_point="rotpen.envs:RotpenEnv",
                         vector_entry_point="rotpen.envs:RotpenVectorEnv", kwargs={"task": task},
                         max_episode_steps=MAX_EPISODE_STEPS, disable_env_checker=False)


register()


def bench(seconds: float = 1.0, **kw: Any) -> dict[str, Any]:
    """Rows for ``rotpen bench``: see `rotpen.envs.benchmark`."""
    from .benchmark import run

    return run(seconds, **kw)
