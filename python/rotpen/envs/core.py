"""What the single and the vector environment share: the task configuration and its schema
from the core, the spaces, the checks of their arguments, and the undo of a refused call."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from .. import _core
from ..params import PARAM_NAMES, Params
from .randomize import Randomizer

#: The registered ids and their tasks.
IDS = {"rotpen/SwingUp-v0": "swing_up", "rotpen/Balance-v0": "balance"}

#: Steps per episode of both tasks (5 s at the default dt = 10 ms): the registered spec's
#: ``max_episode_steps``, from the core's schema.
MAX_EPISODE_STEPS: int = _core.env_config("swing_up")["max_episode_steps"]

#: The Rust-side options: one dict per field (path, kind, unit, doc, default of SwingUp-v0).
OPTIONS: list[dict[str, Any]] = _core.env_schema()


def env_config(task: str = "swing_up", **options: Any) -> dict[str, Any]:
    """The complete, checked configuration of a task with these options (a ConfigError, a
    ValueError, naming a bad field)."""
    return _core.env_config(task, options)


def real(value: Any, name: str) -> np.ndarray:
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


def seed_arg(seed: Any, name: str = "seed") -> int | None:
    """A gymnasium seed: None or a non-negative integer (a bool is not one)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be None or a non-negative integer, got {seed!r:.60}")
    return int(seed)


def stream(rng: np.random.Generator) -> int:
    """The seed of an env's Rust episode stream, drawn from its generator."""
    return int(rng.integers(0, 2**64, dtype=np.uint64))


def make_spaces(cfg: dict[str, Any], params: Params, rand: Randomizer) -> tuple[spaces.Box, spaces.Box]:
    """(action space, observation space) of one env of configuration `cfg`."""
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


def check_render_mode(render_mode: str | None) -> None:
    """Refuses a render mode the single env has not (a ValueError naming it)."""
    if render_mode not in (None, "rgb_array", "human"):
        raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', got {render_mode!r}")


STATS = ("is_success", "catch_time", "max_abs_alpha_after_catch")


class atomic:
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


def state_option(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``options['state']`` of a reset as finite states of `shape`."""
    states = real(value, "options['state']")
    if states.size != int(np.prod(shape)):
        raise ValueError(f"options['state'] must have {shape} values, got shape {states.shape}")
    states = states.reshape(shape)
    if not np.isfinite(states).all():
        raise ValueError("options['state'] must be finite")
    return states


def params_row(value: Any, where: str) -> np.ndarray:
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
        return np.array([float(real(value[n], f"{where}.{n}")) for n in PARAM_NAMES])
    row = real(value, where).reshape(-1)
    if row.size != len(PARAM_NAMES):
        raise ValueError(f"{where} must have {len(PARAM_NAMES)} values in table order, got {row.size}")
    return row
