"""The native vector env as a stable-baselines3 ``VecEnv`` (SB3 is not a dependency of rotpen:
it is imported only when `sb3_vec_env` is called)::

    from stable_baselines3 import PPO
    from rotpen.envs.sb3 import sb3_vec_env

    venv = sb3_vec_env("rotpen/SwingUp-v0", num_envs=64)      # any rotpen.envs option as keyword
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=4096).learn(2_000_000)

SB3's VecEnv contract is gymnasium's same-step autoreset with per-env info dicts: a finished
env's returned observation is the next episode's first, its final one is in
``infos[i]["terminal_observation"]``, and ``infos[i]["TimeLimit.truncated"]`` tells a time
limit from a termination. The adapter runs the vector env with ``autoreset="same_step"`` and
translates; ``venv.seed(s)`` seeds env i with s + i at the next ``reset()``, as SB3 does.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from . import register


def sb3_vec_env(env_id: str = "rotpen/SwingUp-v0", num_envs: int = 64, **options: Any) -> Any:
    """A stable-baselines3 ``VecEnv`` over ``num_envs`` envs of ``env_id`` (one Rust call per step)."""
    try:
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError as e:
        raise ImportError("sb3_vec_env needs stable-baselines3 (pip install stable-baselines3); rotpen does not "
                          "depend on it") from e
    register()
    if options.get("autoreset", "same_step") != "same_step":
        raise ValueError("autoreset: stable-baselines3 expects same-step autoreset; leave the option out")
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        **{**options, "autoreset": "same_step"})

    class RotpenSB3VecEnv(VecEnv):
        """SB3's VecEnv API over `rotpen.envs.RotpenVectorEnv` (``self.venv``)."""

        def __init__(self, venv: Any) -> None:
            self.venv = venv  # before VecEnv.__init__, which reads render_mode through get_attr
            self._actions: np.ndarray | None = None
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

        def reset(self) -> np.ndarray:
            seeds = list(getattr(self, "_seeds", [None] * self.num_envs))
            obs, _ = self.venv.reset(seed=None if all(s is None for s in seeds) else seeds)
            self._reset_seeds()
            if hasattr(self, "_reset_options"):
                self._reset_options()
            self.reset_infos = [{} for _ in range(self.num_envs)]
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 1)

        def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
            obs, reward, terminated, truncated, info = self.venv.step(self._actions)
            dones = terminated | truncated
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            return obs, reward.astype(np.float32), dones, infos

        def close(self) -> None:
            self.venv.close()

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            setattr(self.venv, attr_name, value)

        def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list:
            # One vector env holds them all: the method runs once, its result stands for each.
            result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
            return [result for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
            return [False for _ in self._get_indices(indices)]

        def get_images(self) -> list[np.ndarray]:
            return list(self.venv.render() or [])

    return RotpenSB3VecEnv(venv)
