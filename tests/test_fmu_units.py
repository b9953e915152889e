"""The block units (reference, state feedback, observer, swing-up, closed loop): validation,
declared feedthrough, FMU state (get/set and serialize, bit-exact), independent instances in
threads, misuse, and the variable reference in the docs."""

from __future__ import annotations

import re
import shutil
import threading
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
import rotpen.fmu
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

pytestmark = pytest.mark.skipif(shutil.which("cargo") is None, reason="building FMUs needs cargo")

UNITS = ["RotpenReference", "RotpenStateFeedback", "RotpenObserver", "RotpenSwingUp", "RotpenClosedLoop"]
VERSIONS = ["2", "3"]
#: Start values that exercise each unit's state (observer kinds, noise generator, EKF).
CASES = {
    "RotpenReference": {"hold_time": 0.01, "position_tol": 1.0, "speed_tol": 10.0, "alpha_tol": 1.0},
    "RotpenStateFeedback": {},
    "RotpenObserver": {"kind": 2},
    "RotpenObserver-ekf": {"kind": 3},
    "RotpenObserver-linear": {"kind": 1},
    "RotpenSwingUp": {"catch_energy_tol": 10.0},
    "RotpenClosedLoop": {"estimator.kind": 3, "controller.feedback": 2, "sensor.noise_std[1]": 0.003,
                         "plant.x0.alpha": 0.05},
}
ROOT = Path(__file__).resolve().parents[1]


class Inst:
    """One instance with name-based access, driven by deterministic inputs."""

    def __init__(self, fmus, unzipped, unit, version, start=None, name="u"):
        path = fmus[(unit, version)]
        self.md = read_model_description(str(path))
        Slave = FMU2Slave if version == "2" else FMU3Slave
        self.v = version
        self.f = Slave(guid=self.md.guid, unzipDirectory=unzipped[(unit, version)],
                       modelIdentifier=unit, instanceName=name)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.f.instantiate()
        if version == "2":
            self.f.setupExperiment(startTime=0.0)
        for k, value in (start or {}).items():
            self.set(k, value)
        if version == "2":
            self.f.enterInitializationMode()
        else:
            self.f.enterInitializationMode(startTime=0.0)
        self.f.exitInitializationMode()
        self.inputs = [v for v in self.md.modelVariables if v.causality == "input"]
        self.outputs = [v for v in self.md.modelVariables if v.causality == "output" and v.type in ("Real", "Float64")]
        self.t = 0.0

    def set(self, name, value):
        var = self.vars[name]
        f = self.f
        if var.type in ("Real", "Float64"):
            (f.setReal if self.v == "2" else f.setFloat64)([var.valueReference], [float(value)])
        elif var.type in ("Integer", "Int32"):
            (f.setInteger if self.v == "2" else f.setInt32)([var.valueReference], [int(value)])
        else:
            f.setBoolean([var.valueReference], [bool(value)])

    def get_outputs(self):
        vrs = [v.valueReference for v in self.outputs]
        return list((self.f.getReal if self.v == "2" else self.f.getFloat64)(vrs))

    def step(self, k, h=1e-3):
        for i, var in enumerate(self.inputs):
            if var.type in ("Real", "Float64"):
                self.set(var.name, 0.01 * np.sin(0.01 * k + i))
            else:
                self.set(var.name, 1 if k > 20 else 0)
        out = self.get_outputs()
        self.f.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
        self.t += h
        return out

    def run(self, k0, n):
        return np.array([self.step(k) for k in range(k0, k0 + n)])

    def close(self):
        self.f.terminate()
        self.f.freeInstance()


def case_ids():
    return list(CASES)


def unit_of(case):
    return case.split("-")[0]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("unit", UNITS)
def test_validates(fmus, unit, version):
    assert validate_fmu(str(fmus[(unit, version)])) == [], unit


@pytest.mark.parametrize("version", VERSIONS)
def test_declared_feedthrough(fmus, version):
    def deps(unit):
        md = read_model_description(str(fmus[(unit, version)]))
        return {u.variable.name: None if u.dependencies is None else sorted(v.name for v in u.dependencies)
                for u in md.outputs}

    assert deps("RotpenPlant")["theta"] == ["state.theta"]  # no input: no feedthrough
    assert all("V_m" not in d for d in deps("RotpenPlant").values())
    obs = deps("RotpenObserver")
    assert obs["xhat.alpha_dot"] == ["y_alpha", "y_theta"]  # not u
    sw = deps("RotpenSwingUp")
    assert "V_balance" in sw["V"] and "V_balance" not in sw["mode"]
    assert deps("RotpenStateFeedback")["V"] == sorted(["theta_ref", "x.theta", "x.alpha", "x.theta_dot",
                                                       "x.alpha_dot"])
    assert all(d == [] for d in deps("RotpenClosedLoop").values())


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("case", case_ids())
def test_fmu_state_get_set_and_serialize_are_bit_exact(fmus, unzipped, case, version):
    a = Inst(fmus, unzipped, unit_of(case), version, CASES[case])
    a.run(0, 40)
    f = a.f
    if version == "2":
        s = f.getFMUstate()
        blob = f.serializeFMUstate(s)
    else:
        s = f.getFMUState()
        blob = f.serializeFMUState(s)
    t = a.t
    first = a.run(40, 40)
    a.t = t
    (f.setFMUstate if version == "2" else f.setFMUState)(s)
    again = a.run(40, 40)
    a.t = t
    s2 = f.deSerializeFMUstate(blob) if version == "2" else f.deserializeFMUState(blob)
    (f.setFMUstate if version == "2" else f.setFMUState)(s2)
    third = a.run(40, 40)
    assert first.tobytes() == again.tobytes() == third.tobytes()
    assert np.ptp(first, axis=0).max() > 0, "the outputs must move"
    a.close()


@pytest.mark.parametrize("case", ["RotpenObserver", "RotpenClosedLoop", "RotpenSwingUp"])
def test_instances_in_threads_are_independent(fmus, unzipped, case):
    unit = unit_of(case)
    want = Inst(fmus, unzipped, unit, "3", CASES[case]).run(0, 300)
    results, errors = {}, []

    def work(i):
        try:
            inst = Inst(fmus, unzipped, unit, "3", CASES[case], name=f"t{i}")
            results[i] = inst.run(0, 300)
            inst.close()
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    assert all(r.tobytes() == want.tobytes() for r in results.values())


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("unit", UNITS)
def test_misuse_is_an_error_and_harmless(fmus, unzipped, unit, version):
    from fmpy.fmi1 import FMICallException

    a = Inst(fmus, unzipped, unit, version)
    before = a.run(0, 3)
    out = a.outputs[0]
    with pytest.raises(FMICallException):
        a.set(out.name, 1.0)  # outputs are never settable
    if a.inputs:
        real_in = next((v for v in a.inputs if v.type in ("Real", "Float64")), None)
        if real_in is not None:
            with pytest.raises(FMICallException):
                a.set(real_in.name, float("nan"))
    with pytest.raises(FMICallException):
        a.f.doStep(currentCommunicationPoint=a.t, communicationStepSize=-1e-3)
    with pytest.raises(FMICallException):
        a.f.doStep(currentCommunicationPoint=a.t + 1.0, communicationStepSize=1e-3)
    param = next(v for v in a.md.modelVariables if v.causality == "parameter" and v.variability == "fixed")
    with pytest.raises(FMICallException):
        a.set(param.name, 1)  # fixed parameters only before initialization ends
    a.close()
    b = Inst(fmus, unzipped, unit, version)
    assert b.run(0, 3).tobytes() == before.tobytes()
    b.close()


def test_bad_parameters_fail_initialization_with_a_message(fmus, unzipped):
    from fmpy.fmi1 import FMICallException

    for unit, start in [("RotpenObserver", {"placement": 1, "poles[1].re": -4.5, "poles[2].re": -4.5,
                                            "poles[3].re": -4.5}),  # KNV: a pole repeated 3x with 2 outputs
                        ("RotpenObserver", {"kind": 0}),
                        ("RotpenStateFeedback", {"overshoot": 0.0}),
                        ("RotpenClosedLoop", {"reference.waypoints.n": 0}),
                        ("RotpenSwingUp", {"release_angle": 0.01}),
                        ("RotpenReference", {"position_tol": 0.0})]:
        with pytest.raises(FMICallException):
            Inst(fmus, unzipped, unit, "3", start)


def test_the_fmu_variable_reference_matches_the_units(fmus):
    text = (ROOT / "docs" / "reference" / "fmu-variables.md").read_text()
    m = re.search(r"<!-- fmu-tables:begin -->\n(.*?)<!-- fmu-tables:end -->", text, re.S)
    assert m, "docs/reference/fmu-variables.md has no FMU variable tables"
    assert m.group(1) == rotpen.fmu.tables(), "docs/reference/fmu-variables.md is stale: rotpen fmu table"


def test_unit_tables_list_every_variable(fmus):
    for unit in ["RotpenPlant", *UNITS]:
        with zipfile.ZipFile(fmus[(unit, "3")]) as zf:
            root = ET.fromstring(zf.read("modelDescription.xml"))
        n = len(list(root.find("ModelVariables")))
        assert rotpen.fmu.variable_table(unit).count("\n") == n + 1


def test_every_unit_has_the_same_default_experiment_the_scenarios_step(fmus):
    """An importer that takes the DefaultExperiment steps every unit at the control period."""
    from rotpen import scenario

    seen = {}
    for (unit, version), path in fmus.items():
        with zipfile.ZipFile(path) as zf:
            de = ET.fromstring(zf.read("modelDescription.xml")).find("DefaultExperiment")
        seen[(unit, version)] = (float(de.get("startTime")), float(de.get("stopTime")), float(de.get("stepSize")))
    assert len(set(seen.values())) == 1, seen
    assert next(iter(seen.values()))[2] == scenario.DEFAULTS["dt"]
