"""Speed of the environments against gymnasium's own, in one process, as ratios.

Contenders, in env-steps per second (random actions drawn up front and cycled, so the rate is
the env's, not the action sampler's; every step includes the reward, termination, observation
and autoresets):

- ``rotpen/SwingUp-v0`` as the native vector env (``vectorization_mode="vector_entry_point"``)
  at N = 4096 on 2 threads and on 1, and on 2 with sensor noise and quantization;
- the same env as gymnasium's ``SyncVectorEnv`` over N single envs and ``AsyncVectorEnv``
  over 2 worker processes, and the single env from a Python loop (``gymnasium.make``, with
  gymnasium's default wrappers);
- gymnasium's classic ``Pendulum-v1`` vectorized the same ways (it has no vector entry point);
- the stable-baselines3 adapter (`rotpen.envs.sb3`) over the native vector env at N = 4096 (if
  stable-baselines3 is installed), against the native env;
- rendering (frames per second of ``render()`` in ``rgb_array`` mode): the env's renderer, the
  matplotlib `rotpen.animate.Scene` it replaced, and Pendulum-v1's (pygame; if installed).

``run(seconds)`` returns {"results": {name: row}, "ratios": [...], "notes": {...}} in the
layout of `rotpen.bench.timing` (a row: size, work, seconds, rate, cpu_per_wall, desc), for
``rotpen bench``; ``python -m rotpen.bench.envs`` prints the table.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from ..envs import register
from .targets import ASYNC_N, ENV_TARGETS, SYNC_N, VECTOR_N, rows
from .timing import Results, machine, measure, measure_group, table

#: The sensor of the noisy vector-env row (the paper's noise level and the SRV02 encoders).
NOISY = {"noise_std": [2e-3, 2e-3], "quantization": 2 * 3.141592653589793 / 4096}


def _vector(env_id: str, n: int, threads: int | None, mode: str, **kw: Any) -> gym.vector.VectorEnv:
    if mode == "vector_entry_point":
        return gym.make_vec(env_id, num_envs=n, vectorization_mode=mode, threads=threads, **kw)
    return gym.make_vec(env_id, num_envs=n, vectorization_mode=mode, **kw)


def _vector_case(env_id: str, n: int, mode: str, threads: int | None = None,
                 **kw: Any) -> Callable[[int], Callable[[], None]]:
    env = _vector(env_id, n, threads, mode, **kw)
    rng = np.random.default_rng(0)
    acts = [np.asarray(rng.uniform(env.single_action_space.low, env.single_action_space.high, (n, 1)),
                       dtype=env.action_space.dtype) for _ in range(16)]
    env.reset(seed=0)

    def make(steps: int) -> Callable[[], None]:
        def go() -> None:
            step = env.step
            for k in range(steps):
                step(acts[k & 15])
        return go
    make.env = env  # type: ignore[attr-defined]
    return make


def _single_case(env_id: str, **kw: Any) -> Callable[[int], Callable[[], None]]:
    env = gym.make(env_id, **kw)
    space = env.action_space
    rng = np.random.default_rng(0)
    acts = [np.asarray(rng.uniform(space.low, space.high), dtype=space.dtype) for _ in range(16)]
    env.reset(seed=0)

    def make(steps: int) -> Callable[[], None]:
        def go() -> None:
            step, reset = env.step, env.reset
            for k in range(steps):
                _, _, terminated, truncated, _ = step(acts[k & 15])
                if terminated or truncated:
                    reset()
        return go
    make.env = env  # type: ignore[attr-defined]
    return make


def _sb3_case(env_id: str, n: int, threads: int) -> Callable[[int], Callable[[], None]]:
    from ..envs.sb3 import sb3_vec_env

    venv = sb3_vec_env(env_id, num_envs=n, threads=threads)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-6, 6, (n, 1)).astype(np.float32) for _ in range(16)]
    venv.reset()

    def make(steps: int) -> Callable[[], None]:
        def go() -> None:
            step_async, step_wait = venv.step_async, venv.step_wait
            for k in range(steps):
                step_async(acts[k & 15])
                step_wait()
        return go
    make.env = venv  # type: ignore[attr-defined]
    return make


def _render_case(render: Callable[[int], Any]) -> Callable[[int], Callable[[], None]]:
    def make(steps: int) -> Callable[[], None]:
        def go() -> None:
            for k in range(steps):
                render(k)
        return go
    return make


def _env_render(env_id: str) -> Callable[[int], Any]:
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    space = env.action_space

    def render(k: int) -> Any:
        env.step(np.asarray(space.high if k % 40 < 20 else space.low, dtype=space.dtype))
        return env.render()
    return render


def _scene_render() -> Callable[[int], Any]:
    from ..animate import Scene

    scene = Scene(title="swing-up")
    return lambda k: scene.frame(0.01 * k, 0.05 * k, 0.1 * k, 3.0)


def run(seconds: float = 1.0, log: Callable[[str], None] = print, asynchronous: bool = True) -> dict[str, Any]:
    """Measures every contender for about `seconds` each; see the module docs."""
    register()
    out = Results(log)
    notes = out.notes

    def record(name: str, desc: str, make: Callable[[int], Callable[[], None]], per_call: int,
               start: int = 10) -> None:
        out.record(name, desc, measure(make, lambda s: s * per_call, seconds, start), "env-steps/s", 34)
        env = getattr(make, "env", None)
        if env is not None:
            env.close()

    log("environments (env-steps/s)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's advice on action-space scaling
        sw = "rotpen/SwingUp-v0"
        for threads in (2, 1):
            record(f"rotpen_vector_n{VECTOR_N}_t{threads}",
                   f"{sw} vector_entry_point, N = {VECTOR_N}, {threads} thread(s)",
                   _vector_case(sw, VECTOR_N, "vector_entry_point", threads), VECTOR_N)
        record(f"rotpen_vector_n{VECTOR_N}_t2_noisy",
               f"the same, 2 threads, sensor noise and quantization on the observed angles ({NOISY})",
               _vector_case(sw, VECTOR_N, "vector_entry_point", 2, **NOISY), VECTOR_N)
        record(f"rotpen_sync_n{SYNC_N}", f"{sw} gymnasium SyncVectorEnv over {SYNC_N} single envs",
               _vector_case(sw, SYNC_N, "sync"), SYNC_N)
        record("rotpen_single", f"{sw} gymnasium.make, a Python step loop", _single_case(sw), 1, 100)
        record(f"pendulum_v1_sync_n{SYNC_N}", f"gymnasium Pendulum-v1 SyncVectorEnv over {SYNC_N} envs",
               _vector_case("Pendulum-v1", SYNC_N, "sync"), SYNC_N)
        record("pendulum_v1_single", "gymnasium Pendulum-v1 gymnasium.make, a Python step loop",
               _single_case("Pendulum-v1"), 1, 100)
        if asynchronous:
            try:
                record(f"rotpen_async_n{ASYNC_N}", f"{sw} gymnasium AsyncVectorEnv, {ASYNC_N} worker processes",
                       _vector_case(sw, ASYNC_N, "async"), ASYNC_N)
                record(f"pendulum_v1_async_n{ASYNC_N}",
                       f"gymnasium Pendulum-v1 AsyncVectorEnv, {ASYNC_N} worker processes",
                       _vector_case("Pendulum-v1", ASYNC_N, "async"), ASYNC_N)
            except Exception as e:  # pragma: no cover - depends on multiprocessing support
                notes["async"] = f"AsyncVectorEnv skipped: {type(e).__name__}: {e}"
        notes["pendulum_v1"] = "Pendulum-v1 has no vector entry point in gymnasium; its vectorizations are sync/async"
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            notes["sb3"] = "the stable-baselines3 adapter skipped: stable-baselines3 is not installed"
        else:
            # Timed alternating with the native env in the adapter's own autoreset mode, so the
            # ratio is the adapter's cost alone, not that mode's or the load's.
            native = _vector_case(sw, VECTOR_N, "vector_entry_point", 2, autoreset="same_step")
            adapter = _sb3_case(sw, VECTOR_N, 2)
            work = lambda s: s * VECTOR_N  # noqa: E731
            pair = measure_group({"native": (native, work, 10, 1 << 40), "sb3": (adapter, work, 10, 1 << 40)},
                                 seconds)
            out.record(f"rotpen_vector_n{VECTOR_N}_t2_same_step",
                       f"{sw} vector_entry_point, N = {VECTOR_N}, 2 threads, same-step autoreset (the adapter's "
                       "mode; timed alternating with the row below)", pair["native"], "env-steps/s", 34)
            out.record(f"rotpen_sb3_n{VECTOR_N}_t2",
                       f"{sw} through rotpen.envs.sb3 (SB3's VecEnv API), N = {VECTOR_N}, 2 threads",
                       pair["sb3"], "env-steps/s", 34)
            for make in (native, adapter):
                make.env.close()  # type: ignore[attr-defined]
        log("rendering (frames/s)")
        record("rotpen_render", f"{sw} render() in rgb_array mode (480 x 360; the strokes onto a drawn background)",
               _render_case(_env_render(sw)), 1, 5)
        record("rotpen_render_scene", "rotpen.animate.Scene.frame, the matplotlib picture the env drew before",
               _render_case(_scene_render()), 1, 2)
        try:
            record("pendulum_v1_render", "gymnasium Pendulum-v1 render() in rgb_array mode (pygame, 500 x 500)",
                   _render_case(_env_render("Pendulum-v1")), 1, 5)
        except Exception as e:  # pragma: no cover - depends on pygame
            notes["pendulum_v1_render"] = f"Pendulum-v1's render skipped: {type(e).__name__}: {e}"
    return {"results": out.rows, "ratios": rows(ENV_TARGETS, out.rows), "notes": notes}


def main(argv: list[str] | None = None) -> int:
    """The environments' benchmark as a command; returns the exit code."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m rotpen.bench.envs", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="target time per contender")
    ap.add_argument("--no-async", action="store_true", help="skip the AsyncVectorEnv contenders")
    args = ap.parse_args(argv)
    out = run(args.seconds, log=lambda s: print(s, file=sys.stderr, flush=True), asynchronous=not args.no_async)
    out["machine"] = machine()
    print(table(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
