"""rotpen.envs: the gymnasium environments on the Rust plant (single and vector), their
formulas, seeding, domain randomization, pictures and benchmark rows."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import rotpen  # noqa: E402
import rotpen.envs as envs  # noqa: E402
from rotpen import PARAM_NAMES, Params  # noqa: E402
from rotpen.params import PARAM_TABLE  # noqa: E402

IDS = list(envs.IDS)


@pytest.fixture(autouse=True)
def _quiet():
    # gymnasium advises a [-1, 1] action space; ours is in volts by design.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(symmetric and normalized|infinity|too high|too low).*")
        yield


def _run(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        o, r, te, tr, _ = env.step(np.array([a], np.float32))
        out.append((o, r, te, tr))
        if te or tr:
            out.append(env.reset()[0])
    return out


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env
    from gymnasium.utils.passive_env_checker import env_render_passive_checker

    # The render check makes an env of every declared mode; "human" needs a display, checked
    # under a virtual one in test_human_window_shows_the_frames.
    check_env(gym.make(env_id).unwrapped, skip_render_check=True)
    rig = gym.make(env_id, render_mode="rgb_array", observation="measured", last_action=True, obs_delay=3,
                   noise_std=[1e-3, 2e-3], quantization=2 * math.pi / 4096, randomize={"m_p": {"rel_pct": 10}})
    check_env(rig.unwrapped, skip_render_check=True)
    rig.reset(seed=1)
    env_render_passive_checker(rig.unwrapped)
    assert rig.observation_space.shape == (3,)


def test_spaces_and_registration():
    env = gym.make("rotpen/SwingUp-v0")
    assert env.action_space.low[0] == -6.0 and env.action_space.high[0] == 6.0
    assert env.observation_space.shape == (6,)
    obs, _ = env.reset(seed=0)
    assert abs(obs[2] + 1) < 0.01  # cos(alpha) of a hanging pendulum
    bal = gym.make("rotpen/Balance-v0", observation="angles")
    obs, _ = bal.reset(seed=0)
    assert abs(obs[1]) <= 0.05 and bal.unwrapped.config["alpha_limit"] == 0.35
    envs.register()  # a second registration is a no-op
    v = gym.make_vec("rotpen/SwingUp-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(v, gym.vector.VectorEnv) and isinstance(v, envs.RotpenVectorEnv)
    assert v.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert v.observation_space.shape == (3, 6) and v.action_space.shape == (3, 1)
    assert {o["path"] for o in envs.OPTIONS} >= {"dt", "substeps", "reward.voltage", "obs_delay", "noise_std"}


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode(env_id):
    kw = {"noise_std": [2e-3, 2e-3], "randomize": {"L_p": {"rel_normal_pct": 5}}, "max_episode_steps": 50}
    actions = np.random.default_rng(0).uniform(-6, 6, 150)
    a = _run(gym.make(env_id, **kw), actions, seed=7)
    b = _run(gym.make(env_id, **kw), actions, seed=7)
    c = _run(gym.make(env_id, **kw), actions, seed=8)
    flat = [np.concatenate([np.ravel(x) for x in (s if isinstance(s, tuple) else (s,))]) for s in a]
    assert all(np.array_equal(x, np.concatenate([np.ravel(y) for y in (t if isinstance(t, tuple) else (t,))]))
               for x, t in zip(flat, b))
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_vector_env_is_n_single_envs_exactly(mode):
    """The native vector env against gymnasium's SyncVectorEnv over single envs (same seeds,
    same actions): every observation, reward, flag and same-step info equal, across a chunk
    boundary (N > 256), with noise, quantization, delay, last action and randomization."""
    n = 260
    kw = dict(randomize={"m_p": {"rel_pct": 20}, "V_max": {"uniform": [4.0, 6.0]}}, noise_std=[2e-3, 2e-3],
              quantization=1e-3, obs_delay=1, last_action=True, max_episode_steps=20, autoreset=mode)
    vec = gym.make_vec("rotpen/Balance-v0", num_envs=n, vectorization_mode="vector_entry_point", threads=2, **kw)
    sync = gym.make_vec("rotpen/Balance-v0", num_envs=n, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": vec.metadata["autoreset_mode"]}, **kw)
    o1, _ = vec.reset(seed=3)
    o2, _ = sync.reset(seed=3)
    assert np.array_equal(o1, o2)
    rng = np.random.default_rng(1)
    ends = 0
    for k in range(60):
        a = rng.uniform(-8, 8, (n, 1)).astype(np.float32)
        r1, r2 = vec.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            assert np.array_equal(x, y), k
        # The native vector reports the episode statistics at episode ends only (the single
        # env at every step): equal where an episode ended.
        stats = {"is_success", "catch_time", "max_abs_alpha_after_catch"}
        stats |= {"_" + k for k in stats}
        assert set(r1[4]) - stats == set(r2[4]) - stats
        done = r1[2] | r1[3]
        if done.any() and mode == "next_step":
            assert np.array_equal(r1[4]["is_success"][done], r2[4]["is_success"][done])
            caught = r1[4]["_catch_time"]
            assert np.array_equal(caught, done & r2[4].get("_catch_time", np.zeros(n, bool)))
            assert np.array_equal(r1[4]["catch_time"][caught], r2[4]["catch_time"][caught])
        if "final_obs" in r1[4]:
            assert np.array_equal(r1[4]["_final_obs"], r2[4]["_final_obs"])
            for i in np.flatnonzero(r1[4]["_final_obs"]):
                assert np.array_equal(r1[4]["final_obs"][i], r2[4]["final_obs"][i])
        ends += int((r1[2] | r1[3]).sum())
    assert ends > n  # every env ended at least one episode (terminated or truncated)
    assert [vec.params(i).m_p for i in range(5)] == [e.unwrapped.params.m_p for e in sync.envs[:5]]
    # A later reset without a seed continues each env's streams, in both.
    assert np.array_equal(vec.reset()[0], sync.reset()[0])


def test_vector_reset_mask_and_seed_lists():
    v = gym.make_vec("rotpen/SwingUp-v0", num_envs=4, vectorization_mode="vector_entry_point",
                     autoreset="disabled")
    with pytest.raises(gym.error.ResetNeeded):
        v.step(np.zeros((4, 1), np.float32))
    obs, _ = v.reset(seed=[10, 11, 12, 13])
    single = gym.make("rotpen/SwingUp-v0")
    assert np.array_equal(obs[2], single.reset(seed=12)[0])
    for _ in range(5):
        after, *_ = v.step(np.ones((4, 1), np.float32))
    mask = np.array([False, True, False, False])
    again, _ = v.reset(seed=[None, 11, None, None], options={"reset_mask": mask})
    assert np.array_equal(again[1], obs[1]) and np.array_equal(again[0], after[0])
    state = np.tile([0.1, 0.2, 0.0, 0.0], (4, 1))
    _, _ = v.reset(options={"state": state})
    assert np.array_equal(v.state, state)
    with pytest.raises(ValueError, match="reset_mask"):
        v.reset(options={"reset_mask": np.zeros(4, bool)})
    with pytest.raises(ValueError, match="num_envs = 4"):
        v.reset(seed=[1, 2])


def test_reward_termination_and_observation_timing():
    """r, terminated and the observation follow the documented formulas on the state the step
    reached; with obs_delay the observation is that many steps old."""
    w = {"upright": 1.0, "voltage": 0.3, "arm_speed": 0.01, "arm_travel": 0.2}
    env = gym.make("rotpen/Balance-v0", observation="angles", reward=w).unwrapped
    late = gym.make("rotpen/Balance-v0", observation="angles", obs_delay=2).unwrapped
    env.reset(seed=4, options={"state": [0.1, 0.05, 0.0, 0.0]})
    late.reset(seed=4, options={"state": [0.1, 0.05, 0.0, 0.0]})
    history = []
    for k in range(400):
        a = 7.0 if k % 3 else -2.0
        obs, r, te, tr, _ = env.step(np.array([a], np.float32))
        lobs = late.step(np.array([a], np.float32))[0]
        x = env.state
        alpha = math.remainder(x[1], 2 * math.pi)
        u = min(a, 6.0) / 6.0
        want = w["upright"] * (1 + math.cos(x[1])) / 2 - w["voltage"] * u * u - w["arm_speed"] * x[2] ** 2 \
            - w["arm_travel"] * (1 - math.cos(x[0])) / 2
        assert r == pytest.approx(want, abs=1e-14)
        assert np.array_equal(obs, np.array([x[0], alpha, x[2], x[3]], np.float32))
        history.append(obs)
        if k >= 2:
            assert np.array_equal(lobs, history[k - 2])
        assert te == (abs(alpha) > 0.35) and not tr
        if te:
            break
    assert te, "the pendulum never passed the limit"


def test_truncation_after_max_episode_steps():
    env = gym.make("rotpen/SwingUp-v0", dt=0.02, max_episode_steps=25)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, np.float32))[3] for _ in range(25)]
    assert flags == [False] * 24 + [True]


def test_every_parameter_enters_the_dynamics():
    """Each parameter, drawn per episode by the randomization, changes the trajectory (all but
    m_r, which the model does not use: J_r is the arm's inertia), and the trajectory is a
    fresh Plant's with those parameters: the derived constants are recomputed."""
    actions = np.tile([8.0, -8.0, 3.0, -1.0], 25)  # 8 V exceeds V_max, so V_max matters
    x0 = [0.05, 0.3, 0.2, -0.4]
    base = Params.paper()
    PARAM_MAX = {row["name"]: row["max"] for row in PARAM_TABLE}

    def trajectory(randomize):
        env = gym.make("rotpen/SwingUp-v0", observation="angles", dt=0.01, randomize=randomize).unwrapped
        env.reset(seed=0, options={"state": x0})
        p = env.params
        states = []
        for a in actions:
            env.step(np.array([a], np.float32))
            states.append(env.state)
        return p, np.array(states)

    _, nominal = trajectory(None)
    unchanged = []
    for name in PARAM_NAMES:
        v = base[name] * 1.3 if base[name] != 0 else 1e-3
        if v > PARAM_MAX[name]:  # the efficiencies are at most 1
            v = base[name] * 0.7
        if name in ("Fc_r", "Fc_p"):
            # The envs step on the SIMD kernels, which do not model Coulomb friction: a draw
            # of it is refused by name, never simulated without it.
            with pytest.raises(ValueError, match=f"{name}.*do not model Coulomb friction"):
                trajectory({name: {"uniform": [v, v]}})
            continue
        p, traj = trajectory({name: {"uniform": [v, v]}})
        assert p[name] == pytest.approx(v) and p.replace(**{name: base[name]}) == base
        plant = rotpen.Plant(p, x0, substeps=2)
        want = plant.run(np.clip(actions, -p.V_max, p.V_max), 0.01)
        assert np.allclose(traj, want, rtol=1e-9, atol=1e-9), name
        if np.array_equal(traj, nominal):
            unchanged.append(name)
    assert unchanged == ["m_r"]


def test_randomization_draws_and_errors():
    env = gym.make("rotpen/Balance-v0", randomize={"R_m": {"rel_pct": 10}, "B_p": {"normal": [0.0005, 0.001]}})
    drawn = []
    for k in range(30):
        env.reset(seed=k)
        p = env.unwrapped.params
        drawn.append((p.R_m, p.B_p))
    r, b = np.array(drawn).T
    assert np.all(np.abs(r / 8.4 - 1) <= 0.1) and np.ptp(r) > 0.5
    assert np.all(b >= 0) and np.ptp(b) > 0  # a negative damping draw is drawn again
    # Draws in every range whose mass matrix is singular are drawn again too (not a reset error).
    tiny = gym.make("rotpen/Balance-v0", params={"preset": "paper", "J_r": 1e-4, "J_p": 1e-4},
                    randomize={"J_r": {"loguniform": [1e-12, 1e-2]}, "J_p": {"loguniform": [1e-12, 1e-2]}})
    for k in range(20):
        tiny.reset(seed=k)
        rotpen._core.validate_params(tiny.unwrapped.params.values)
    for bad, match in [({"nope": {"uniform": [1, 2]}}, "unknown parameter"),
                       ({"m_p": [0.1, 0.2]}, "randomize.m_p: give a distribution"),
                       ({"m_p": {"normal": [0.1, -1]}}, "randomize.m_p"),
                       ({"m_p": {"uniform": [-2, -1]}}, "no valid draw"),
                       ({"J_r": {"loguniform": [1e-12, 1e-11]}, "J_p": {"loguniform": [1e-12, 1e-11]}},
                        "no valid draw"),
                       ("m_p", "randomize must be a dict")]:
        with pytest.raises(ValueError, match=match):
            gym.make("rotpen/Balance-v0", randomize=bad).reset(seed=0)


def test_bad_input_is_a_value_error_naming_it():
    env = gym.make("rotpen/SwingUp-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action = nan is not finite"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="one value"):
        env.step(np.zeros(2))
    for kw, field in [({"dt": -1.0}, "dt"), ({"observation": "pixels"}, "observation"), ({"bogus": 1}, "bogus"),
                      ({"reward": {"voltage": -1}}, "reward.voltage"),
                      ({"obs_delay": 100}, "obs_delay"), ({"noise_std": [0.1]}, "noise_std")]:
        with pytest.raises(rotpen.ConfigError) as e:
            gym.make("rotpen/SwingUp-v0", **kw)
        assert e.value.field == field
    with pytest.raises(rotpen.ConfigError) as e:  # gym.make's TimeLimit refuses it first
        envs.RotpenEnv("swing_up", max_episode_steps=0)
    assert e.value.field == "max_episode_steps"
    with pytest.raises(ValueError, match="params"):
        gym.make("rotpen/SwingUp-v0", params="nope")
    with pytest.raises(ValueError, match="render_mode"), pytest.warns(UserWarning, match="render_mode"):
        gym.make("rotpen/SwingUp-v0", render_mode="ascii")  # gymnasium warns, the env refuses
    with pytest.raises(ValueError, match="options: unknown"):
        env.reset(options={"x0": [0, 0, 0, 0]})
    v = gym.make_vec("rotpen/SwingUp-v0", num_envs=2, vectorization_mode="vector_entry_point")
    v.reset(seed=0)
    with pytest.raises(ValueError, match="actions must have shape"):
        v.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="actions\\[1\\] = inf"):
        v.step(np.array([0.0, np.inf]))
    state = v.state
    v.step(np.zeros(2))  # the refused steps advanced nothing
    assert not np.array_equal(v.state, state) and v.unwrapped._core.episode_steps.tolist() == [1, 1]


def test_a_step_beyond_rk4s_stability_limit_is_refused_with_the_substeps_to_use():
    # Refused where it is given: when the vector is made, not at its first step.
    with pytest.raises(ValueError, match="stability limit.*at least 5 substeps"):
        gym.make_vec("rotpen/SwingUp-v0", num_envs=2, vectorization_mode="vector_entry_point", dt=1.0,
                     substeps=1)


def test_divergence_is_an_error_until_reset():
    v = gym.make_vec("rotpen/SwingUp-v0", num_envs=2, vectorization_mode="vector_entry_point", dt=0.2,
                     substeps=1, max_episode_steps=500, x0=[0, 0, 50, 80], x0_spread=[0, 0, 0, 0])
    v.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        for _ in range(50):
            v.step(np.full(2, 6.0))
    with pytest.raises(ValueError, match="reset every env"):
        v.step(np.zeros(2))
    v.reset()
    v.step(np.zeros(2))


def test_rgb_frames_show_the_state():
    env = gym.make("rotpen/SwingUp-v0", render_mode="rgb_array")
    env.reset(seed=0)
    a = env.render()
    for _ in range(40):
        env.step(np.array([6.0], np.float32))
    b = env.render()
    assert a.shape == (360, 480, 3) and a.dtype == np.uint8
    assert (a < 128).any(axis=2).mean() > 0.01  # something is drawn
    assert np.abs(a.astype(int) - b).sum(axis=2).astype(bool).mean() > 0.005  # and it moved
    v = gym.make_vec("rotpen/SwingUp-v0", num_envs=3, vectorization_mode="vector_entry_point",
                     render_mode="rgb_array", render_envs=2)
    v.reset(seed=0)
    frames = v.render()
    assert len(frames) == 2 and frames[0].shape == (360, 480, 3)


def test_human_mode_without_a_display_says_so_once_and_breaks_nothing(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is Linux's $DISPLAY")
    env = gym.make("rotpen/SwingUp-v0", render_mode="human")  # no window yet
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.zeros(1, np.float32))
    said = [str(w.message) for w in seen if "needs a display" in str(w.message)]
    assert len(said) == 1


HUMAN = """
import warnings; warnings.simplefilter("ignore")
import numpy as np, gymnasium as gym, rotpen.envs
from gymnasium.utils.env_checker import check_env
env = gym.make("rotpen/SwingUp-v0", render_mode="human")
env.reset(seed=0)
for _ in range(3):
    env.step(np.array([6.0], np.float32))
u = env.unwrapped
frame = u._renderer.frame(u.time, u.state, 6.0)
img = u._renderer.window._image
assert (img.width(), img.height()) == (480, 360)
for x, y in [(120, 150), (60, 300), (400, 40), (300, 200)]:
    assert tuple(img.get(x, y)) == tuple(frame[y, x]), (x, y)
env.close()
for eid in rotpen.envs.IDS:
    check_env(gym.make(eid).unwrapped)  # every declared render mode
print("ok")
"""


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run for a virtual display")
def test_human_window_shows_the_frames():
    r = subprocess.run(["xvfb-run", "-a", sys.executable, "-c", HUMAN], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]


def test_sb3_adapter_follows_the_vec_env_contract(monkeypatch):
    """The SB3 adapter against a stand-in for SB3's VecEnv base (SB3 needs torch, which is not
    installed here): same-step resets with terminal_observation and TimeLimit.truncated."""
    import types

    class VecEnv:  # SB3 2.x's constructor contract: reads render_mode through get_attr
        def __init__(self, num_envs, observation_space, action_space):
            self.num_envs, self.observation_space, self.action_space = num_envs, observation_space, action_space
            self._seeds = [None] * num_envs
            self.render_mode = self.get_attr("render_mode")[0]

        def _reset_seeds(self):
            self._seeds = [None] * self.num_envs

        def seed(self, seed):
            self._seeds = [seed + i for i in range(self.num_envs)]

        def _get_indices(self, indices):
            return range(self.num_envs) if indices is None else ([indices] if isinstance(indices, int) else indices)

        def step(self, actions):
            self.step_async(actions)
            return self.step_wait()

    mod = types.ModuleType("stable_baselines3.common.vec_env")
    mod.VecEnv = VecEnv
    for name in ("stable_baselines3", "stable_baselines3.common"):
        monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    monkeypatch.setitem(sys.modules, "stable_baselines3.common.vec_env", mod)
    from rotpen.envs.sb3 import sb3_vec_env

    kw = dict(max_episode_steps=10, x0_spread=[0.1, 0.3, 0.5, 0.5])
    sb = sb3_vec_env("rotpen/Balance-v0", num_envs=6, **kw)
    ref = gym.make_vec("rotpen/Balance-v0", num_envs=6, vectorization_mode="vector_entry_point",
                       autoreset="same_step", **kw)
    sb.seed(5)
    assert np.array_equal(sb.reset(), ref.reset(seed=5)[0])
    seen = {"terminated": 0, "truncated": 0}
    for k in range(40):
        a = np.full((6, 1), 4.0 if k % 2 else -4.0, np.float32)
        obs, rew, dones, infos = sb.step(a)
        o, r, te, tr, info = ref.step(a)
        assert np.array_equal(obs, o) and np.allclose(rew, r) and np.array_equal(dones, te | tr)
        for i in np.flatnonzero(dones):
            assert np.array_equal(infos[i]["terminal_observation"], info["final_obs"][i])
            assert infos[i]["TimeLimit.truncated"] == bool(tr[i] and not te[i])
            seen["truncated" if infos[i]["TimeLimit.truncated"] else "terminated"] += 1
        assert all(not infos[i] for i in np.flatnonzero(~dones))
    assert seen["terminated"] and seen["truncated"]
    assert sb.get_attr("num_envs") == [6] * 6 and sb.env_is_wrapped(gym.wrappers.vector.ClipAction) == [False] * 6
    assert sb.get_attr("params", indices=[3])[0] == sb.native.params(3)
    assert sb.env_method("params", indices=[2, 4]) == [sb.native.params(2), sb.native.params(4)]
    wrapped = sb3_vec_env("rotpen/Balance-v0", num_envs=2, wrappers=[gym.wrappers.vector.ClipAction], **kw)
    assert wrapped.env_is_wrapped(gym.wrappers.vector.ClipAction) == [True, True]
    wrapped.seed(0)
    wrapped.reset()
    wrapped.step(np.full((2, 1), 100.0, np.float32))
    with pytest.raises(ValueError, match="same-step"):
        sb3_vec_env("rotpen/Balance-v0", num_envs=2, autoreset="next_step")


def test_bench_rows_have_the_bench_layout():
    from rotpen.bench import envs as env_bench

    out = env_bench.run(0.02, log=lambda s: None, asynchronous=False)
    for name in ("rotpen_vector_n4096_t2", "rotpen_vector_n4096_t1", "rotpen_vector_n4096_t2_noisy",
                 "rotpen_sync_n16", "rotpen_single", "pendulum_v1_sync_n16", "pendulum_v1_single"):
        row = out["results"][name]
        assert row["rate"] > 0 and row["work"] > 0 and row["desc"]
    names = [r["name"] for r in out["ratios"]]
    assert "vector env vs SyncVectorEnv of the single env" in names
    assert all(r["ratio"] is not None and r["ratio"] > 0 for r in out["ratios"])


def test_the_native_vector_checks_types_not_coerces_them():
    for n, kw, match in [(True, {}, "num_envs must be an integer"), (2.0, {}, "num_envs must be an integer"),
                         (4, {"threads": True}, "threads must be an integer"),
                         (4, {"threads": 0}, "threads must be in")]:
        with pytest.raises(ValueError, match=match):
            rotpen._core.VecEnv("swing_up", None, Params(), n, **kw)
    v = rotpen._core.VecEnv("swing_up", None, Params(), 2)
    obs = np.zeros((2, 6), np.float32)
    for states, match in [(np.full((2, 4), "0.1"), "real numbers"), (np.zeros((2, 4), complex), "real numbers"),
                          ([[0, 3e6, 0, 0], [0, 0, 0, 0]], "valid range")]:
        with pytest.raises(ValueError, match=match):
            v.reset(obs, states=states)
    with pytest.raises(ValueError, match="real numbers"):
        v.set_pending([0], np.full((1, 16), "1"))
