"""It learns: the cross-entropy method over a linear policy on the vector env balances the
pendulum from scratch, and the learned gains then run the paper's tracking scenario as its
controller, compared with the paper's K in one table (printed with pytest -s)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from rotpen.envs import learn  # noqa: E402


def test_cem_learns_to_balance_and_track():
    res = learn.cross_entropy(generations=10, population=48, episodes=4, seed=0, threads=2)
    first, last = res.history[0], res.history[-1]
    # From scratch (gains drawn around zero): the first generation drops the pendulum, the last holds it.
    assert first["elite_return"] < 0.8 * first["max_return"]
    assert last["elite_return"] > 0.99 * last["max_return"]
    fresh = learn.evaluate(res.k, episodes=64, seed=999)
    assert fresh["upright_share"] == 1.0
    paper, learned, table = learn.compare(res.k)
    print("\n" + table)
    assert learned["all_waypoints"] and learned["upright_throughout"]
    assert learned["max_abs_alpha_deg"] < 15 and learned["max_abs_u"] <= 6.0
    assert paper["all_waypoints"]
    assert not np.allclose(res.k, [-13.98, 293.8, -8.33, 31.38], rtol=0.2)  # its own gains, not the paper's


def _example():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "examples" / "rl" / "sb3_train.py"
    spec = importlib.util.spec_from_file_location("sb3_train", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    return example


#: The documented reference results (docs/guide/rl.md): task, algorithm, library, env-steps.
REFERENCES = [("swing-up", "ppo", "sb3", 3_000_000), ("balance", "ppo", "sb3", 750_000),
              ("balance", "sac", "sbx", 40_000)]


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").environ.get("RUN_RL_REFERENCE"),
                    reason="the RL reference results train for minutes to half an hour: RUN_RL_REFERENCE=1 to run them")
@pytest.mark.parametrize("task, algo, lib, steps", REFERENCES)
def test_reference_results(task, algo, lib, steps):
    """The documented reference results (docs/guide/rl.md): with the example's settings, seed 0,
    >= 90 % of fresh evaluation episodes succeed from the task's default start (for the
    swing-up: caught and held from hanging) within the documented env-steps."""
    pytest.importorskip("stable_baselines3")
    if lib == "sbx":
        pytest.importorskip("sbx")
    example = _example()
    model, history = example.train(steps=steps, seed=0, eval_every=steps // 6, log=print, task=task, algo=algo,
                                   lib=lib)
    final = example.evaluate(model, episodes=200, seed=424242, task=task)
    print(history, final)
    assert final["success_rate"] >= 0.9
