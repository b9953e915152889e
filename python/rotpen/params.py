"""Physical parameters, generated from the Rust parameter table (the one source of truth)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from . import _core

#: One dict per parameter (name, unit, description, paper, table1, constraint), in table order.
PARAM_TABLE: list[dict[str, Any]] = _core.param_table()
PARAM_NAMES: tuple[str, ...] = tuple(row["name"] for row in PARAM_TABLE)
_INDEX = {name: i for i, name in enumerate(PARAM_NAMES)}


class Params:
    """Immutable, validated rotary-pendulum parameters, read by their paper names.

    >>> p = Params.paper().replace(m_p=0.14)
    >>> p.m_p
    0.14
    """

    __slots__ = ("_values",)

    def __init__(self, **overrides: float) -> None:
        unknown = sorted(set(overrides) - set(_INDEX))
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown}; known: {list(PARAM_NAMES)}")
        values = [float(overrides.get(n, row["paper"])) for n, row in zip(PARAM_NAMES, PARAM_TABLE)]
        _core.validate_params(values)  # ValueError naming the bad field
        object.__setattr__(self, "_values", tuple(values))

    @classmethod
    def paper(cls) -> Params:
        """The set that reproduces the paper's printed matrices (k_t = k_m = 7.68e-3); default."""
        return cls()

    @classmethod
    def table1(cls) -> Params:
        """Table I exactly as printed (k_t = k_m = 0.042)."""
        return cls(**{row["name"]: row["table1"] for row in PARAM_TABLE})

    @classmethod
    def from_values(cls, values: Any) -> Params:
        vals = [float(v) for v in values]
        if len(vals) != len(PARAM_NAMES):
            raise ValueError(f"params needs {len(PARAM_NAMES)} values, got {len(vals)}")
        return cls(**dict(zip(PARAM_NAMES, vals)))

    def replace(self, **changes: float) -> Params:
        """A validated copy with some values changed."""
        return Params(**{**self.as_dict(), **changes})

    @property
    def values(self) -> tuple[float, ...]:
        """Values in table order (what the Rust core takes)."""
        return self._values

    @property
    def eta(self) -> float:
        """Combined efficiency eta_m * eta_g."""
        return self.eta_m * self.eta_g

    def as_dict(self) -> dict[str, float]:
        return dict(zip(PARAM_NAMES, self._values))

    def __getattr__(self, name: str) -> float:
        try:
            return self._values[_INDEX[name]]
        except KeyError:
            raise AttributeError(f"Params has no field {name!r}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Params is immutable; use .replace(**changes)")

    def __getitem__(self, name: str) -> float:
        return self._values[_INDEX[name]]

    def __iter__(self) -> Iterator[str]:
        return iter(PARAM_NAMES)

    def __len__(self) -> int:
        return len(PARAM_NAMES)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Params) and self._values == other._values

    def __hash__(self) -> int:
        return hash(self._values)

    def __reduce__(self):
        return (Params.from_values, (self._values,))

    def __repr__(self) -> str:
        changed = {n: v for n, v, row in zip(PARAM_NAMES, self._values, PARAM_TABLE) if v != row["paper"]}
        inner = ", ".join(f"{k}={v!r}" for k, v in changed.items())
        return f"Params({inner})"


def markdown_table() -> str:
    """The parameter table as Markdown (the README's table is generated from this)."""
    lines = ["| name | unit | paper | table1 | description |", "|---|---|---|---|---|"]
    for row in PARAM_TABLE:
        lines.append(
            f"| `{row['name']}` | {row['unit']} | {row['paper']:g} | {row['table1']:g} | {row['description']} |"
        )
    return "\n".join(lines)
