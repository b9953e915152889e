"""Studies: a sweep saved as a TOML file (its base scenario, what varies, how many cases, its
figure), shipped in scenarios/studies/. The API (`run_study`) and the CLI run them the same way."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .. import scenario
from ..scenario import SCENARIO_DIR, _read

STUDY_DIR = SCENARIO_DIR / "studies"
#: The fields a study file may have.
STUDY_FIELDS = ("name", "title", "description", "scenario", "base", "vary", "n", "seed", "redesign", "plots",
                "duration")


def studies() -> list[str]:
    """Names of the shipped sweep studies (scenarios/studies/*.toml)."""
    return sorted(p.stem for p in STUDY_DIR.glob("*.toml"))


def _path(study: str | Path) -> Path | None:
    p = Path(study)
    if not p.suffix and not p.exists():
        p = STUDY_DIR / f"{study}.toml"
    return p if p.is_file() else None


def load_study(study: str | Path | dict) -> dict:
    """A study: {"name", "title", "description", "scenario" (the complete base), "vary", "n",
    "seed", "redesign", "plots"}. A study TOML names its base with `scenario = "NAME"` (or a
    path relative to it) and may override fields of it in a [base] table; its [vary] table maps
    fields to specs."""
    if isinstance(study, dict):
        data, path = dict(study), None
    else:
        path = _path(study)
        if path is None:
            raise ValueError(f"no study {str(study)!r}; shipped: {studies()}")
        data = _read(path)
    unknown = sorted(set(data) - set(STUDY_FIELDS))
    if unknown:
        raise ValueError(f"unknown study field(s) {unknown}; known: {list(STUDY_FIELDS)}")
    if not isinstance(data.get("vary"), dict):
        raise ValueError(f"a study needs a [vary] table of field = spec, got {data.get('vary')!r}")
    if not isinstance(data.get("plots", {}), dict):
        raise ValueError(f"plots: must be a table, got {data['plots']!r}")
    base = data.get("scenario", "custom")
    if isinstance(base, str) and path is not None and base.endswith(".toml"):
        base = str((path.parent / base).resolve())
    over = data.get("base", {})
    if not isinstance(over, dict):
        raise ValueError(f"base: must be a table of scenario fields, got {over!r}")
    sc = scenario.load(base)
    over = scenario._degrees(over)
    name = data.get("name") or (path.stem if path is not None else sc["name"])
    merged = _merge(sc, {**over, **({"duration": data["duration"]} if "duration" in data else {}), "name": name})
    return {"name": name, "title": data.get("title", ""), "description": data.get("description", ""),
            "scenario": scenario.load(merged), "vary": data["vary"], "n": data.get("n"),
            "seed": data.get("seed", 0), "redesign": data.get("redesign", False), "plots": data.get("plots", {})}


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def is_study(path: str | Path) -> bool:
    """Whether a name or path is a study (a TOML with a [vary] table) rather than a scenario."""
    p = Path(path)
    if not p.suffix and not p.exists():
        return (STUDY_DIR / f"{p}.toml").exists() and not (SCENARIO_DIR / f"{p}.toml").exists()
    if p.suffix != ".toml" or not p.is_file():
        return False
    return "vary" in _read(p)


def study_args(study: dict, **overrides: Any) -> tuple[dict, dict]:
    """(base scenario, keyword arguments of `rotpen.sweep`) of a loaded study; `overrides` win,
    except `vary`, which is merged field by field into the study's."""
    kw: dict[str, Any] = {"vary": dict(study["vary"]), "n": study["n"], "seed": study["seed"],
                          "redesign": study["redesign"]}
    for k, v in overrides.items():
        if k == "vary":
            kw["vary"].update(v or {})
        elif v is not None:
            kw[k] = v
    return study["scenario"], kw
