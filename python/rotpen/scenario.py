"""Scenarios: the paper's experiments as editable TOML files over the core's one loop schema.

A scenario is the loop configuration (every field, unit, check and default comes from the Rust
core: `LOOP_SCHEMA`) plus what only a scenario has: its name and texts, its figures, the plant
parameters (``params``: a preset and overrides), the parameters the gains are designed on
(``design_params``, default: the plant's) and ``compare_linear``. Angles are in radians; any
field in rad may be given in degrees as ``NAME_deg`` instead (``waypoints_deg``,
``catch_angle_deg``).

`load` completes a (partial) scenario with the defaults and checks it (a `ValueError` naming
the field; types are checked, not coerced), `run` runs it and returns a `rotpen.record.Run`.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import _core
from .params import PRESET_NAMES, Params, resolve
from .record import COLUMNS, SCENARIO_FIELDS, Run, loop_part  # noqa: F401 (scenario.loop_part: its users)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).parent / "scenarios"

#: The loop's schema, from the core: one dict per field (path, kind, unit, doc, default, ...).
LOOP_SCHEMA: list[dict[str, Any]] = _core.schema("loop")
_BY_PATH = {e["path"]: e for e in LOOP_SCHEMA}

#: Every field a scenario may set, with its default (the loop's from the core).
DEFAULTS: dict[str, Any] = {**copy.deepcopy(SCENARIO_FIELDS), **_core.loop_config({})}

_TEXT = ("name", "title", "description")
PRESETS = PRESET_NAMES


def fields_table() -> str:
    """Every loop field of a scenario as Markdown (docs/scenario-fields.md is this table):
    path, unit, default, check, meaning; from the core's schema."""
    def show(v: Any) -> str:
        if isinstance(v, list):
            return "[" + ", ".join(show(x) for x in v) + "]"
        if isinstance(v, complex):
            return f"{v.real:g}{v.imag:+g}j" if v.imag else f"{v.real:g}"
        if isinstance(v, float):
            return f"{v:g}"
        return "absent" if v is None else str(v).lower() if isinstance(v, bool) else str(v)

    lines = ["| field | unit | default | allowed | meaning |", "|---|---|---|---|---|"]
    for e in LOOP_SCHEMA:
        if e["kind"] in ("table", "tables"):
            continue
        allowed = e["check"]
        if e["kind"] == "choice":
            allowed = " / ".join(f"`{c}`" for c in e["choices"])
        elif e.get("len"):
            allowed = (allowed + ", " if allowed else "") + f"{e['len'][0]} to {e['len'][1]} entries"
        doc = e["doc"].replace("|", "/")
        if e["kind"] == "choice":
            doc += " " + "; ".join(f"`{c}`: {d}" for c, d in zip(e["choices"], e["choice_docs"]))
        unit = e["unit"].replace("|", ", ")
        default = f"`{e['default']}`" if e["kind"] == "choice" else show(e["default"])
        lines.append(f"| `{e['path']}` | {unit} | {default} | {allowed} | {doc} |")
    return "\n".join(lines) + "\n"


def available() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _degrees(d: dict, path: str = "") -> dict:
    """`NAME_deg` keys of fields in rad converted to `NAME` (rad), at every level."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        where = f"{path}{key}"
        if isinstance(key, str) and key.endswith("_deg"):
            base = key[: -len("_deg")]
            entry = _BY_PATH.get(f"{path}{base}")
            if entry is not None and entry["unit"] == "rad":
                if base in d:
                    raise ValueError(f"{where}: give {path}{base} or {where}, not both")
                out[base] = _to_radians(value, where)
                continue
        if isinstance(value, dict) and _BY_PATH.get(where, {}).get("kind") == "table":
            value = _degrees(value, where + ".")
        out[key] = value
    return out


def _to_radians(value: Any, where: str) -> Any:
    def one(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(f"{where}: must be a number of degrees, got {v!r}")
        return float(v) * (math.pi / 180.0)

    if isinstance(value, (list, tuple, np.ndarray)):
        return [one(v) for v in value]
    return one(value)


#: The fields a scenario may have at its top level: the scenario's own and the loop's.
TOP_LEVEL: tuple[str, ...] = tuple(dict.fromkeys([*SCENARIO_FIELDS, *(re.split(r"[.[]", e["path"])[0]
                                                                   for e in LOOP_SCHEMA)]))


def _did_you_mean(word: str, choices) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _not_found(scenario: str | Path) -> str:
    """Why a scenario name or path does not resolve: a missing file, a study given where a
    scenario is wanted, or a mistyped name (with the closest shipped one)."""
    text = str(scenario)
    if Path(text).suffix or "/" in text or "\\" in text:
        return f"{text}: no such file"
    studies = sorted(p.stem for p in (SCENARIO_DIR / "studies").glob("*.toml"))
    if text in studies:
        return f"{text!r} is a sweep study, not a scenario: run it with `rotpen sweep {text}` (rotpen.run_study)"
    return (f"no scenario or study {text!r}{_did_you_mean(text, available() + studies)}; "
            f"scenarios: {', '.join(available())}; studies: {', '.join(studies)}")


def _text(sc: dict, key: str) -> None:
    if not isinstance(sc[key], str):
        raise ValueError(f"{key}: must be a string, got {sc[key]!r}")


def _read(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML ({e})") from None
    except IsADirectoryError:
        raise ValueError(f"{path} is a directory, not a scenario file") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror})") from None


def load(scenario: str | Path | dict) -> dict:
    """A complete, checked scenario dict from a shipped name, a TOML path, or a (partial) dict."""
    return _load(scenario)[0]


def _load(scenario: str | Path | dict) -> tuple[dict, Any, tuple[Params, Params | None]]:
    """`load`'s scenario dict, its loop configuration as the core parsed and checked it
    (`_core.LoopConfig`), and its parameters as read (`_read_models`): what `run` passes on,
    so each is read once."""
    if isinstance(scenario, dict):
        data = copy.deepcopy(scenario)
    elif isinstance(scenario, (str, Path)) and str(scenario).strip():
        path = Path(scenario)
        if not path.suffix and not path.exists():
            path = SCENARIO_DIR / f"{scenario}.toml"
        if not path.exists():
            raise ValueError(_not_found(scenario))
        data = _read(path)
        data.setdefault("name", path.stem)
    else:
        raise ValueError(f"scenario must be a shipped name, a TOML path or a dict, got {scenario!r}")
    data = _degrees(data)
    sc = copy.deepcopy(SCENARIO_FIELDS)
    loop = {}
    for key, value in data.items():
        (sc if key in SCENARIO_FIELDS else loop)[key] = value
    unknown = sorted(str(k) for k in loop if k not in TOP_LEVEL)
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown field{_did_you_mean(unknown[0], TOP_LEVEL)}; known here: "
                         f"{', '.join(sorted(TOP_LEVEL))}")
    for key in _TEXT:
        _text(sc, key)
    if not isinstance(sc["figures"], list) or not all(isinstance(f, str) for f in sc["figures"]):
        raise ValueError(f"figures: must be a list of figure names, got {sc['figures']!r}")
    if not isinstance(sc["compare_linear"], bool):
        raise ValueError(f"compare_linear: must be true or false, got {sc['compare_linear']!r}")
    read = _read_models(sc)
    # The core completes the loop with its defaults and checks every field, once.
    parsed = _core.parse_loop(loop)
    sc.update(parsed.to_dict())
    return sc, parsed, read


def params_of(table: Any, where: str = "params") -> Params:
    """Parameters from a scenario's ``params`` (or ``design_params``): `rotpen.params.resolve`
    (a {"preset": "paper" | "table1" | "qube_servo2", NAME: value ...} table, a preset name or
    the path of a params TOML file, ``params = "fit/params.toml"``)."""
    return resolve(table, where)


def _read_models(sc: dict) -> tuple[Params, Params | None]:
    """A scenario's own plant parameters and design parameters (None: it designs on its plant)."""
    design = sc["design_params"]
    return params_of(sc["params"], "params"), None if design is None else params_of(design, "design_params")


def models(sc: dict, params: Params | None = None, design_params: Params | None = None) -> tuple[Params, Params]:
    """(plant parameters, design parameters) of a complete scenario."""
    return _models(_read_models(sc), params, design_params)


def _models(read: tuple[Params, Params | None], params: Params | None,
            design_params: Params | None) -> tuple[Params, Params]:
    """`models` from a scenario's parameters as read (`_read_models`) and the caller's overrides:
    the plant's, then the design's (given, else the scenario's own, else the plant's)."""
    plant = params if params is not None else read[0]
    design = design_params if design_params is not None else read[1]
    return plant, design if design is not None else plant


def balance_law(sc: dict, plant: Params) -> dict[str, Any]:
    """The state-feedback law of a complete scenario with its voltage limit resolved by the
    core's rule, the loop's: `controller.v_max`, else the plant's motor limit V_max (the
    swing-up's own default limit is the same)."""
    return _core.balance_law(sc["controller"], plant.V_max)


def _lti_controller(sys_: Any, dt: float) -> Callable[[float, tuple, tuple], float]:
    """A python-control LTI system fed e = r - x (alpha error wrapped, as the state feedback
    does), discretized at the control period if continuous, as controller(t, x, r)."""
    import control

    if not isinstance(sys_, control.StateSpace):
        sys_ = control.ss(sys_)
    if sys_.ninputs != 4 or sys_.noutputs != 1:
        raise ValueError(f"controller: an LTI controller takes the 4 errors r - x and gives 1 voltage, "
                         f"got {sys_.ninputs} inputs and {sys_.noutputs} outputs")
    if sys_.dt in (None, 0):
        sys_ = control.c2d(sys_, dt, "zoh")
    elif sys_.dt is not True and not math.isclose(float(sys_.dt), dt, rel_tol=1e-9):
        raise ValueError(f"controller: a discrete LTI controller must run at the control period dt = {dt}, "
                         f"got dt = {sys_.dt}")
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys_.A, sys_.B, sys_.C, sys_.D))
    xc = np.zeros(a.shape[0])

    def controller(t: float, x: tuple, r: tuple) -> float:
        nonlocal xc
        e = np.array([r[0] - x[0], math.remainder(-x[1], 2 * math.pi), -x[2], -x[3]])
        u = float((c @ xc + d @ e)[0])
        xc = a @ xc + b @ e
        return u

    return controller


def _controller(controller: Any, dt: float) -> Callable | None:
    if controller is None or callable(controller) and not hasattr(controller, "ninputs"):
        return controller
    if hasattr(controller, "ninputs"):
        return _lti_controller(controller, dt)
    raise ValueError(f"controller must be callable as f(t, x, r) -> volts or a python-control LTI system, "
                     f"got {type(controller).__name__}")


def _linear_response(design: Params, x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    from scipy.linalg import expm

    from .model import jacobians

    a, b = jacobians(design, np.zeros(4))
    m = expm(np.block([[a, b], [np.zeros((1, 5))]]) * dt)
    ad, bd = m[:4, :4], m[:4, 4]
    x = np.array(x0, dtype=float)
    out = np.empty((u.size, 4))
    for k, uk in enumerate(u):
        out[k] = x
        x = ad @ x + bd * uk
    return out


def run(
    scenario: str | Path | dict,
    params: Params | None = None,
    *,
    controller: Any = None,
    estimator: Any = None,
    plant: Any = None,
    design_params: Params | None = None,
) -> Run:
    """Runs a scenario (shipped name, TOML path or dict) in Rust and scores it.

    ``controller``: ``f(t, x, r) -> volts`` (x: the state the controller sees, r =
    [theta_ref, alpha_up, 0, 0], both 4-tuples of floats; alpha_up is the upright position
    nearest x's alpha, a whole number of turns, so that K (r - x) is the built-in state
    feedback's law with its alpha error wrapped) or a python-control LTI system fed e = r - x
    (alpha wrapped), in place of the state feedback; the sensor, estimator, reference, swing-up
    switch and the saturation at v_max stay. It must return a real number (a float or an
    int; not a bool, numpy bool, Fraction, Decimal or string), else a ValueError with the tick.
    ``estimator``: an object with ``reset()``, ``update(y, dt)``, ``set_input(u)`` and
    ``estimate`` (4 numbers), in place of the scenario's estimator. ``plant``: an object with
    ``reset()``, ``step(u, dt)`` and ``state`` (4 numbers, or 2: the measured angles only), in
    place of the Rust plant; its ``reset`` decides its initial state. A state they report must
    be real numbers within the model's valid range (|angles| <= 1e6 rad, |rates| <= 1e4
    rad/s), else a ValueError naming it and the tick. An exception raised by any of them is
    raised again as itself, with the tick it happened at in its notes.
    """
    sc, loop, read = _load(scenario)
    plant_params, design = _models(read, params, design_params)
    ctl = _controller(controller, sc["dt"])
    rows, info, metrics = _core.run_loop(plant_params, loop, design, ctl, estimator, plant)
    data = {name: rows[:, i].copy() for i, name in enumerate(COLUMNS)}
    if sc["compare_linear"]:
        lin = _linear_response(design, np.asarray(sc["plant"]["x0"]), data["u"], sc["dt"])
        for i, n in enumerate(("theta", "alpha", "theta_dot", "alpha_dot")):
            data[f"{n}_lin"] = lin[:, i]
    gains = {k: info.pop(k) for k in ("K", "controller_poles", "v_max", "L")}
    gains["controller"] = "external" if controller is not None else "state feedback"
    return Run(sc, plant_params, design, gains, data, info, metrics)
