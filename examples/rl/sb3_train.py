"""Reference results: stable-baselines3 (or sbx, its JAX version) learns rotpen's tasks:
``Balance-v0`` (hold the pendulum upright) and ``SwingUp-v0`` (swing up from hanging, catch and
hold upright: the paper's success criterion), with PPO or SAC.

    pip install stable-baselines3          # and CPU torch (or: pip install sbx-rl); rotpen needs neither
    python examples/rl/sb3_train.py --task swing-up --algo ppo   # --steps, --seed, --envs, --save; see --help

Training uses normalized actions and, for the swing-up, spreads the episodes' starts over the
whole circle (``x0_spread``: alpha uniform, so that near-upright states are seen early);
evaluation uses the task's default start (hanging for the swing-up, the paper's) with the
deterministic policy. It prints the success rate (``info["is_success"]``: for the swing-up,
caught within 10 deg, never past 90 deg after, held at least 1 s to the episode's end; for
Balance, upright to the episode's end), the env-steps and the wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

#: The registered id of each task.
TASKS = {"swing-up": "rotpen/SwingUp-v0", "balance": "rotpen/Balance-v0"}
#: Options of the training envs per task (rotpen.envs keyword arguments).
TRAIN = {"swing-up": {"action": "normalized", "x0_spread": [0.5, math.pi, 2.0, 2.0]},
         "balance": {"action": "normalized"}}
#: Options of the evaluation envs: the task's default start.
EVAL = {"action": "normalized"}
#: Each algorithm's hyperparameters and parallel envs (the discount: 0.995 per 10 ms step, a 2 s horizon).
ALGOS: dict[str, dict[str, Any]] = {
    "ppo": {"envs": 32, "kw": {"n_steps": 256, "batch_size": 2048, "n_epochs": 10, "gamma": 0.995,
                               "gae_lambda": 0.95, "learning_rate": 3e-4, "ent_coef": 0.0, "clip_range": 0.2,
                               "policy_kwargs": {"net_arch": [64, 64]}}},
    # SAC: one gradient step per env-step over 4 envs, a 2 s horizon too.
    "sac": {"envs": 4, "kw": {"gamma": 0.995, "learning_rate": 1e-3, "buffer_size": 1_000_000,
                              "batch_size": 256, "learning_starts": 10_000, "train_freq": 1,
                              "gradient_steps": 4, "policy_kwargs": {"net_arch": [256, 256]}}},
}


def evaluate(model: Any, episodes: int = 100, seed: int = 10_000, task: str = "swing-up",
             **options: Any) -> dict[str, float]:
    """The deterministic policy on `episodes` fresh episodes (one vector env, one episode
    each): the share caught and held, the mean catch time, the largest |alpha| after a catch."""
    import gymnasium as gym
    import rotpen.envs  # noqa: F401  (registers the ids)

    env = gym.make_vec(TASKS[task], num_envs=episodes, vectorization_mode="vector_entry_point",
                       autoreset="disabled", **{**EVAL, **options})
    obs, _ = env.reset(seed=seed)
    done = np.zeros(episodes, bool)
    success, catch = np.zeros(episodes, bool), np.full(episodes, np.nan)
    ret = np.zeros(episodes)
    while not done.all():
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, info = env.step(action)
        ret += np.where(done, 0.0, r)
        end = (term | trunc) & ~done
        if end.any():
            success[end] = info["is_success"][end]
            catch[end] = info["catch_time"][end]
        done |= term | trunc
    env.close()
    return {"success_rate": float(success.mean()), "mean_return": float(ret.mean()),
            "mean_catch_time_s": float(np.nanmean(catch)) if np.isfinite(catch).any() else math.nan,
            "episodes": episodes}


def algorithm(algo: str, lib: str = "sb3") -> Any:
    """The class of `algo` ("ppo" or "sac") from stable-baselines3 ("sb3") or sbx ("sbx")."""
    if lib == "sbx":
        import sbx

        return {"ppo": sbx.PPO, "sac": sbx.SAC}[algo]
    import stable_baselines3

    return {"ppo": stable_baselines3.PPO, "sac": stable_baselines3.SAC}[algo]


def train(steps: int = 2_000_000, seed: int = 0, envs: int | None = None, eval_every: int = 500_000,
          log: Any = print, task: str = "swing-up", algo: str = "ppo", lib: str = "sb3",
          **hyper: Any) -> tuple[Any, list[dict[str, Any]]]:
    """`algo` on `envs` native envs of `task` (the algorithm's default count if None);
    evaluates every `eval_every` env-steps. Returns the model and the evaluations (env-steps and
    wall time included)."""
    from rotpen.envs.sb3 import sb3_vec_env
    from stable_baselines3.common.callbacks import BaseCallback

    if lib == "sb3":
        import torch

        torch.set_num_threads(1)
    venv = sb3_vec_env(TASKS[task], num_envs=envs or ALGOS[algo]["envs"], threads=1, **TRAIN[task])
    venv.seed(seed)
    model = algorithm(algo, lib)("MlpPolicy", venv, seed=seed, verbose=0, **{**ALGOS[algo]["kw"], **hyper})
    history: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def record() -> None:
        row = {"task": task, "algo": f"{lib}-{algo}", "env_steps": model.num_timesteps,
               "wall_s": round(time.perf_counter() - t0, 1), **evaluate(model, task=task)}
        history.append(row)
        log(json.dumps(row))

    class Eval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next = eval_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                self.next += eval_every
                record()
            return True

    model.learn(steps, callback=Eval())
    if not history or history[-1]["env_steps"] != model.num_timesteps:
        record()
    venv.close()
    return model, history


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", choices=sorted(TASKS), default="swing-up")
    p.add_argument("--algo", choices=sorted(ALGOS), default="ppo")
    p.add_argument("--lib", choices=["sb3", "sbx"], default="sb3", help="stable-baselines3 or its JAX version")
    p.add_argument("--steps", type=int, default=2_000_000, help="env-steps of training (default 2,000,000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--envs", type=int, help="parallel envs (default: 32 for PPO, 4 for SAC)")
    p.add_argument("--eval-every", type=int, default=500_000, help="env-steps between evaluations")
    p.add_argument("--gamma", type=float, help="discount per step (default 0.995)")
    p.add_argument("--save", help="save the trained model to this .zip")
    a = p.parse_args(argv)
    hyper = {} if a.gamma is None else {"gamma": a.gamma}
    model, _ = train(a.steps, a.seed, a.envs, a.eval_every, task=a.task, algo=a.algo, lib=a.lib, **hyper)
    if a.save:
        model.save(a.save)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
