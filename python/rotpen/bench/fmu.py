"""The plant as an FMU: the FMI 2.0 co-simulation unit stepped through fmpy, and its own
fmi2SetReal + fmi2DoStep cost from a small C host (native/fmu_dostep_host.c, package data
compiled with the machine's C compiler)."""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from ..params import Params
from .plant import ramp
from .targets import DT
from .timing import measure

#: The C source of the native FMI host (shipped in the wheel with this package).
HOST_SOURCE = Path(__file__).parent / "native" / "fmu_dostep_host.c"


def fmpy_row(p: Params, seconds: float, log: Callable[[str], None]) -> dict[str, Any] | str:
    """The plant FMU (FMI 2.0 co-simulation, built here) stepped through fmpy's FMU2Slave at
    dt = 1 ms; a string says why it was skipped."""
    try:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        from .. import fmu as rfmu
    except Exception as e:
        return f"skipped (fmpy or rotpen.fmu unavailable: {e})"
    try:
        tmp = tempfile.mkdtemp(prefix="rotpen-bench-")
        t0 = time.perf_counter()
        path = rfmu.build(tmp, units=["RotpenPlant"], versions=["2"], quiet=True)[("RotpenPlant", "2")]
        log(f"  (built the plant FMU in {time.perf_counter() - t0:.1f} s)")
        md = read_model_description(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        unz = extract(str(path), os.path.join(tmp, "unz"))
        s = FMU2Slave(guid=md.guid, unzipDirectory=unz, modelIdentifier="RotpenPlant", instanceName="bench")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        states = [vr[n] for n in ("state.theta", "state.alpha", "state.theta_dot", "state.alpha_dot")]
        vin = [vr["V_m"]]
        clock = {"t": 0.0}

        def make(steps):
            us = ramp(steps).tolist()

            def go():
                t = clock["t"]
                for u in us:
                    s.setReal(vin, [u])
                    s.doStep(t, DT)
                    t += DT
                    s.getReal(states)
                clock["t"] = t
            return go
        r = measure(make, lambda n: n, seconds, 100)
        s.terminate()
        s.freeInstance()
        return r
    except Exception as e:
        return f"skipped (could not build or run the FMU: {type(e).__name__}: {e})"


def native_row(log: Callable[[str], None], steps: int = 2_000_000) -> dict[str, Any] | str:
    """Compiles the small C host of this package (its data, native/fmu_dostep_host.c) and
    times the plant FMU's own doStep."""
    import shutil

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return "skipped (no C compiler)"
    try:
        from fmpy import extract, read_model_description

        from .. import fmu as rfmu

        tmp = tempfile.mkdtemp(prefix="rotpen-host-")
        path = rfmu.build(tmp, units=["RotpenPlant"], versions=["2"], quiet=True)[("RotpenPlant", "2")]
        md = read_model_description(str(path))
        vr = next(v.valueReference for v in md.modelVariables if v.name == "V_m")
        unz = Path(extract(str(path), os.path.join(tmp, "unz")))
        lib = unz / "binaries" / "linux64" / "RotpenPlant.so"
        host = Path(tmp) / "host"
        src = HOST_SOURCE
        subprocess.run([cc, "-O2", "-o", str(host), str(src), "-ldl", "-lm"], check=True, capture_output=True)
        best = None
        for _ in range(3):
            out = subprocess.run([str(host), str(lib), md.guid, (unz / "resources").as_uri(), str(steps), str(vr)],
                                 check=True, capture_output=True, text=True)
            ns = float(out.stdout.strip())
            best = ns if best is None else min(best, ns)
        secs = best * 1e-9 * steps
        log(f"  {'fmu_native_dostep':<28} {best:>10.1f} ns per fmi2SetReal + fmi2DoStep")
        return {"size": steps, "work": steps, "seconds": secs, "rate": steps / secs, "cpu_per_wall": 1.0}
    except Exception as e:
        return f"skipped (native FMU host: {type(e).__name__}: {e})"
