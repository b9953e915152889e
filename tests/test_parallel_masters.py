"""The generated SSP files in FMI importers other than fmpy, and what a parallel master gets.

libcosim (OSP, through libcosimpy) and Ecos (through ecospy) both step every unit at once and
pass the outputs afterwards. `rotpen.cosim.run(..., master="parallel")` does the same, so the
drift of such a master from `rotpen.run` is measured here without the external tools, and the
tools are checked against it. The external runs happen in a subprocess (`importers.py`), so an
importer that crashes on a file fails its test instead of killing pytest.
"""

from __future__ import annotations

import platform
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from importers import available
from rotpen import cosim, scenario

pytestmark = pytest.mark.skipif(shutil.which("cargo") is None, reason="building FMUs needs cargo")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: Seconds run: every swing-up catches before 5 s; the drift is measured over [0, 5) s.
SECONDS, WINDOW = 6.0, 5.0
STATE = ["plant.state.theta", "plant.state.alpha"]
#: Where libcosimpy, ecospy and tbb have wheels (the test extra installs them there).
INSTALLABLE = sys.platform == "linux" and platform.machine() == "x86_64"
#: With the same inputs, libcosim's plant steps differ from ours in the last bit after a few
#: steps (it steps in worker threads, probably with other floating-point settings); 5 s of
#: swing-up grow that to ~1e-12.
TOL = 1e-9


@pytest.fixture(scope="module")
def out(fmu_dir):
    cosim.write_ssps(fmu_dir)
    return fmu_dir


@pytest.fixture(scope="module")
def parallel(out):
    """Our parallel master on every fmi2 diagram, without its end point t = SECONDS (the rows of
    `rotpen.run` over [0, SECONDS))."""
    runs = {n: cosim.run(out / "ssp" / "fmi2" / f"{n}.ssp", stop_time=SECONDS, master="parallel")
            for n in cosim.SYSTEMS}
    return {n: {k: v[:-1] for k, v in sig.items()} for n, sig in runs.items()}


def reference(name: str, seconds: float = SECONDS) -> dict[str, np.ndarray]:
    sc = scenario.load(name)
    sc["duration"] = seconds
    return scenario.run(sc).data


def external(importer: str, ssp: Path, seconds: float, step: float | None, names: list[str], tmp_path: Path,
             parameter_set: str | None = None) -> dict[str, np.ndarray]:
    why = available(importer)
    if why:
        if INSTALLABLE:  # the test extra installs it here: not loading is a failure
            pytest.fail(f"{why}\n(install the test extra: pip install '.[test]')")
        pytest.skip(f"{why} (its wheels are for Linux x86_64 only)")
    res = tmp_path / f"{importer}-{ssp.parent.name}-{ssp.stem}.npz"
    cmd = [sys.executable, str(HERE / "importers.py"), importer, str(ssp), str(seconds),
           "-" if step is None else repr(step), str(res), *names]
    if parameter_set is not None:
        cmd += ["--parameter-set", parameter_set]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{importer} on {ssp.name}: exit {proc.returncode}\n{proc.stderr[-3000:]}"
    with np.load(res) as d:
        return {k: d[k] for k in d.files}


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


# -------------------------------------------------------------------------- our parallel master


def test_the_ssp_files_carry_the_osp_step_and_one_parameter_set_name(out):
    for v in ("2", "3"):
        for path in sorted((out / "ssp" / f"fmi{v}").rglob("*.ssp")):
            with zipfile.ZipFile(path) as zf:
                ssd = zf.read("SystemStructure.ssd").decode()
            assert re.search(r'<ssc:Annotation type="com.opensimulationplatform">\s*<osp:Algorithm>\s*'
                             r'<osp:FixedStepAlgorithm baseStepSize="0.001"\s*/>', ssd), path
            names = set(re.findall(r'<ssv:ParameterSet version="1.0" name="([^"]*)"', ssd))
            assert names == {cosim.PARAMETER_SET}, (path, names)


def readme_drift() -> dict[str, tuple[float, ...]]:
    """The co-simulation guide's table of what a parallel master gets: system -> (theta, alpha, u drift)
    and, for the swing-ups, (catch time, catch time of rotpen.run)."""
    text = (ROOT / "docs" / "guide" / "cosim.md").read_text()
    rows = re.findall(r"^\| `([a-z-]+)` \| ([0-9.e-]+) rad \| ([0-9.e-]+) rad \| ([0-9.e-]+) V \| "
                      r"(?:([0-9.]+) s \(([0-9.]+) s\))?", text, re.M)
    return {name: tuple(float(x) for x in row if x) for name, *row in rows}


def test_a_parallel_master_drifts_as_the_readme_says_and_still_balances(parallel):
    stated = readme_drift()
    assert set(stated) == set(cosim.SYSTEMS), "docs/guide/cosim.md's parallel-master table lists every diagram"
    for name, sig in parallel.items():
        ref = reference(name)
        assert len(sig["time"]) == len(ref["t"])
        early = sig["time"] < WINDOW
        voltage = "swing_up.V" if "swing_up.V" in sig else "feedback.V"
        drift = [float(np.max(np.abs(sig[v][early] - ref[c][early])))
                 for v, c in zip(STATE + [voltage], ("theta", "alpha", "u"))]
        # Measured, not assumed: the guide gives two significant digits.
        for got, want in zip(drift, stated[name][:3]):
            assert f"{got:.2g}" == f"{want:.2g}", (name, drift, stated[name])
        if "swing_up.mode" in sig:
            catch = (sig["time"][np.argmax(sig["swing_up.mode"] == 1)], ref["t"][np.argmax(ref["mode"] == 1)])
            np.testing.assert_allclose(catch, stated[name][3:], atol=1e-9, err_msg=name)
        # The sequential master has no drift at all (test_cosim); this one does, yet every
        # diagram ends up balanced.
        assert drift[0] > 1e-6
        late = sig["time"] > SECONDS - 0.5
        assert np.max(np.abs(wrap(sig["plant.state.alpha"][late]))) < 0.05, name
        if "swing_up.mode" in sig:
            assert sig["swing_up.mode"][-1] == 1 and ref["mode"][-1] == 1


@pytest.mark.parametrize("version", ["2", "3"])
def test_the_closed_loop_ssp_gives_a_parallel_master_rotpen_run(out, version):
    for name in ("swing-up", "swing-up-nl-observer"):
        sig = cosim.run(out / "ssp" / f"fmi{version}" / "closed-loop" / f"{name}.ssp", stop_time=SECONDS,
                        master="parallel")
        ref = reference(name)
        for c in ("theta", "alpha", "u", "theta_hat", "mode"):
            # The unit outputs a value a run records as NaN (no estimate yet) as 0.
            np.testing.assert_array_equal(sig[f"loop.{c}"][:-1], np.nan_to_num(ref[c], nan=0.0), err_msg=f"{name} {c}")


# ----------------------------------------------------------------------------- libcosim (OSP)


@pytest.mark.parametrize("name", cosim.SYSTEMS)
def test_libcosim_runs_every_fmi2_ssp_with_the_files_step(out, parallel, name, tmp_path):
    ssp = out / "ssp" / "fmi2" / f"{name}.ssp"
    got = external("libcosim", ssp, WINDOW, None, STATE, tmp_path)
    # The step came from the file: dt = 1 ms.
    np.testing.assert_allclose(got["time"], 1e-3 * np.arange(1, len(got["time"]) + 1), rtol=0, atol=1e-12)
    assert len(got["time"]) == round(WINDOW / 1e-3)
    for v in STATE:
        # libcosim's row j is after step j + 1: our row j + 1.
        dev = np.max(np.abs(got[v][:-1] - parallel[name][v][1:len(got[v])]))
        assert dev <= TOL, (name, v, dev)


@pytest.mark.parametrize("name", cosim.SYSTEMS)
def test_libcosim_reproduces_rotpen_run_with_the_closed_loop_ssp(out, name, tmp_path):
    ssp = out / "ssp" / "fmi2" / "closed-loop" / f"{name}.ssp"
    got = external("libcosim", ssp, WINDOW, None, ["loop.theta", "loop.alpha", "loop.u"], tmp_path)
    ref = reference(name, WINDOW)
    assert len(got["time"]) == len(ref["t"])
    for c in ("theta", "alpha", "u"):
        np.testing.assert_array_equal(got[f"loop.{c}"][:-1], ref[c][1:], err_msg=c)


# ------------------------------------------------------------------------------------- Ecos


@pytest.mark.parametrize("version", ["2", "3"])
def test_ecos_applies_every_binding_of_the_one_parameter_set(out, parallel, version, tmp_path):
    for name in cosim.SYSTEMS:
        ssp = out / "ssp" / f"fmi{version}" / f"{name}.ssp"
        got = external("ecos", ssp, WINDOW, 1e-3, STATE + ["swing_up.mode"] * ("swing" in name), tmp_path,
                       parameter_set=cosim.PARAMETER_SET)
        for v in STATE:
            dev = np.max(np.abs(got[v][:-1] - parallel[name][v][1:len(got[v])]))
            assert dev <= TOL, (name, v, dev)
        if "swing" in name:
            assert got["swing_up.mode"][-1] == 1, f"{name}: no catch in Ecos"


@pytest.mark.parametrize("version", ["2", "3"])
def test_ecos_reproduces_rotpen_run_with_the_closed_loop_ssp(out, version, tmp_path):
    for name in cosim.SYSTEMS:
        ssp = out / "ssp" / f"fmi{version}" / "closed-loop" / f"{name}.ssp"
        got = external("ecos", ssp, WINDOW, 1e-3, ["loop.theta", "loop.alpha"], tmp_path,
                       parameter_set=cosim.PARAMETER_SET)
        ref = reference(name, WINDOW)
        for c in ("theta", "alpha"):
            np.testing.assert_array_equal(got[f"loop.{c}"][:-1], ref[c][1:], err_msg=f"{name} {c}")
