"""rotpen.envs, the API RL code expects: info keys (is_success and the catch diagnostics, the
randomized parameters), normalized actions, max_episode_steps through the spec, pickle and
deepcopy, complete episode starts through reset(options=...), the vector's get_attr /
set_attr / call, refusals of mistyped arguments, headless rendering and check_env."""

from __future__ import annotations

import copy
import math
import pickle
import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import rotpen.envs as envs  # noqa: E402
from rotpen import Params  # noqa: E402

IDS = list(envs.IDS)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(symmetric and normalized|infinity|too high|too low).*")
        yield


def _vec(n, task="rotpen/SwingUp-v0", **kw):
    return gym.make_vec(task, num_envs=n, vectorization_mode="vector_entry_point", **kw)


def test_reward_is_a_function_of_the_observation():
    """The swing-up reward: 1 - |alpha|/pi minus light penalties, with the arm entering
    through its cosine: states one whole turn of the arm apart observe and score alike."""
    env = gym.make("rotpen/SwingUp-v0").unwrapped
    w = env.config["reward"]
    assert w["upright_linear"] == 1.0 and w["upright"] == 0.0
    rows = []
    for turns in (0, 1, 2):
        env.reset(seed=0, options={"state": [0.3 + 2 * math.pi * turns, 2.0, 0.4, -1.0]})
        obs, r, *_ = env.step(np.array([1.5], np.float32))
        rows.append((obs, r))
        x, u = env.state, 1.5 / 6.0
        a = abs(math.remainder(x[1], 2 * math.pi))
        want = (1 - a / math.pi) - w["voltage"] * u * u - w["arm_speed"] * x[2] ** 2 \
            - w["arm_travel"] * (1 - math.cos(x[0])) / 2
        assert r == pytest.approx(want, abs=1e-12)
    for obs, r in rows[1:]:
        assert np.allclose(obs, rows[0][0], atol=1e-5) and r == pytest.approx(rows[0][1], abs=1e-9)
    # Doing nothing from hanging scores 0; any swing scores more (not a local optimum).
    env.reset(seed=0, options={"state": [0, math.pi, 0, 0]})
    assert env.step(np.zeros(1, np.float32))[1] == pytest.approx(0.0, abs=1e-12)
    env.reset(seed=0, options={"state": [0, math.pi, 0, 0]})
    swing = sum(env.step(np.array([3.0 if (k // 20) % 2 else -3.0], np.float32))[1] for k in range(100))
    assert swing > 1.0


def test_info_reports_success_and_the_catch_diagnostics():
    env = gym.make("rotpen/Balance-v0", x0_spread=[0, 0, 0, 0], max_episode_steps=150)
    obs, info = env.reset(seed=0)
    assert info == {}
    for _ in range(150):
        obs, r, te, tr, info = env.step(np.zeros(1, np.float32))
        assert set(info) == {"is_success", "catch_time", "max_abs_alpha_after_catch"}  # caught at once
        assert info["catch_time"] == pytest.approx(0.01)  # upright at rest: caught at the first step
        if te or tr:
            break
    # Balance from exactly upright with no input stays up (an unstable equilibrium, exactly
    # hit): held 1.5 s, a success.
    assert tr and not te and info["is_success"] is True
    # Pushed off, the pendulum falls: terminated, not a success, the largest angle reported.
    env.reset(seed=0, options={"state": [0, 0.15, 0, 0.5]})
    while True:
        *_, te, tr, info = env.step(np.zeros(1, np.float32))
        if te or tr:
            break
    assert te and info["is_success"] is False and info["max_abs_alpha_after_catch"] > 0.35
    # From hanging, nothing caught: NaN diagnostics.
    sw = gym.make("rotpen/SwingUp-v0")
    sw.reset(seed=0)
    info = sw.step(np.zeros(1, np.float32))[4]
    assert info == {"is_success": False}


def test_vector_info_arrays_at_episode_end_and_randomized_params_at_reset():
    v = _vec(5, "rotpen/Balance-v0", max_episode_steps=20, randomize={"m_p": {"rel_pct": 10}})
    obs, info = v.reset(seed=3)
    assert info["_params"].all() and info["params"]["m_p"].shape == (5,)
    assert np.array_equal(info["params"]["m_p"], [v.params(i).m_p for i in range(5)])
    for k in range(20):
        obs, r, te, tr, info = v.step(np.zeros((5, 1), np.float32))
        if k < 19:
            assert "is_success" not in info or not (te | tr).all()
    assert tr.all() and info["_is_success"].all()
    single = [gym.make("rotpen/Balance-v0", max_episode_steps=20, randomize={"m_p": {"rel_pct": 10}})
              for _ in range(5)]
    for i, e in enumerate(single):
        e.reset(seed=3 + i)
        for _ in range(20):
            *_, si = e.step(np.zeros(1, np.float32))
        assert si["is_success"] == info["is_success"][i]
        assert si.get("catch_time") == (info["catch_time"][i] if info["_catch_time"][i] else None)


def test_normalized_actions():
    env = gym.make("rotpen/SwingUp-v0", action="normalized")
    volts = gym.make("rotpen/SwingUp-v0")
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0
    env.reset(seed=1)
    volts.reset(seed=1)
    for a in (0.5, -1.0, 2.0, 0.25):
        o1 = env.step(np.array([a], np.float32))[0]
        o2 = volts.step(np.array([6.0 * a], np.float32))[0]
        assert np.array_equal(o1, o2)
    assert env.unwrapped._core.last_u[0] == 1.5


def test_max_episode_steps_through_the_spec():
    env = gym.make("rotpen/SwingUp-v0")
    assert env.spec.max_episode_steps == envs.MAX_EPISODE_STEPS == 500
    long = gym.make("rotpen/SwingUp-v0", max_episode_steps=1000)
    assert long.spec.max_episode_steps == 1000
    long.reset(seed=0)
    flags = [long.step(np.zeros(1, np.float32))[3] for _ in range(1000)]
    assert flags == [False] * 999 + [True]
    from gymnasium.wrappers import TimeAwareObservation

    TimeAwareObservation(gym.make("rotpen/Balance-v0")).reset(seed=0)
    v = _vec(2, max_episode_steps=7)
    v.reset(seed=0)
    assert [v.step(np.zeros(2))[3].all() for _ in range(7)] == [False] * 6 + [True]
    raw = envs.RotpenEnv("swing_up", max_episode_steps=3)
    raw.reset(seed=0)
    assert [raw.step(0.0)[3] for _ in range(3)] == [False, False, True]
    with pytest.raises(Exception, match="duration"):
        gym.make("rotpen/SwingUp-v0", duration=2.0)


def _trace(env, n, actions):
    out = []
    for k in range(n):
        r = env.step(actions[k])
        out.append(np.concatenate([np.ravel(x) for x in r[:4]]))
    return np.array(out)


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_continue_bit_for_bit(how):
    clone = (lambda e: pickle.loads(pickle.dumps(e))) if how == "pickle" else copy.deepcopy
    kw = dict(randomize={"m_p": {"rel_pct": 10}}, noise_std=[1e-3, 1e-3], obs_delay=2, max_episode_steps=40)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-6, 6, (200, 1)).astype(np.float32)
    env = gym.make("rotpen/Balance-v0", **kw).unwrapped
    env.reset(seed=4)
    _trace(env, 15, acts)
    twin = clone(env)
    assert twin.params == env.params and np.array_equal(twin.state, env.state)
    for e in (env, twin):  # and on through resets (the Python generator is copied too)
        e.reset()
    assert np.array_equal(_trace(env, 30, acts), _trace(twin, 30, acts))
    assert env.params == twin.params
    v = _vec(4, "rotpen/Balance-v0", autoreset="same_step", **kw)
    v.reset(seed=9)
    vacts = rng.uniform(-6, 6, (200, 4, 1)).astype(np.float32)
    _trace(v, 50, vacts)
    vt = clone(v)
    assert np.array_equal(_trace(v, 100, vacts[50:]), _trace(vt, 100, vacts[50:]))
    assert [p.m_p for p in v.get_attr("params")] == [p.m_p for p in vt.get_attr("params")]


def test_reset_options_restore_a_complete_episode_start():
    kw = dict(randomize={"m_p": {"rel_pct": 10}, "R_m": {"rel_pct": 10}})
    env = gym.make("rotpen/SwingUp-v0", **kw).unwrapped
    env.reset(seed=5)
    start, params = env.state, env.params
    ref = _trace(env, 40, np.full((40, 1), 2.0, np.float32))
    other = gym.make("rotpen/SwingUp-v0", **kw).unwrapped
    other.reset(seed=77)
    other.reset(options={"state": start, "params": params})
    assert other.params == params
    assert np.array_equal(_trace(other, 40, np.full((40, 1), 2.0, np.float32)), ref)
    plain = gym.make("rotpen/SwingUp-v0").unwrapped
    with pytest.raises(ValueError, match="randomize"):
        plain.reset(options={"params": params})
    plain.reset(options={"params": Params.paper()})  # its own parameters: fine
    v = _vec(3, **kw)
    v.reset(seed=0)
    rows = [params] * 3
    v.reset(options={"params": rows, "state": np.tile(start, (3, 1))})
    assert all(p == params for p in v.get_attr("params"))


def test_vector_get_attr_set_attr_call():
    v = _vec(3, "rotpen/Balance-v0", randomize={"m_p": {"rel_pct": 10}})
    v.reset(seed=2)
    ps = v.get_attr("params")
    assert len(ps) == 3 and ps[1] == v.params(1) and ps[0] != ps[1]
    assert v.get_attr("dt") == (0.01,) * 3
    assert np.array_equal(np.array(v.get_attr("state")), v.state)
    assert v.call("params") == ps
    new = [Params.paper()] * 3
    v.set_attr("params", new)
    v.reset()
    assert v.get_attr("params") == tuple(new)
    with pytest.raises(ValueError, match="no attribute"):
        v.get_attr("nope")
    with pytest.raises(ValueError, match="same value"):
        v.set_attr("foo", [1, 2, 3])
    with pytest.raises(ValueError, match="read-only"):
        v.set_attr("state", [0, 0, 0])
    v.set_attr("foo", [1, 1, 1])
    assert v.foo == 1


BAD_ACTIONS = ["1.0", b"1", True, np.bool_(False), 1 + 0j, np.array([1 + 0j]), np.array(["a"]), None, [[1, 2]],
               float("nan"), object()]


def test_coulomb_friction_is_refused_by_name():
    # The envs step on the SIMD kernels, which do not model it.
    with pytest.raises(ValueError, match=r"Fc_r.*do not model Coulomb friction"):
        envs.RotpenEnv("swing_up", params=Params.paper().replace(Fc_r=0.002))


@pytest.mark.parametrize("env_id", IDS)
def test_mistyped_arguments_are_refused_and_change_nothing(env_id):
    env = gym.make(env_id).unwrapped
    with pytest.raises(gym.error.ResetNeeded):
        env.step(0.0)  # the raw env refuses a step before any reset
    env.reset(seed=0)
    env.step(0.5)
    snap = env._core.snapshot()
    for a in BAD_ACTIONS:
        with pytest.raises(ValueError, match="action"):
            env.step(a)
    for seed in (True, False, np.bool_(True), -1, 1.5, "3"):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=seed)
    for state in ("0000", [0, True, 0, 0], [0, 1j, 0, 0], [0, "1", 0, 0], [0, 0, 0], [0, 1e300, 0, 0],
                  [0, np.nan, 0, 0]):
        with pytest.raises(ValueError, match="state"):
            env.reset(options={"state": state})
    with pytest.raises(ValueError, match="options"):
        env.reset(options="state")
    assert np.array_equal(env._core.snapshot(), snap, equal_nan=True)
    v = _vec(2, env_id)
    with pytest.raises(ValueError, match="seed"):
        v.reset(seed=True)
    with pytest.raises(ValueError, match=r"seed\[1\]"):
        v.reset(seed=[1, True])
    v.reset(seed=0)
    snap = v.unwrapped._core.snapshot()
    for a in (np.array([["a"], ["b"]]), np.array([True, False]), np.zeros(2, complex), "11"):
        with pytest.raises(ValueError, match="actions"):
            v.step(a)
    for state in (np.full((2, 4), "1"), np.zeros((2, 4), complex), np.array([[0, 1e300, 0, 0]] * 2)):
        with pytest.raises(ValueError, match="state"):
            v.reset(options={"state": state})
    assert np.array_equal(v.unwrapped._core.snapshot(), snap, equal_nan=True)


HEADLESS = """
import warnings
import gymnasium as gym, numpy as np, rotpen.envs
from gymnasium.utils.env_checker import check_env
for eid in rotpen.envs.IDS:
    check_env(gym.make(eid).unwrapped)  # default arguments: every declared render mode
env = gym.make("rotpen/SwingUp-v0", render_mode="human")
with warnings.catch_warnings(record=True) as seen:
    warnings.simplefilter("always")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(1, np.float32))
said = [str(w.message) for w in seen if "display" in str(w.message)]
assert len(said) == 1, said
print("ok")
"""


def test_check_env_passes_headless():
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-c", HEADLESS], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-3000:]


def test_vector_render_gives_a_frame_per_env_at_the_env_rate():
    v = _vec(3, render_mode="rgb_array")
    v.reset(seed=0)
    frames = v.render()
    assert len(frames) == 3 and frames[0].shape == (360, 480, 3)
    assert v.metadata["render_fps"] == 100
    assert gym.make("rotpen/SwingUp-v0", dt=0.02).metadata["render_fps"] == 50


def test_learn_help_prints_help():
    r = subprocess.run([sys.executable, "-m", "rotpen.envs.learn", "--help"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and "usage" in r.stdout and "elite mean return" not in r.stdout


def test_the_rl_guide_runs():
    """Every Python block of docs/guide/rl.md, top to bottom, in one namespace."""
    import re
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "guide" / "rl.md").read_text()
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, re.S))
    assert code
    r = subprocess.run([sys.executable, "-c", "import warnings; warnings.simplefilter('ignore')\n" + code],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]


def test_each_environment_documents_its_task_under_gymnasiums_headings():
    for env_id, task in envs.IDS.items():
        env = gym.make(env_id)
        cls = type(env.unwrapped)
        assert cls.TASK == task == env.unwrapped.task
        doc = cls.__doc__
        for heading in ("Action Space", "Observation Space", "Rewards", "Starting State", "Episode End", "Arguments"):
            assert f"## {heading}" in doc, (cls.__name__, heading)
        cfg = envs.env_config(task)
        for name, weight in cfg["reward"].items():
            assert f"w_{name} = {weight:g}" in doc, (cls.__name__, name)
        if cfg["alpha_limit"] is not None:
            assert f"alpha_limit = {cfg['alpha_limit']:g} rad" in doc
        env.close()
