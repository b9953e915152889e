"""The wired FMUs (SSP files generated from the scenarios, run by rotpen.cosim) and the
whole-scenario unit reproduce the Rust closed loop of the same scenario."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import rotpen
import rotpen.fmu
from rotpen import cosim, scenario

pytestmark = pytest.mark.skipif(shutil.which("cargo") is None, reason="building FMUs needs cargo")

#: (system, FMI version, seconds): every swing-up run includes the catch.
CASES = [("observer", "3", 4.0), ("swing-up", "2", 4.0), ("swing-up-nl-observer", "3", 6.0),
         ("swing-up-ekf", "2", 4.0)]
TOL = 1e-6


def reference(name: str, seconds: float) -> dict[str, np.ndarray]:
    sc = scenario.load(name)
    sc["duration"] = seconds
    return scenario.run(sc).data


#: rotpen.run column -> wired output (the voltage is the swing-up's when there is one).
def columns(sig: dict) -> dict[str, str]:
    m = {s: f"plant.state.{s}" for s in cosim.STATE}
    m.update({"y_theta": "plant.theta", "y_alpha": "plant.alpha", "theta_ref": "reference.theta_ref",
              "waypoint": "reference.waypoint_index",
              "u": "swing_up.V" if "swing_up.V" in sig else "feedback.V"})
    if "observer.xhat.theta" in sig:
        m.update({f"{s}_hat": f"observer.xhat.{s}" for s in cosim.STATE})
    if "swing_up.mode" in sig:
        m["mode"] = "swing_up.mode"
    return m


def deviation(ref: dict, sig: dict, m: dict[str, str]) -> dict[str, float]:
    out = {}
    for col, key in m.items():
        want = np.nan_to_num(ref[col], nan=-1.0 if col == "waypoint" else 0.0)
        out[col] = float(np.max(np.abs(want - sig[key])))
    return out


@pytest.mark.parametrize(("name", "version", "seconds"), CASES)
def test_wired_units_reproduce_the_closed_loop(fmu_dir, name, version, seconds, tmp_path):
    ssp = cosim.write_ssp(name, fmu_dir / f"fmi{version}", tmp_path / f"{name}.ssp")
    sig = cosim.run(ssp, stop_time=seconds)
    # The end point t = seconds is included: it is the row a run one tick longer records there.
    ref = reference(name, seconds + scenario.load(name)["dt"])
    assert len(sig["time"]) == len(ref["t"]) == round(seconds / 1e-3) + 1
    assert sig["time"][-1] == seconds
    np.testing.assert_allclose(sig["time"], ref["t"], atol=1e-12)
    m = columns(sig)
    assert "theta_hat" in m or name == "swing-up"
    dev = deviation(ref, sig, m)
    assert max(dev.values()) <= TOL, dev
    if "mode" in ref:
        assert ref["mode"].max() == 1, "the run must include the catch"


def test_build_writes_the_ssp_files_and_they_validate(tmp_path):
    from fmpy.ssp.ssd import read_ssd

    out = tmp_path / "out"
    assert rotpen.fmu.main(["build", "--out", str(out)]) == 0
    for v in ("2", "3"):
        for name in cosim.SYSTEMS:
            for path, units in ((out / "ssp" / f"fmi{v}" / f"{name}.ssp", {"plant", "reference", "feedback"}),
                                (out / "ssp" / f"fmi{v}" / "closed-loop" / f"{name}.ssp", {"loop"})):
                with zipfile.ZipFile(path) as zf:
                    names = zf.namelist()
                assert "SystemStructure.ssd" in names
                ssd = read_ssd(str(path))  # validates against the SSP 1.0 schema
                comps = {c.name for c in ssd.system.elements}
                assert units <= comps
                assert all(f"resources/{c.source.split('/')[-1]}" in names for c in ssd.system.elements)
                # Our reader takes the step from either annotation.
                with zipfile.ZipFile(path) as zf:
                    zf.extract("SystemStructure.ssd", tmp_path / "x")
                assert cosim.read_ssd(tmp_path / "x" / "SystemStructure.ssd").step == 1e-3


def test_the_step_is_read_from_the_osp_annotation_alone(tmp_path):
    text = cosim.ssd_xml(cosim.system("observer"))
    ours = text[text.index('<ssc:Annotation type="org.rotpen.cosim">'):]
    ours = ours[:ours.index("</ssc:Annotation>") + len("</ssc:Annotation>")]
    (tmp_path / "osp.ssd").write_text(text.replace(ours, ""))
    assert cosim.ANNOTATION not in (tmp_path / "osp.ssd").read_text()
    assert cosim.read_ssd(tmp_path / "osp.ssd").step == 1e-3


def test_masters_are_checked_and_offered_on_the_command_line(fmu_dir, tmp_path):
    ssp = cosim.write_ssp("swing-up", fmu_dir / "fmi2", tmp_path / "s.ssp")
    with pytest.raises(ValueError, match="master"):
        cosim.run(ssp, stop_time=0.01, master="jacobi")
    r = subprocess.run([sys.executable, "-m", "rotpen", "cosim", str(ssp), "--stop", "0.3", "--master", "parallel"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    par = cosim.run(ssp, stop_time=0.3, master="parallel")
    last = dict(line.split() for line in r.stdout.splitlines())
    assert float(last["plant.state.theta"]) == pytest.approx(par["plant.state.theta"][-1], rel=1e-5)
    seq = cosim.run(ssp, stop_time=0.3)
    # Both start from the same consistent values; the parallel one lags from the first step on.
    assert par["feedback.V"][0] == seq["feedback.V"][0]
    assert np.max(np.abs(par["plant.state.theta"] - seq["plant.state.theta"])) > 0


def test_diagrams_wire_as_the_paper():
    fig7 = cosim.system("observer")
    assert [c.unit for c in fig7.components] == ["RotpenPlant", "RotpenReference", "RotpenStateFeedback",
                                                 "RotpenObserver"]
    assert ("feedback", "V", "observer", "u") in fig7.connections
    assert ("observer", "xhat.alpha", "feedback", "x.alpha") in fig7.connections
    fig11 = cosim.system("swing-up")
    assert ("swing_up", "mode", "reference", "enable") in fig11.connections
    assert ("feedback", "V", "swing_up", "V_balance") in fig11.connections
    assert ("plant", "state.theta_dot", "swing_up", "x.theta_dot") in fig11.connections
    fig17 = cosim.system("swing-up-nl-observer")
    assert ("observer", "xhat.alpha_dot", "swing_up", "x.alpha_dot") in fig17.connections
    obs = next(c for c in fig17.components if c.name == "observer")
    assert obs.parameters["kind"] == 2 and obs.parameters["x0.theta"] == 0.5  # 2: nonlinear


def test_bare_ssd_and_cli(fmu_dir, tmp_path):
    ssp = cosim.write_ssp("observer", fmu_dir / "fmi3", tmp_path / "observer.ssp")
    with zipfile.ZipFile(ssp) as zf:
        zf.extractall(tmp_path / "x")
    sig = cosim.run(tmp_path / "x" / "SystemStructure.ssd", stop_time=0.2)
    assert len(sig["time"]) == 201 and sig["time"][-1] == 0.2  # both ends, as fmpy's simulate_fmu
    csv = tmp_path / "o.csv"
    r = subprocess.run([sys.executable, "-m", "rotpen", "cosim", str(ssp), "--stop", "0.05", "--out", str(csv)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("time,plant.") and len(lines) == 1 + 51
    assert float(lines[-1].split(",")[0]) == 0.05  # --stop 0.05 ends at 0.05, not 0.049


def test_algebraic_loops_are_reported(fmu_dir, tmp_path):
    sysd = cosim.system("swing-up")
    sysd.connections.append(("swing_up", "V", "feedback", "theta_ref"))
    sysd.connections.remove(("reference", "theta_ref", "feedback", "theta_ref"))
    (tmp_path / "resources").mkdir()
    for c in sysd.components:
        shutil.copy(fmu_dir / "fmi3" / f"{c.unit}.fmu", tmp_path / "resources")
    (tmp_path / "loop.ssd").write_text(cosim.ssd_xml(sysd))
    with pytest.raises(ValueError, match="algebraic loop"):
        cosim.run(tmp_path / "loop.ssd", stop_time=0.01)


def _closed_loop_start(name: str) -> tuple[dict, dict]:
    """Start values of RotpenClosedLoop for a shipped scenario (`cosim.closed_loop_system`)."""
    sysd = cosim.closed_loop_system(name)
    assert [c.unit for c in sysd.components] == ["RotpenClosedLoop"] and not sysd.connections
    return scenario.load(name), sysd.components[0].parameters


@pytest.mark.parametrize(("name", "version", "seconds"),
                         [("swing-up-nl-observer", "3", 6.0), ("observer", "2", 3.0), ("swing-up-nudge", "3", 4.0),
                          ("linear-vs-nonlinear", "2", 3.0)])
def test_closed_loop_unit_reproduces_rotpen_run(fmu_dir, name, version, seconds):
    from fmpy import simulate_fmu

    sc, sv = _closed_loop_start(name)
    dt = sv["dt"]
    res = simulate_fmu(str(fmu_dir / f"fmi{version}" / "RotpenClosedLoop.fmu"), stop_time=seconds - dt, step_size=dt,
                       output_interval=dt, start_values=sv, output=list(scenario.COLUMNS[1:]) + ["finished"])
    ref = reference(name, seconds)
    assert len(res) == len(ref["t"])
    dev = {c: float(np.max(np.abs(np.nan_to_num(ref[c], nan=-1.0 if c == "waypoint" else 0.0) - res[c])))
           for c in scenario.COLUMNS[1:]}
    assert max(dev.values()) <= TOL, dev


def test_closed_loop_unit_steps_whole_periods(fmu_dir):
    from fmpy import simulate_fmu

    _, sv = _closed_loop_start("swing-up")
    coarse = simulate_fmu(str(fmu_dir / "fmi3" / "RotpenClosedLoop.fmu"), stop_time=0.5, step_size=0.01,
                          output_interval=0.01, start_values=sv, output=["alpha"])
    fine = simulate_fmu(str(fmu_dir / "fmi3" / "RotpenClosedLoop.fmu"), stop_time=0.5, step_size=0.001,
                        output_interval=0.001, start_values=sv, output=["alpha"])
    np.testing.assert_array_equal(coarse["alpha"], fine["alpha"][::10])
    with pytest.raises(Exception, match="status"):
        simulate_fmu(str(fmu_dir / "fmi3" / "RotpenClosedLoop.fmu"), stop_time=0.01, output_interval=0.0015,
                     start_values=sv)


def test_every_voltage_limit_of_a_diagram_is_the_loops():
    """The state-feedback and swing-up units saturate where the loop does: controller.v_max,
    else the plant's V_max (not the design parameters' V_max)."""
    for name in cosim.SYSTEMS:
        sc = scenario.load(name)
        plant, _ = scenario.models(sc)
        want = scenario.balance_law(sc, plant)["v_max"]
        assert want == rotpen.run({**sc, "duration": 0.01}).gains["v_max"]
        for c in cosim.system(name).components:
            if c.unit in ("RotpenStateFeedback", "RotpenSwingUp"):
                assert (c.parameters["v_max.given"], c.parameters["v_max"]) == (True, want), (name, c.name)
    sc = scenario.load("swing-up")
    sc["design_params"] = {"preset": "paper", "V_max": 5.0}
    assert scenario.balance_law(sc, scenario.models(sc)[0])["v_max"] == 6.0
