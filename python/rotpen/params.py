"""Physical parameters, generated from the Rust parameter table (the one source of truth)."""

from __future__ import annotations

import numbers
from collections.abc import Iterator
from typing import Any

import numpy as np

from . import _core

#: One dict per parameter (name, unit, description, paper, table1, constraint, and the
#: physical range: min, max, min_open, range), in table order.
PARAM_TABLE: list[dict[str, Any]] = _core.param_table()
PARAM_NAMES: tuple[str, ...] = tuple(row["name"] for row in PARAM_TABLE)
_INDEX = {name: i for i, name in enumerate(PARAM_NAMES)}
#: Quanser QUBE-Servo 2 with its rotary pendulum module: direct drive (no gearbox). The
#: sources of each number are in docs/guide/identification.md; J_r and J_p are computed from
#: the published masses and lengths (uniform rods), the damping is not published (0 here:
#: identify B_r and B_p on your rig), nor are efficiencies (1: no gearbox, the motor's losses
#: are in R_m and k_t); Coulomb friction is off (identify Fc_r, Fc_p if the rig shows it).
QUBE_SERVO2 = {
    "m_r": 0.095, "L_r": 0.085, "m_p": 0.024, "L_p": 0.129,
    "J_r": 0.095 * 0.085**2 / 3.0,  # rod about its end
    "J_p": 0.024 * 0.129**2 / 12.0,  # rod about its centre
    "k_t": 0.042, "k_m": 0.042, "R_m": 8.4, "K_g": 1.0, "eta_m": 1.0, "eta_g": 1.0,
    "B_r": 0.0, "B_p": 0.0, "g": 9.81, "V_max": 10.0, "Fc_r": 0.0, "Fc_p": 0.0,
}
_PRESETS = {
    "paper": tuple(row["paper"] for row in PARAM_TABLE),
    "table1": tuple(row["table1"] for row in PARAM_TABLE),
    "qube_servo2": tuple(QUBE_SERVO2[n] for n in PARAM_NAMES),
}
#: The preset names `Params.preset` takes.
PRESET_NAMES: tuple[str, ...] = tuple(_PRESETS)


def _number(name: str, value: Any) -> float:
    """A real number as float; strings, bools, complex numbers and arrays are refused, not
    coerced (a ValueError naming the parameter)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        raise ValueError(f"parameter {name} must be a real number, got {type(value).__name__} {value!r}")
    try:
        return float(value)
    except OverflowError:
        raise ValueError(f"parameter {name} = {value!r} is out of the range of a float") from None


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
        values = [_number(n, overrides[n]) if n in overrides else row["paper"]
                  for n, row in zip(PARAM_NAMES, PARAM_TABLE)]
        _core.validate_params(values)  # ValueError naming the bad field and its range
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
    def qube_servo2(cls) -> Params:
        """Quanser QUBE-Servo 2 rotary pendulum (direct drive; published masses, lengths and
        motor constants, inertias from them, damping 0 until identified)."""
        return cls.from_values(_PRESETS["qube_servo2"])

    @classmethod
    def preset(cls, name: str) -> Params:
        """A preset by name: one of `PRESET_NAMES` ("paper", "table1", "qube_servo2")."""
        if not isinstance(name, str) or name not in _PRESETS:
            raise ValueError(f"preset must be one of {list(PRESET_NAMES)}, got {name!r}")
        return cls.from_values(_PRESETS[name])

    def to_toml(self, comment: str = "rotpen parameters; every value in SI units") -> str:
        """The parameters as the TOML `from_file` reads: ``preset = "paper"``, then every
        value (``comment`` heads the file)."""
        lines = [f"# {comment}", 'preset = "paper"']
        lines += [f"{n} = {v!r}" for n, v in self.as_dict().items()]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_file(cls, path: Any) -> Params:
        """From a TOML file of a preset and values (``preset = "paper"``, then NAME = value),
        e.g. the params.toml that `rotpen identify` writes (`to_toml`)."""
        from pathlib import Path

        try:
            import tomllib
        except ModuleNotFoundError:  # Python < 3.11
            import tomli as tomllib

        p = Path(path)
        try:
            table = tomllib.loads(p.read_text())
        except OSError as e:
            raise ValueError(f"params file {p}: cannot read it ({e.strerror or e})") from None
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"params file {p}: not valid TOML ({e})") from None
        return resolve(table.get("params", table), f"params file {p}")

    @classmethod
    def from_values(cls, values: Any) -> Params:
        """From the values in table order, one per parameter (validated like the keyword form)."""
        if isinstance(values, (str, bytes)):
            raise ValueError(f"params values must be a sequence of {len(PARAM_NAMES)} numbers, got {values!r}")
        try:
            vals = list(values)
        except TypeError:
            raise ValueError(f"params values must be a sequence of {len(PARAM_NAMES)} numbers, "
                             f"got {type(values).__name__}") from None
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
        """The parameters as {name: value}, in the table's order."""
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
        """The values that differ from the nearer preset, as an expression that rebuilds them:
        ``Params(m_p=0.14)``, ``Params.table1()``, ``Params.table1().replace(m_p=0.14)``."""
        diffs = {
            preset: {n: v for n, v, p in zip(PARAM_NAMES, self._values, base) if v != p}
            for preset, base in _PRESETS.items()
        }
        preset = min(diffs, key=lambda k: (len(diffs[k]), k != "paper"))
        inner = ", ".join(f"{k}={v!r}" for k, v in diffs[preset].items())
        if preset == "paper":
            return f"Params({inner})"
        return f"Params.{preset}()" + (f".replace({inner})" if inner else "")


def resolve(value: Any, where: str = "params") -> Params:
    """The one reading of parameters wherever they are given (a scenario's ``params`` and
    ``design_params``, a params file, an env's ``params=``): a `Params`; a preset name
    (`PRESET_NAMES`); the path of a params TOML file (``"fit/params.toml"``, the file `rotpen
    identify` writes); or a table {"preset": "paper", NAME: value, ...} (preset default
    "paper"). Anything else, an unknown name or a bad value is a ValueError naming `where`."""
    from pathlib import Path

    if isinstance(value, Params):
        return value
    if isinstance(value, str) and value in _PRESETS:
        return Params.preset(value)
    if isinstance(value, (str, Path)):
        if not Path(value).exists() and not str(value).endswith(".toml"):
            raise ValueError(f"{where}: must be a preset name {list(PRESET_NAMES)}, a params .toml file, a "
                             f"rotpen.Params or a table {{'preset': ..., NAME: value}}, got {value!r}")
        return Params.from_file(value)
    if not isinstance(value, dict):
        raise ValueError(f"{where}: must be a table of parameters, got {value!r}")
    table = dict(value)
    preset = table.pop("preset", "paper")
    if not isinstance(preset, str) or preset not in _PRESETS:
        raise ValueError(f"{where}.preset: must be one of {list(PRESET_NAMES)}, got {preset!r}")
    unknown = sorted(set(table) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"{where}: unknown parameter(s) {unknown}; known: {list(PARAM_NAMES)}")
    base = Params.preset(preset)
    try:
        return base.replace(**table) if table else base
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def _range_text(row: dict[str, Any]) -> str:
    """The physical range in interval notation with short numbers: [1e-06, 1000], (0, 1]."""
    return f"{'(' if row['min_open'] else '['}{row['min']:g}, {row['max']:g}]"


def markdown_table() -> str:
    """The parameter table as Markdown (docs/reference/parameters.md is generated from this)."""
    lines = ["| name | unit | paper | table1 | range | description |", "|---|---|---|---|---|---|"]
    for row in PARAM_TABLE:
        lines.append(
            f"| `{row['name']}` | {row['unit']} | {row['paper']:g} | {row['table1']:g} | {_range_text(row)} "
            f"| {row['description']} |"
        )
    return "\n".join(lines)
