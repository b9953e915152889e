"""`RotpenVectorEnv`: N rotary pendulums in one Rust call per step, gymnasium's vector API
over the core's `VecEnv` (the class both registered tasks' vector entry points are)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .. import _core
from ..params import PARAM_NAMES, Params, resolve
from .core import STATS, atomic, make_spaces, params_row, seed_arg, state_option, stream
from .randomize import Randomizer, valid_model
from .render import FastScene
from .single import RotpenEnv


class RotpenVectorEnv(VectorEnv):
    """N rotary pendulums in one Rust call per step (GIL released): the states, rewards,
    terminations, sensor noise and autoresets of all of them, the task of `RotpenEnv` (its
    spaces, rewards, starting state and episode end). Sub-env i seeded with s + i is the
    single env seeded with s + i, bit for bit. Made by ``gymnasium.make_vec(id, num_envs=N,
    vectorization_mode="vector_entry_point", ...)`` with the single env's options and:
    ``threads``; ``autoreset`` ("next_step", the default, "same_step" or "disabled": the
    gymnasium mode, ``metadata["autoreset_mode"]``); ``render_envs`` (``render()`` returns one
    frame per env, only the first that many). The vector truncates episodes by itself at
    ``max_episode_steps``; the catch diagnostics come at episode ends, as arrays with
    gymnasium's "_key" masks."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}
    #: The task when none is given (a task's class fixes its own).
    TASK = "swing_up"

    def __init__(self, num_envs: int = 1, task: str | None = None, *, params: Any = "paper",
                 randomize: dict | None = None, threads: int | None = None, render_mode: str | None = None,
                 render_envs: int | None = None, max_episode_steps: int | None = 500, **options: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode of the vector env must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        task = self.TASK if task is None else task
        self.task = task
        self.nominal = resolve(params, "params")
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
        self.single_action_space, self.single_observation_space = make_spaces(self.config, self.nominal, self._rand)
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
            rows = np.array([params_row(v, f"values[{i}]") for i, v in enumerate(values)])
            for i, row in enumerate(rows):
                if not valid_model(row, self._substep):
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
            seeds = [seed_arg(s, f"seed[{i}]") for i, s in enumerate(seed)]
            if len(seeds) != n:
                raise ValueError(f"seed: a list of seeds must have num_envs = {n} entries, got {len(seeds)}")
        else:
            base = seed_arg(seed)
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
            rows = np.array([params_row(v, f"options['params'][{i}]") for i, v in enumerate(rows)])
            if not self._rand.active:
                if not (rows == np.asarray(self.nominal.values)).all():
                    raise ValueError("options['params']: this vector shares its nominal parameters; make it with "
                                     "randomize=... to give episodes their own")
                rows = None
            else:
                for i, row in enumerate(rows):
                    if not valid_model(row, self._substep):
                        raise ValueError(f"options['params'][{i}] is not a model this env can step")
        if states is not None:
            states = state_option(states, (n, 4))
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != np.bool_ or mask.shape != (n,):
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},)")
            if not mask.any():
                raise ValueError("options['reset_mask'] must select at least one env")
        if mask is not None and not self._started:
            raise ValueError("the first reset must reset every env (no reset_mask)")
        with atomic(self):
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
                streams.append(stream(self._gens[i]))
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
            for key, value, mask in zip(STATS, (success, catch_time, max_after), (done, caught, caught)):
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
                infos["final_info"] = {k: v for k, v in infos.items() if k.lstrip("_") in STATS}
                infos["_final_info"] = mask
        return obs, reward, terminated, truncated, infos

    def render(self):
        if self.render_mode != "rgb_array":
            gym.logger.warn("render() without render_mode='rgb_array'")
            return None
        if self._scene is None:
            self._scene = FastScene(self.nominal, title=self.task.replace("_", "-"))
        x, steps, u = self._core.state, self._core.episode_steps, self._core.last_u
        return tuple(self._scene.frame(float(steps[i]) * self.dt, float(x[i, 0]), float(x[i, 1]), float(u[i]))
                     for i in range(self._render_envs))

    def close_extras(self, **kwargs: Any) -> None:
        self._scene = None
