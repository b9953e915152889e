"""Gymnasium environments on the Rust plant (``pip install "rotpen[gym]"``; docs/guide/rl.md):
``import rotpen.envs`` registers ``rotpen/SwingUp-v0`` (`SwingUpEnv`) and ``rotpen/Balance-v0``
(`BalanceEnv`), each task documented in its class, for ``gymnasium.make`` and for
``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``."""

try:
    import gymnasium as gym
except ImportError as e:  # pragma: no cover - depends on the installation
    raise ImportError("rotpen.envs needs gymnasium 1.x: pip install 'rotpen[gym]'") from e

from .balance import BalanceEnv, BalanceVectorEnv
from .core import IDS, MAX_EPISODE_STEPS, OPTIONS, env_config
from .randomize import Randomizer
from .single import RotpenEnv
from .swing_up import SwingUpEnv, SwingUpVectorEnv
from .vector import RotpenVectorEnv

__all__ = ["IDS", "MAX_EPISODE_STEPS", "OPTIONS", "BalanceEnv", "BalanceVectorEnv", "Randomizer", "RotpenEnv",
           "RotpenVectorEnv", "SwingUpEnv", "SwingUpVectorEnv", "env_config", "register"]


def register() -> None:
    """Registers the environments with gymnasium (done on import; repeated calls are no-ops):
    ``rotpen/NAME-v0`` is class NAMEEnv, its vector entry point NAMEVectorEnv."""
    for env_id in IDS:
        name = env_id.split("/")[1].split("-")[0]
        if env_id not in gym.envs.registry:
            gym.register(id=env_id, entry_point=f"rotpen.envs:{name}Env",
                         vector_entry_point=f"rotpen.envs:{name}VectorEnv", max_episode_steps=MAX_EPISODE_STEPS,
                         disable_env_checker=False)


register()
