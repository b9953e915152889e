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


def _cosim(args) -> int:
    from . import cosim

    return cosim.main(args.cosim_args)


def _bench(args) -> int:
    try:
        from . import bench
    except ImportError as e:  # pragma: no cover
        print(f"the benchmark is not available: {e}", file=sys.stderr)
        return 2
    return bench.main(args.bench_args)


def _sweep(args) -> int:
    from . import sweep as sw

    vary = {}
    for item in args.vary:
        field, eq, spec = item.partition("=")
        if not eq:
            raise ValueError(f"--vary takes FIELD=SPEC, SPEC in JSON (e.g. 'params.m_p={{\"rel_pct\": 10}}'), "
                             f"got {item!r}")
        try:
            vary[field.strip()] = json.loads(spec)
        except json.JSONDecodeError as e:
            raise ValueError(f"--vary {field.strip()}: SPEC must be JSON ({e}), got {spec!r}") from None
    if sw.is_study(args.scenario):
        st = sw.load_study(args.scenario)
        base, kw = st["scenario"], {"vary": {**st["vary"], **vary}, "n": st["n"], "seed": st["seed"],
                                    "redesign": st["redesign"]}
    else:
        st, base, kw = None, args.scenario, {"vary": vary, "n": None, "seed": 0, "redesign": False}
    for k in ("n", "seed"):
        if getattr(args, k) is not None:
            kw[k] = getattr(args, k)
    kw["redesign"] = kw["redesign"] or args.redesign
    df = sw.sweep(base, **kw, backend=args.dask or "local", chunk_size=args.chunk_size, out=args.out,
                  resume=args.resume, progress=not args.no_progress, threads=args.threads)
    valid = df["invalid"].isna()
    print(f"{len(df)} cases, {int(valid.sum())} valid, success {100 * df['success'].astype(bool).mean():.1f} %")
    if "held_catch_time" in df and df["held_catch_time"].notna().any():
        ct = df["held_catch_time"].astype(float)
        print(f"held catches: {int(ct.notna().sum())}, catch time median {ct.median():.2f} s, max {ct.max():.2f} s")
    if args.out:
        print(args.out)
    if args.plot:
        print(sw.plot_study(st or {"title": str(args.scenario), "plots": _default_plots(df, vary)}, df, args.plot))
    return 0


def _default_plots(df, vary: dict) -> dict:
    grids = [f for f, v in vary.items() if isinstance(v, list) and len(v) > 1 and f in df]
    plots: dict = {"hist": {"metric": "held_catch_time"}} if df["held_catch_time"].notna().any() else {
        "hist": {"metric": "max_abs_alpha_deg", "unit": "deg"}}
    if len(grids) >= 2:
        plots["map"] = {"x": grids[0], "y": grids[1], "metric": plots["hist"]["metric"]}
    elif grids:
        plots["success_by"] = grids[0]
    return plots


#: Subcommands with their own argument parsers: everything after the name is theirs.
PASSTHROUGH = {"fmu": _fmu, "bench": _bench}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in PASSTHROUGH:
        return PASSTHROUGH[argv[0]](argparse.Namespace(fmu_args=argv[1:], bench_args=argv[1:]))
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
    c = sub.add_parser("cosim", help="run an SSP system of the FMUs: rotpen cosim FILE.ssp [--stop T]",
                       add_help=False)
    c.add_argument("cosim_args", nargs=argparse.REMAINDER)
    c.set_defaults(func=_cosim)
    b = sub.add_parser("bench", help="benchmark rotpen against the alternatives", add_help=False)
    b.add_argument("bench_args", nargs=argparse.REMAINDER)
    b.set_defaults(func=_bench)
    sw = sub.add_parser("sweep", help="a Monte Carlo / design sweep of a scenario or a study (scenarios/studies)")
    sw.add_argument("scenario", help="shipped scenario or study name, or a TOML path")
    sw.add_argument("--vary", action="append", default=[], metavar="FIELD=SPEC",
                    help="e.g. 'params.m_p={\"rel_pct\": 10}' or 'swing_up.mu=[500, 1000]' (SPEC in JSON; repeat)")
    sw.add_argument("--n", type=int, help="cases per grid point (required with distributions)")
    sw.add_argument("--seed", type=int)
    sw.add_argument("--redesign", action="store_true", help="design the gains per case (default: nominal gains)")
    sw.add_argument("--dask", metavar="tcp://HOST:PORT", help="run on this Dask scheduler")
    sw.add_argument("--chunk-size", type=int)
    sw.add_argument("--threads", type=int, help="Rust threads per batch call (default: all cores; 1 on Dask)")
    sw.add_argument("--out", type=Path, help="write the rows here (.parquet or .csv), per chunk")
    sw.add_argument("--resume", action="store_true", help="skip the cases already in --out")
    sw.add_argument("--plot", type=Path, metavar="PNG", help="draw the sweep's figure")
    sw.add_argument("--no-progress", action="store_true")
    sw.set_defaults(func=_sweep)
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as e:
        print(f"rotpen: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
