"""Domain randomization of the environments: per-episode parameters drawn with
`rotpen.distributions` around the nominal ones, redrawn until the core accepts them as a model."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _core, distributions
from ..params import PARAM_NAMES, Params


def valid_model(values: np.ndarray, h: float) -> bool:
    """Whether the core accepts these values (one per parameter) as an env's model: each parameter in its range,
    the derived constants finite, the mass matrix regular, and the RK4 substep h within the
    model's stability limit (the checks the env makes when it takes them)."""
    try:
        return h <= _core.Plant(values.tolist()).h_max
    except ValueError:
        return False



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
            if valid_model(values, h):
                return values
        raise ValueError(f"randomize: no valid draw in {tries} tries (each must lie in its parameter's "
                         f"range, give a regular mass matrix and a model RK4 can step at {h:g} s); "
                         f"narrow the distributions of {[n for _, n, _ in self.specs]}")
