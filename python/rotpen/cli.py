"""The `rotpen` command line: run scenarios, reproduce the paper, build FMUs, benchmark."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _run(args) -> int:
    from . import scenario

    r = scenario.run(args.scenario)
    paths = r.write(args.out, figures=not args.no_figures)
    for p in paths:
        print(p)
    print(json.dumps(r.metrics, indent=2, default=str) if args.metrics else _summary(r.metrics))
    return 0 if r.metrics["error"] is None else 1


def _summary(m: dict) -> str:
    keys = ["max_abs_u", "max_abs_alpha_deg", "waypoints_reached", "catch_time", "lost_after_catch",
            "estimator_converged_1e-3_at", "requirements", "error"]
    return "\n".join(f"{k}: {m[k]}" for k in keys if k in m)


def _reproduce(args) -> int:
    from .reproduce import reproduce

    claims = reproduce(args.out, figures=not args.no_figures)
    return 0 if all(c.holds for c in claims) or not args.strict else 1


def _list(args) -> int:
    from . import scenario

    for name in scenario.available():
        print(f"{name:24s} {scenario.load(name)['title']}")
    return 0


def _params(args) -> int:
    from .params import markdown_table

    print(markdown_table())
    return 0


def _fmu(args) -> int:
    try:
        from . import fmu
    except ImportError as e:  # pragma: no cover
        print(f"the FMU builder is not available: {e}", file=sys.stderr)
        return 2
    return fmu.main(args.fmu_args)


def _bench(args) -> int:
    try:
        from . import bench
    except ImportError as e:  # pragma: no cover
        print(f"the benchmark is not available: {e}", file=sys.stderr)
        return 2
    return bench.main(args.bench_args)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rotpen", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run one scenario (shipped name or TOML path)")
    r.add_argument("scenario")
    r.add_argument("--out", default="results", type=Path)
    r.add_argument("--no-figures", action="store_true")
    r.add_argument("--metrics", action="store_true", help="print all metrics as JSON")
    r.set_defaults(func=_run)
    rp = sub.add_parser("reproduce", help="run every scenario, write files and figures, print the claims table")
    rp.add_argument("--out", default="results", type=Path)
    rp.add_argument("--no-figures", action="store_true")
    rp.add_argument("--strict", action="store_true", help="exit 1 if any claim does not hold")
    rp.set_defaults(func=_reproduce)
    sub.add_parser("list", help="list the shipped scenarios").set_defaults(func=_list)
    sub.add_parser("params", help="print the parameter table").set_defaults(func=_params)
    f = sub.add_parser("fmu", help="build the FMUs: rotpen fmu build --out DIR", add_help=False)
    f.add_argument("fmu_args", nargs=argparse.REMAINDER)
    f.set_defaults(func=_fmu)
    b = sub.add_parser("bench", help="benchmark rotpen against the alternatives", add_help=False)
    b.add_argument("bench_args", nargs=argparse.REMAINDER)
    b.set_defaults(func=_bench)
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as e:
        print(f"rotpen: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
