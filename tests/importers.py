"""Runs a generated .ssp in an FMI importer other than fmpy (OSP libcosim through libcosimpy, Ecos
through ecospy) and records outputs at every communication point after t = 0.

Run as a script in a subprocess, so that an importer that crashes on a file fails the test
instead of killing pytest:

    python importers.py libcosim FILE.ssp STOP STEP|- OUT.npz COMP.VAR ...
    python importers.py ecos     FILE.ssp STOP STEP   OUT.npz COMP.VAR ... [--parameter-set NAME]
    python importers.py check    libcosim|ecos          (prints why it does not load, if it does not)

``STEP`` ``-`` lets libcosim take the step from the file (its fixed-step annotation). Row j of
every recorded array is the value after the j-th step (t = (j + 1) STEP), as the importer's
observer sees it. `available` (importable) asks ``check`` in a subprocess whether an importer
loads here, and why not, without loading its native libraries into the caller.
"""

from __future__ import annotations

import ctypes
import functools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np


def _preload_tbb() -> None:
    # ecospy's libecosc.so needs libtbb.so.12; the `tbb` wheel puts it in <prefix>/lib, which is
    # not on the loader's path. Loaded first, the soname is already resolved.
    for lib in (Path(sys.prefix) / "lib" / "libtbb.so.12", Path(sys.base_prefix) / "lib" / "libtbb.so.12"):
        if lib.exists():
            ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
            return


@functools.cache
def available(importer: str) -> str | None:
    """None if ``importer`` ("libcosim" or "ecos") loads in this interpreter, else why not."""
    proc = subprocess.run([sys.executable, __file__, "check", importer], capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        return f"{importer} does not load here: {(proc.stdout + proc.stderr).strip()[-500:]}"
    return None


def _check(importer: str) -> int:
    try:
        if importer == "libcosim":
            from libcosimpy.CosimExecution import CosimExecution  # noqa: F401
        else:
            _preload_tbb()
            import ecospy  # noqa: F401
    except (ImportError, OSError) as e:
        print(f"{type(e).__name__}: {e}")
        return 1
    return 0


def run_libcosim(ssp: str, stop: float, step: float | None, names: list[str]) -> dict[str, np.ndarray]:
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(ssp) if step is None else CosimExecution.from_ssp_file(ssp, int(step * 1e9))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    index = {s.name.decode(): s.index for s in ex.slave_infos()}
    refs = {}
    for name in names:
        comp, var = name.split(".", 1)
        match = [v for v in ex.slave_variables(index[comp]) if v.name.decode() == var]
        if not match:
            raise SystemExit(f"libcosim: {comp} has no variable {var}")
        refs[name] = (index[comp], match[0].reference, CosimVariableType(match[0].type))
    h = step if step is not None else None
    out: dict[str, list[float]] = {n: [] for n in names}
    times = []
    k = 0
    while True:
        if not ex.step(1):
            raise SystemExit(f"libcosim: step {k + 1} failed")
        k += 1
        t = ex.status().current_time * 1e-9
        times.append(t)
        for name, (i, ref, ty) in refs.items():
            read = obs.last_real_values if ty == CosimVariableType.REAL else obs.last_integer_values
            out[name].append(float(read(i, [ref])[0]))
        if h is None:
            h = t
        if t >= stop - 0.5 * h:
            break
    res = {n: np.asarray(v) for n, v in out.items()}
    res["time"] = np.asarray(times)
    return res


def run_ecos(ssp: str, stop: float, step: float, names: list[str], parameter_set: str | None) -> dict[str, np.ndarray]:
    _preload_tbb()
    from ecospy import EcosSimulation

    sim = EcosSimulation(step_size=step, ssp_path=ssp)
    sim.init(parameter_set=parameter_set)
    n = int(round(stop / step))
    out: dict[str, list[float]] = {name: [] for name in names}
    times = []
    for _ in range(n):
        times.append(sim.step(1))
        for name in names:
            comp, var = name.split(".", 1)
            ident = f"{comp}::{var}"
            try:
                out[name].append(sim.get_real(ident))
            except Exception:  # noqa: BLE001 - not a Real: try Integer (ecospy raises plain Exception)
                out[name].append(float(sim.get_integer(ident)))
    sim.terminate()
    sim.free()
    res = {name: np.asarray(v) for name, v in out.items()}
    res["time"] = np.asarray(times)
    return res


def main(argv: list[str]) -> int:
    if argv[0] == "check":
        return _check(argv[1])
    importer, ssp, stop, step, out, *names = argv
    parameter_set = None
    if "--parameter-set" in names:
        i = names.index("--parameter-set")
        parameter_set = names[i + 1]
        del names[i : i + 2]
    h = None if step == "-" else float(step)
    if importer == "libcosim":
        res = run_libcosim(ssp, float(stop), h, names)
    else:
        assert h is not None, "Ecos needs the step"
        res = run_ecos(ssp, float(stop), h, names, parameter_set)
    np.savez(out, **res)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main(sys.argv[1:]))
