"""Memory: the peak-RSS growth of a fresh process that builds and runs a batch of 1 M
pendulums, with one Params for all and with a row of parameters per pendulum."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any, Callable

_MEMORY_CODE = r"""
import json, numpy as np
from rotpen import _core, Params
def status(key):
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) * 1024 for l in f if l.startswith(key + ":"))
def reset_peak():
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # resets VmHWM to the current RSS
n, steps = 1_000_000, 10
p = Params.paper()
x0 = np.empty((n, 4)); x0[:] = [0.0, 0.1, 0.0, 0.0]
u = np.empty((steps, n)); u[:] = 0.5
rows = np.empty((n, len(p.values))); rows[:] = p.values
out = {"n": n, "steps": steps, "state_bytes": x0.nbytes, "inputs_bytes": u.nbytes, "params_rows_bytes": rows.nbytes}
for key, params in (("shared_params_delta", p), ("per_pendulum_params_delta", rows)):
    reset_peak()
    base = status("VmRSS")
    b = _core.BatchPlant(params, x0, substeps=1, threads=2)
    fin = b.run(u, 1e-3, record=False)
    out[key] = status("VmHWM") - base
    del b, fin
print(json.dumps(out))
"""


def probe(log: Callable[[str], None]) -> dict[str, Any]:
    """Peak-RSS growth of a fresh process building and running a batch of 1 M pendulums."""
    try:
        r = subprocess.run([sys.executable, "-c", _MEMORY_CODE], capture_output=True, text=True, timeout=120,
                           check=True)
        m = json.loads(r.stdout.strip().splitlines()[-1])
    except Exception as e:
        log(f"memory probe failed: {e}")
        return {"error": str(e)}
    mb = 1 / 2**20
    sb = m["state_bytes"]
    log(f"memory, {m['n']:,} pendulums x {m['steps']} steps (peak RSS growth over the caller's x0 and inputs):")
    d = m["shared_params_delta"]
    log(f"  one Params for all:  {d * mb:8.1f} MiB  (= {d / sb:.2f} x the "
        f"{sb * mb:.1f} MiB state: state, x0 kept for reset(), the returned final state)")
    log(f"  (N, P) params rows:  {m['per_pendulum_params_delta'] * mb:8.1f} MiB  (+ 8 constants per pendulum = "
        f"{m['n'] * 64 * mb:.1f} MiB, vs {m['params_rows_bytes'] * mb:.1f} MiB of parameter rows)")
    return m
