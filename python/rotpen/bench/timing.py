"""How `rotpen bench` times its contenders: each call sized to a tenth to a twentieth of the
time budget, contenders compared with each other called in alternation and each keeping its
best call, and the cores they kept busy (cpu/wall); the rows they fill and the printed table."""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def sized(make: Callable[[int], Callable[[], Any]], seconds: float, start: int,
          cap: int) -> tuple[int, Callable[[], Any]]:
    """Scales the size until one call takes at least seconds / 20 (aiming at seconds / 10),
    or the size reaches cap."""
    size = start
    fn = make(size)
    fn()  # warm-up (JIT, caches)
    while True:
        if size >= cap:
            return size, fn  # nothing to scale: no sizing call (a capped call can be long)
        t0 = time.perf_counter()
        fn()
        el = time.perf_counter() - t0
        if el >= seconds / 20:
            return size, fn
        size = min(cap, max(size * 2, int(size * (seconds / 10) / max(el, 1e-6))))
        fn = make(size)


Spec = tuple[Callable[[int], Callable[[], Any]], Callable[[int], int], int, int]


def measure_group(specs: dict[str, Spec], seconds: float) -> dict[str, dict[str, Any]]:
    """Times contenders {name: (make, work, start, cap)} that are compared with each other:
    their calls alternate, round after round, for about `seconds` each, and each keeps its
    best call. Load that comes and goes then hits all of a group alike, so its ratios hold
    better than those of contenders timed one after the other."""
    ready = {k: sized(make, seconds, start, cap) for k, (make, _, start, cap) in specs.items()}
    best = dict.fromkeys(specs, float("inf"))
    spent = dict.fromkeys(specs, 0.0)
    cpu = dict.fromkeys(specs, 0.0)
    rounds = 0
    while rounds < 5 or min(spent.values()) < seconds:
        for k, (_, fn) in ready.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            e = time.perf_counter() - t0
            cpu[k] += time.process_time() - c0
            best[k], spent[k] = min(best[k], e), spent[k] + e
        rounds += 1
    out = {}
    for k, (_, work, _, _) in specs.items():
        w = work(ready[k][0])
        # cpu_per_wall: cores this process kept busy while timed (< threads when others compete).
        out[k] = {"size": ready[k][0], "work": w, "seconds": best[k], "rate": w / best[k],
                  "cpu_per_wall": cpu[k] / max(spent[k], 1e-9), "calls": rounds}
    return out


def measure(make: Callable[[int], Callable[[], Any]], work: Callable[[int], int], seconds: float,
            start: int = 1, cap: int = 1 << 40) -> dict[str, Any]:
    """One contender alone (see `measure_group`)."""
    return measure_group({"x": (make, work, start, cap)}, seconds)["x"]


class Results:
    """The rows of one bench run: {name: row} (a row: size, work, seconds, rate, cpu_per_wall,
    desc), the notes on what was skipped, and the log each row is printed to."""

    def __init__(self, log: Callable[[str], None]) -> None:
        self.rows: dict[str, dict[str, Any]] = {}
        self.notes: dict[str, str] = {}
        self.log = log

    def record(self, name: str, desc: str, r: dict[str, Any], unit: str = "/s", width: int = 28) -> None:
        """Keeps row `name` with its description and logs its rate."""
        r["desc"] = desc
        self.rows[name] = r
        self.log(f"  {name:<{width}} {r['rate']:>14,.0f} {unit}" +
                 (f"  ({r['work']:,} in {r['seconds']:.3f} s)" if unit == "/s" else ""))

    def note(self, key: str, text: str, log: bool = False) -> None:
        """Says why a contender is missing (logged too if `log`)."""
        self.notes[key] = text
        if log:
            self.log("  " + text)


def ratio_row(res: dict[str, dict[str, Any]], name: str, num: str, den: str, target: float) -> dict[str, Any]:
    """A target row: the rate of contender `num` over that of `den`, met when >= target
    (ratio and met are None when either was not measured)."""
    if num in res and den in res:
        r = res[num]["rate"] / res[den]["rate"]
        return {"name": name, "num": num, "den": den, "ratio": r, "target": target, "met": r >= target}
    return {"name": name, "num": num, "den": den, "ratio": None, "target": target, "met": None}


def cost_row(name: str, cost: float, target: float) -> dict:
    """A target row for a cost found as the difference of two timings (at most `target`). A
    difference at or below zero is the timings' noise (other work on the machine), not a cost:
    it is marked, and neither met nor missed."""
    if not cost > 0:
        return {"name": f"{name} [noise]", "ratio": cost, "target": target, "met": None,
                "noise": "the difference of two timings is not positive: below their noise, not measured"}
    return {"name": name, "ratio": cost, "target": target, "met": cost <= target}


def machine() -> dict[str, Any]:
    """What the rates were measured on, and how loaded it was at the end."""
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover
        load = None
    return {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
            "loadavg_at_end": load, "numpy": np.__version__}


def table(out: dict[str, Any]) -> str:
    """The printed report of `rotpen bench`: rates, then target ratios."""
    lines = [f"{'contender':<28} {'per second':>16} {'ns each':>10} {'cpu/wall':>8}   description", "-" * 110]
    for name, r in out["results"].items():
        lines.append(f"{name:<28} {r['rate']:>16,.0f} {1e9 / r['rate']:>10.1f} {r['cpu_per_wall']:>8.2f}   {r['desc']}")
    lines += ["", f"{'target':<60} {'measured':>12} {'target':>10}  met", "-" * 92]
    for row in out["ratios"]:
        v = "n/a" if row["ratio"] is None else f"{row['ratio']:,.2f}"
        met = "-" if row["met"] is None else ("yes" if row["met"] else "NO")
        lines.append(f"{row['name']:<60} {v:>12} {row['target']:>10,.1f}  {met}")
    for k, v in out["notes"].items():
        lines.append(f"note ({k}): {v}")
    load = out["machine"].get("loadavg_at_end")
    if load:
        lines.append(f"load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
                     f"on {out['machine']['cpus']} cpus (other work on the machine skews the rates)")
    return "\n".join(lines)
