"""What the units declare about themselves, checked against what they do through the FMI API
(fmpy): the ModelStructure dependencies of outputs, derivatives and initial unknowns, the
closed loop's tolerance for a master's rounded last step, and a hold that counts ticks whatever
the rounding of the step sizes. OMSimulator, the strictest importer of these files, does not
install here; these are the behaviours it relies on."""

from __future__ import annotations

import ctypes
import shutil

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.fmi3 import FMU3Slave
from rotpen import cosim

pytestmark = pytest.mark.skipif(shutil.which("cargo") is None, reason="building FMUs needs cargo")

VERSIONS = ["2", "3"]
REAL = ("Real", "Float64")


class Slave:
    """A Co-Simulation instance with typed access by name, in Initialization Mode."""

    def __init__(self, fmus, unzipped, unit, version, start=None):
        self.md = read_model_description(str(fmus[(unit, version)]))
        self.v = version
        cls = FMU2Slave if version == "2" else FMU3Slave
        self.f = cls(guid=self.md.guid, unzipDirectory=unzipped[(unit, version)], modelIdentifier=unit,
                     instanceName="s")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.f.instantiate()
        if version == "2":
            self.f.setupExperiment(startTime=0.0)
        for name, value in (start or {}).items():
            self.set(name, value)
        if version == "2":
            self.f.enterInitializationMode()
        else:
            self.f.enterInitializationMode(startTime=0.0)
        self.inputs = [v for v in self.md.modelVariables if v.causality == "input"]

    def _fn(self, var, what):
        f = self.f
        if var.type in REAL:
            return getattr(f, f"{what}Real" if self.v == "2" else f"{what}Float64")
        if var.type in ("Integer", "Int32"):
            return getattr(f, f"{what}Integer" if self.v == "2" else f"{what}Int32")
        return getattr(f, f"{what}Boolean")

    def set(self, name, value):
        var = self.vars[name]
        self._fn(var, "set")([var.valueReference], [value])

    def get(self, names):
        return [self._fn(self.vars[n], "get")([self.vars[n].valueReference])[0] for n in names]

    def close(self):
        self.f.terminate()
        self.f.freeInstance()


def deps_of(unknowns):
    """{variable name: declared dependencies (names), or None for 'all knowns'}."""
    return {u.variable.name: None if u.dependencies is None else {v.name for v in u.dependencies} for u in unknowns}


def perturbed(var, value):
    if var.type in REAL:
        return value + 0.37
    if var.type in ("Integer", "Int32"):
        return 1 - value if value in (0, 1) else value + 1
    return not value


def undeclared_effects(inst, unknowns, deps):
    """(input, unknown) pairs where setting the input changed an unknown that does not declare it,
    and the set of (input, unknown) pairs that did change."""
    names = list(unknowns)
    wrong, seen = [], set()
    for var in inst.inputs:
        (before,) = inst.get([var.name])
        base = inst.get(names)
        inst.set(var.name, perturbed(var, before))
        after = inst.get(names)
        inst.set(var.name, before)
        for n, a, b in zip(names, base, after):
            if a != b:
                seen.add((var.name, n))
                if deps[n] is not None and var.name not in deps[n]:
                    wrong.append((var.name, n, a, b))
    return wrong, seen


def some_inputs(inst):
    """Non-trivial input values, so that feedthrough shows (x near the reference's first waypoint,
    a voltage, measured angles)."""
    for i, var in enumerate(inst.inputs):
        if var.type in REAL:
            inst.set(var.name, 0.001 * (i + 1))  # small: the feedback does not saturate


UNITS = ["RotpenPlant", "RotpenReference", "RotpenStateFeedback", "RotpenObserver", "RotpenSwingUp",
         "RotpenClosedLoop"]
#: Starts that make more dependencies visible (the reference started at the arm angle).
STARTS = {"RotpenReference": {"start_at_arm": True}}


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("unit", UNITS)
def test_declared_dependencies_are_what_the_unit_does(fmus, unzipped, unit, version):
    inst = Slave(fmus, unzipped, unit, version, STARTS.get(unit))
    md = inst.md
    some_inputs(inst)
    initial = deps_of(md.initialUnknowns)
    assert initial and all(d is not None for d in initial.values()), "every initial unknown declares them"
    # Initialization Mode: the initial unknowns depend on the inputs they list and no others.
    wrong, seen_init = undeclared_effects(inst, initial, initial)
    assert not wrong, f"{unit} FMI {version}, Initialization Mode: {wrong}"
    inst.f.exitInitializationMode()
    outputs = deps_of(md.outputs)
    assert all(d is not None for d in outputs.values())
    # At a communication point: the outputs depend on the inputs they list and no others.
    wrong, seen_step = undeclared_effects(inst, outputs, outputs)
    assert not wrong, f"{unit} FMI {version}, Step Mode: {wrong}"
    inst.f.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    wrong, seen_later = undeclared_effects(inst, outputs, outputs)
    assert not wrong, f"{unit} FMI {version}, after a step: {wrong}"
    inst.close()
    # Not vacuous: the declared feedthrough shows where a unit has any.
    if unit in ("RotpenStateFeedback", "RotpenSwingUp", "RotpenObserver", "RotpenReference"):
        assert seen_init | seen_step | seen_later, unit
    if unit == "RotpenStateFeedback":
        assert ("theta_ref", "V") in seen_init & seen_step
    if unit in ("RotpenPlant", "RotpenClosedLoop"):
        through = {p for p in seen_init | seen_step | seen_later if p[1] in outputs}
        assert not through, f"{unit} has no feedthrough to its outputs"
    if unit == "RotpenPlant":  # its accelerations do depend on the voltage
        assert ("V_m", "der(state.alpha_dot)") in seen_init


@pytest.mark.parametrize("version", VERSIONS)
def test_the_plants_initial_outputs_do_not_depend_on_its_voltage(fmus, version):
    md = read_model_description(str(fmus[("RotpenPlant", version)]))
    initial = deps_of(md.initialUnknowns)
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert all("V_m" not in initial[o] for o in outputs)
    assert {"x0.theta", "x0.alpha", "sensor.seed"} <= initial["theta"]
    # The accelerations do depend on it, at initialization and in Continuous-Time Mode.
    assert "V_m" in initial["der(state.alpha_dot)"]
    der = deps_of(md.derivatives)
    assert der["der(state.theta)"] == {"state.theta_dot"}
    assert der["der(state.alpha_dot)"] == {"V_m", "state.alpha", "state.theta_dot", "state.alpha_dot"}


def test_the_plants_derivatives_depend_on_what_they_declare(fmus, unzipped):
    """Model Exchange (FMI 2): each state and the voltage moved in turn; a derivative that does
    not list it does not change."""
    md = read_model_description(str(fmus[("RotpenPlant", "2")]))
    der = deps_of(md.derivatives)
    names = [u.variable.name for u in md.derivatives]
    states = [u.variable.derivative.name for u in md.derivatives]
    f = FMU2Model(guid=md.guid, unzipDirectory=unzipped[("RotpenPlant", "2")], modelIdentifier="RotpenPlant",
                  instanceName="me")
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.newDiscreteStates()
    f.enterContinuousTimeMode()
    vm = next(v.valueReference for v in md.modelVariables if v.name == "V_m")
    x = np.array([0.3, 0.2, 0.5, -0.4])
    def set_x(v):
        f.setContinuousStates((ctypes.c_double * 4)(*v), 4)

    def derivatives():
        dx = (ctypes.c_double * 4)()
        f.getDerivatives(dx, 4)
        return np.array(dx)

    set_x(x)
    f.setReal([vm], [1.5])
    base = derivatives()
    changed = set()
    for k, known in enumerate([*states, "V_m"]):
        if known == "V_m":
            f.setReal([vm], [2.5])
        else:
            x2 = x.copy()
            x2[k] += 0.1
            set_x(x2)
        d = derivatives()
        set_x(x)
        f.setReal([vm], [1.5])
        for n, a, b in zip(names, base, d):
            if a != b:
                changed.add((known, n))
                assert known in der[n], f"{n} changed with {known} but does not list it"
    # Every declared dependency is real.
    assert changed == {(k, n) for n in names for k in der[n]}
    f.terminate()
    f.freeInstance()


def test_no_diagram_has_an_algebraic_loop_at_initialization(fmus):
    """The SSP diagrams, wired as the files wire them, with each unit's declared initial
    dependencies: no cycle (OMSimulator refuses a loop through the Integer swing_up.mode)."""
    for version in VERSIONS:
        mds = {u: read_model_description(str(fmus[(u, version)])) for u in UNITS}
        for name in cosim.SYSTEMS:
            sysd = cosim.system(name)
            unit_of = {c.name: c.unit for c in sysd.components}
            edges: dict[tuple[str, str], set[tuple[str, str]]] = {}
            for comp, unit in unit_of.items():
                for out, dep in deps_of(mds[unit].initialUnknowns).items():
                    edges.setdefault((comp, out), set()).update((comp, d) for d in dep)
            for a, o, c, i in sysd.connections:
                edges.setdefault((c, i), set()).add((a, o))
            loop = find_loop(edges)
            assert loop is None, f"{name} (FMI {version}): algebraic loop {loop}"


def find_loop(edges: dict) -> list | None:
    """A cycle in the graph {node: nodes it depends on}, or None."""
    state: dict = {}

    def visit(node, path):
        if state.get(node) == 1:
            return path + [node]
        if state.get(node) == 2:
            return None
        state[node] = 1
        for nxt in edges.get(node, ()):
            found = visit(nxt, path + [node])
            if found:
                return found
        state[node] = 2
        return None

    for node in list(edges):
        found = visit(node, [])
        if found:
            return found
    return None


#: OMSimulator's last step of a 30 s run at 1 ms.
OMS_LAST_STEP = 0.0009999999863197218


@pytest.mark.parametrize("version", VERSIONS)
def test_the_closed_loop_takes_a_masters_rounded_last_step(fmus, unzipped, version):
    def run(steps):
        inst = Slave(fmus, unzipped, "RotpenClosedLoop", version, {"plant.x0.alpha": 0.05})
        inst.f.exitInitializationMode()
        t = 0.0
        for h in steps:
            inst.f.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            t += h
        out = inst.get(["theta", "alpha", "u"])
        return inst, out

    exact, want = run([1e-3] * 5)
    rounded, got = run([1e-3] * 4 + [OMS_LAST_STEP])
    assert got == want, "the rounded step is one tick, exactly"
    for bad in (1.5e-3, 0.99e-3, 1e-3 * (1 + 1e-5), 0.4e-3):
        with pytest.raises(FMICallException):
            rounded.f.doStep(currentCommunicationPoint=5e-3 - 1e-3 + OMS_LAST_STEP, communicationStepSize=bad)
    assert rounded.get(["theta", "alpha", "u"]) == got, "a refused step changes nothing"
    exact.close()
    rounded.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_the_reference_unit_switches_on_the_same_tick_whatever_the_rounding(fmus, unzipped, version):
    """Held at its first waypoint, the reference leaves it after 3 s: on the 3000th 1 ms step,
    also when every step is 4e-16 s short (OMSimulator's steps; 3000 of them sum to
    2.9999999999987 s) or 1e-8 of a step short."""
    def switch(h):
        inst = Slave(fmus, unzipped, "RotpenReference", version)
        (wp,) = inst.get(["waypoints[1]"])
        inst.set("x.theta", wp)
        inst.f.exitInitializationMode()
        t = 0.0
        for k in range(4000):
            inst.f.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            t += h
            if inst.get(["waypoint_index"])[0] == 1:
                inst.close()
                return k + 1
        raise AssertionError("no switch")

    assert switch(1e-3) == 3000
    assert switch(1e-3 - 4e-16) == 3000
    assert switch(1e-3 * (1 - 1e-8)) == 3000


def test_the_wired_diagram_switches_waypoints_on_the_same_tick_whatever_the_rounding(fmus, tmp_path):
    """The observer diagram (reference, feedback, observer, plant) through the sequential master at
    1 ms and at 1 ms - 4e-16 s: the first waypoint switch (t = 4.493 s in rotpen.run) is on the
    same tick."""
    out = tmp_path / "o"
    for (_unit, version), path in fmus.items():
        if version == "2":
            (out / "fmi2").mkdir(parents=True, exist_ok=True)
            shutil.copy(path, out / "fmi2" / path.name)
    ssp = cosim.write_ssp("observer", out / "fmi2", out / "observer.ssp", duration=5.0)
    ticks = []
    for h in (1e-3, 1e-3 - 4e-16):
        sig = cosim.run(ssp, stop_time=5.0 * h / 1e-3, step=h)
        index = sig["reference.waypoint_index"]
        ticks.append(int(np.argmax(index == 1)))
    assert ticks[0] == ticks[1] == 4493, ticks


def test_ssp_systems_are_named_by_identifiers_and_files_by_scenarios(fmus, tmp_path):
    import re
    import xml.etree.ElementTree as ET
    import zipfile

    for (_unit, version), path in fmus.items():
        (tmp_path / f"fmi{version}").mkdir(exist_ok=True)
        shutil.copy(path, tmp_path / f"fmi{version}" / path.name)
    paths = cosim.write_ssps(tmp_path)
    assert {p.stem for p in paths} == set(cosim.SYSTEMS), "files keep the scenarios' names"
    for p in paths:
        with zipfile.ZipFile(p) as zf:
            root = ET.fromstring(zf.read("SystemStructure.ssd"))
        system = root.find("ssd:System", cosim.NS)
        assert root.get("name") == system.get("name") == p.stem.replace("-", "_"), p
        assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", system.get("name")), p
    assert cosim.system_identifier("swing-up-nl-observer") == "swing_up_nl_observer"
    assert cosim.system_identifier("2nd run") == "_2nd_run"


@pytest.mark.parametrize("version", VERSIONS)
def test_a_tunable_parameter_changed_mid_run_takes_effect_at_the_next_step(fmus, unzipped, version):
    """The whole loop in one unit, 600 steps; at step 300 the first waypoint moves. Until then
    the run is the untouched one; afterwards the filtered reference heads for the new waypoint.
    A fixed parameter is refused mid-run and changes nothing."""
    def run(change_at=None):
        inst = Slave(fmus, unzipped, "RotpenClosedLoop", version)
        inst.f.exitInitializationMode()
        rows = []
        for k in range(600):
            if k == change_at:
                inst.set("reference.waypoints[1]", -0.2)
                with pytest.raises(FMICallException):
                    inst.set("m_p", 0.2)  # physical parameters are fixed
            rows.append(inst.get(["theta_ref", "waypoint_theta", "u"]))
            inst.f.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        inst.close()
        return np.array(rows)

    base, tuned = run(), run(change_at=300)
    md = read_model_description(str(fmus[("RotpenClosedLoop", version)]))
    var = {v.name: v for v in md.modelVariables}
    assert var["reference.waypoints[1]"].variability == "tunable"
    assert var["controller.overshoot"].variability == "tunable"
    assert var["m_p"].variability == var["estimator.kind"].variability == "fixed"
    assert var["reference.waypoints.n"].variability == "fixed"
    np.testing.assert_array_equal(tuned[:301], base[:301])
    assert base[301, 1] == pytest.approx(np.radians(30)) and tuned[301, 1] == pytest.approx(-0.2)
    assert tuned[-1, 0] < 0 < base[-1, 0], "theta_ref heads for the new waypoint"


@pytest.mark.parametrize("version", VERSIONS)
def test_the_state_feedback_gain_is_tunable(fmus, unzipped, version):
    inst = Slave(fmus, unzipped, "RotpenStateFeedback", version)
    inst.set("x.theta", 0.1)
    inst.f.exitInitializationMode()
    (v0,) = inst.get(["V"])
    inst.set("K.given", True)
    for i, k in enumerate([-2.0, 30.0, -1.0, 3.0], start=1):
        inst.set(f"K[{i}]", k)
    (v1,) = inst.get(["V"])
    assert v1 == pytest.approx(-2.0 * (0.0 - 0.1)) and v1 != v0
    inst.close()


@pytest.mark.skipif(shutil.which("OMSimulator") is None, reason="OMSimulator is not installed here")
def test_omsimulator_runs_every_ssp(fmus, tmp_path):
    """Where OMSimulator is installed: every generated .ssp runs to its end (exit 0, no error)."""
    import subprocess

    for (_unit, version), path in fmus.items():
        (tmp_path / f"fmi{version}").mkdir(exist_ok=True)
        shutil.copy(path, tmp_path / f"fmi{version}" / path.name)
    for ssp in cosim.write_ssps(tmp_path):
        proc = subprocess.run(["OMSimulator", "--stopTime=12", "--stepSize=0.001",
                               f"--resultFile={tmp_path / (ssp.stem + '.csv')}", str(ssp)],
                              capture_output=True, text=True, timeout=600, cwd=tmp_path)
        log = proc.stdout + proc.stderr
        assert proc.returncode == 0 and "error" not in log.lower(), f"{ssp}: {log[-2000:]}"
