"""The FMUs: validity, generated descriptions, agreement with rotpen.Plant, FMU state, threads.

The units are built once per session by ``rotpen.fmu.build`` (cargo release build + zip).
Misuse of the C API is tested in ``test_fmu_misuse.py`` (each case in a subprocess).
"""

from __future__ import annotations

import shutil
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import rotpen
import rotpen.fmu
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

VERSIONS = ("2", "3")
STATE = ["state.theta", "state.alpha", "state.theta_dot", "state.alpha_dot"]
X0 = [0.1, 0.3, 0.0, -0.2]

pytestmark = pytest.mark.skipif(shutil.which("cargo") is None, reason="building FMUs needs cargo")


def plant_fmu(fmus, version):
    return str(fmus[("RotpenPlant", version)])


class Slave:
    """A co-simulation instance through fmpy's FMU2Slave / FMU3Slave, addressed by name."""

    def __init__(self, fmus, unzipped, version, name="plant", **start):
        path = plant_fmu(fmus, version)
        md = read_model_description(path)
        self.v = version
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        kw = dict(
            unzipDirectory=unzipped[("RotpenPlant", version)],
            modelIdentifier="RotpenPlant",
            instanceName=name,
        )
        if version == "2":
            self.fmu = FMU2Slave(guid=md.guid, **kw)
            self.fmu.instantiate()
            self.fmu.setupExperiment(startTime=0.0)
        else:
            self.fmu = FMU3Slave(guid=md.instantiationToken, **kw)
            self.fmu.instantiate()
        self.set(**start)
        if version == "2":
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def set(self, **values):
        for name, value in values.items():
            vr, ty = [self.vr[name]], self.types[name]
            if ty in ("Real", "Float64"):
                (self.fmu.setReal if self.v == "2" else self.fmu.setFloat64)(vr, [float(value)])
            elif ty in ("Integer", "Int32"):
                (self.fmu.setInteger if self.v == "2" else self.fmu.setInt32)(vr, [int(value)])
            else:
                self.fmu.setBoolean(vr, [bool(value)])

    def get(self, names):
        vrs = [self.vr[n] for n in names]
        return np.array(self.fmu.getReal(vrs) if self.v == "2" else self.fmu.getFloat64(vrs))

    def step(self, h):
        self.fmu.doStep(self.t, h)
        self.t += h

    def run(self, u, h, names=STATE):
        out = np.empty((len(u), len(names)))
        for i, ui in enumerate(u):
            self.set(V_m=ui)
            self.step(h)
            out[i] = self.get(names)
        return out

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_units_are_listed(fmus):
    assert "RotpenPlant" in {unit for (unit, _) in fmus}
    assert {v for (_, v) in fmus} == set(VERSIONS)


@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_validation_reports_nothing(fmus, version):
    for (unit, v), path in fmus.items():
        if v == version:
            assert validate_fmu(str(path)) == [], unit


def test_descriptions_are_generated_from_the_tables(fmus):
    md2 = read_model_description(plant_fmu(fmus, "2"))
    md3 = read_model_description(plant_fmu(fmus, "3"))
    assert md2.guid == md3.instantiationToken
    assert md2.modelExchange and md2.coSimulation and md3.modelExchange and md3.coSimulation
    assert md2.coSimulation.canGetAndSetFMUstate and md2.coSimulation.canSerializeFMUstate
    v2 = {v.name: v for v in md2.modelVariables}
    v3 = {v.name: v for v in md3.modelVariables}
    assert list(v2) == list(v3)
    # Value references are table positions: time first, then the unit's rows.
    assert [v.valueReference for v in md2.modelVariables] == list(range(len(v2)))
    assert [v.valueReference for v in md3.modelVariables] == list(range(len(v3)))
    assert v2["time"].causality == "independent"
    assert (v2["V_m"].valueReference, v2["theta"].valueReference, v2["state.theta"].valueReference) == (
        1,
        2,
        4,
    )
    for row in rotpen.PARAM_TABLE:
        for v in (v2[row["name"]], v3[row["name"]]):
            assert (v.causality, v.variability, v.initial) == ("parameter", "fixed", "exact")
            assert float(v.start) == row["paper"]
            assert v.unit == row["unit"] and v.description == row["description"]
    for name in STATE:
        assert v2[name].causality == "output" and v2[name].initial == "calculated"
        assert v3[f"der({name})"].derivative is v3[name]
    assert [d.variable.name for d in md3.derivatives] == [f"der({n})" for n in STATE]
    assert v2["V_m"].causality == "input" and float(v2["V_m"].start) == 0.0
    assert v3["substeps"].type == "Int32" and v2["substeps"].type == "Integer"
    cats = {c[0] if isinstance(c, tuple) else c for c in md2.logCategories}
    assert {"logEvents", "logStatusError"} <= {getattr(c, "name", c) for c in cats}


@pytest.mark.parametrize("version", VERSIONS)
def test_cosimulation_matches_plant_exactly(fmus, unzipped, version):
    dt, n, sub = 0.002, 1500, 3
    t = np.arange(n) * dt
    u = 2.0 * np.sin(3.0 * t) + 0.5 * np.sign(np.sin(11.0 * t))
    ref = rotpen.Plant(rotpen.Params.paper(), X0, sub).run(u, dt)
    s = Slave(
        fmus,
        unzipped,
        version,
        substeps=sub,
        **dict(zip(["x0.theta", "x0.alpha", "x0.theta_dot", "x0.alpha_dot"], X0)),
    )
    out = s.run(u, dt, STATE + ["theta", "alpha"])
    s.free()
    assert np.abs(out[:, :4] - ref).max() <= 1e-9
    np.testing.assert_array_equal(out[:, 4:], out[:, :2])  # no noise: measured == true


@pytest.mark.parametrize("version", VERSIONS)
def test_the_default_plant_is_the_default_plant_fmu(fmus, unzipped, version):
    # One default of substeps (the core's), so neither side names it.
    dt, n = 0.01, 300
    u = 3.0 * np.sin(2.0 * np.arange(n) * dt)
    ref = rotpen.Plant(rotpen.Params.paper(), X0).run(u, dt)
    s = Slave(fmus, unzipped, version, **dict(zip(["x0.theta", "x0.alpha", "x0.theta_dot", "x0.alpha_dot"], X0)))
    out = s.run(u, dt, STATE)
    s.free()
    assert rotpen.Plant(rotpen.Params.paper()).substeps == rotpen._core.DEFAULT_SUBSTEPS == 2
    assert np.abs(out - ref).max() <= 1e-9


@pytest.mark.parametrize("version", VERSIONS)
def test_cosimulation_with_other_parameters_and_fmpy_driver(fmus, version):
    params = rotpen.Params.table1().replace(m_p=0.14, B_p=0.0)
    dt, n = 0.005, 400
    t = np.arange(n) * dt
    u = 1.5 * np.cos(2.0 * t)
    ref = rotpen.Plant(params, X0, 5).run(u, dt)
    start = dict(zip(rotpen.PARAM_NAMES, params.values))
    start.update(substeps=5, **dict(zip(["x0.theta", "x0.alpha", "x0.theta_dot", "x0.alpha_dot"], X0)))
    sig = np.array(list(zip(t, u)), dtype=[("time", float), ("V_m", float)])
    r = simulate_fmu(
        plant_fmu(fmus, version),
        fmi_type="CoSimulation",
        start_values=start,
        input=sig,
        step_size=dt,
        output_interval=dt,
        stop_time=n * dt,
        output=STATE,
    )
    got = np.column_stack([r[k] for k in STATE])
    assert got.shape == (n + 1, 4)
    np.testing.assert_allclose(got[0], X0)
    assert np.abs(got[1:] - ref).max() <= 1e-9


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_matches_the_adaptive_reference(fmus, version):
    dt, n, u = 0.002, 1000, 1.5
    ref = rotpen.integrate_adaptive(rotpen.Params.paper(), X0, np.arange(n + 1) * dt, u)
    start = {"V_m": u, **dict(zip(["x0.theta", "x0.alpha", "x0.theta_dot", "x0.alpha_dot"], X0))}
    r = simulate_fmu(
        plant_fmu(fmus, version),
        fmi_type="ModelExchange",
        start_values=start,
        solver="CVode",
        relative_tolerance=1e-10,
        output_interval=dt,
        stop_time=n * dt,
        output=STATE,
    )
    got = np.column_stack([r[k] for k in STATE])
    assert got.shape == ref.shape
    # CVode (BDF) at rtol 1e-10 accumulates ~1e-8 over 2 s of this fast, unstable plant.
    assert np.abs(got - ref).max() < 1e-6
    # fmpy's explicit Euler (its step is the output interval) converges at first order.
    errs = []
    for h in (4e-4, 2e-4):
        r = simulate_fmu(
            plant_fmu(fmus, version),
            fmi_type="ModelExchange",
            start_values=start,
            solver="Euler",
            output_interval=h,
            stop_time=0.2,
            output=STATE,
        )
        exact = rotpen.integrate_adaptive(rotpen.Params.paper(), X0, r["time"], u)
        errs.append(np.abs(np.column_stack([r[k] for k in STATE]) - exact).max())
    assert errs[1] < 0.6 * errs[0] and errs[1] < 1e-2


@pytest.mark.parametrize("version", VERSIONS)
def test_measurement_noise_is_seeded(fmus, unzipped, version):
    u = np.zeros(2000)

    def noise(seed):
        s = Slave(fmus, unzipped, version, **{"sensor.noise_std[1]": 0.01, "sensor.seed": seed, "x0.alpha": np.pi})
        out = s.run(u, 0.002, ["theta", "alpha", "state.theta", "state.alpha"])
        s.free()
        return out[:, 0] - out[:, 2], out[:, 1] - out[:, 3]

    a, a_alpha = noise(7)
    b, _ = noise(7)
    c, _ = noise(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert abs(a.std() - 0.01) < 0.001 and abs(a.mean()) < 0.001
    np.testing.assert_array_equal(a_alpha, 0.0)


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_noise_uses_time_events(fmus, version):
    start = {"sensor.noise_std[2]": 0.02, "noise_period": 0.01, "x0.alpha": np.pi}
    r = simulate_fmu(
        plant_fmu(fmus, version),
        fmi_type="ModelExchange",
        start_values=start,
        solver="CVode",
        output_interval=0.001,
        stop_time=0.1,
        output=["alpha", "state.alpha"],
        record_events=False,
    )
    d = r["alpha"] - r["state.alpha"]
    assert np.abs(d).max() > 0
    held = [np.unique(d[(r["time"] > k * 0.01 + 1e-9) & (r["time"] < (k + 1) * 0.01 - 1e-9)]) for k in range(9)]
    assert all(len(h) == 1 for h in held)  # constant between events
    assert len({float(h[0]) for h in held}) == 9  # a new sample at every event


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_state_round_trips_bit_exactly(fmus, unzipped, version):
    u = np.sin(np.arange(600) * 0.05)
    noise = {"sensor.noise_std[1]": 0.003, "sensor.noise_std[2]": 0.002}
    s = Slave(fmus, unzipped, version, **noise, substeps=2, **{"x0.alpha": 0.2})
    s.run(u[:200], 0.002)
    saved = s.fmu.getFMUState() if version == "3" else s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUState(saved)
    t_saved = s.t
    names = STATE + ["theta", "alpha"]
    first = s.run(u[200:], 0.002, names)
    # In memory...
    s.fmu.setFMUState(saved) if version == "3" else s.fmu.setFMUstate(saved)
    s.t = t_saved
    again = s.run(u[200:], 0.002, names)
    # ...and through bytes, into the same instance and into a fresh one.
    restored = s.fmu.deserializeFMUState(blob)
    s.fmu.setFMUState(restored) if version == "3" else s.fmu.setFMUstate(restored)
    s.t = t_saved
    third = s.run(u[200:], 0.002, names)
    other = Slave(fmus, unzipped, version, name="other")
    state = other.fmu.deserializeFMUState(blob)
    other.fmu.setFMUState(state) if version == "3" else other.fmu.setFMUstate(state)
    other.t = t_saved
    fourth = other.run(u[200:], 0.002, names)
    assert s.fmu.serializeFMUState(restored) == blob
    for f in (s, other):
        for st in (saved, restored) if f is s else (state,):
            f.fmu.freeFMUState(st) if version == "3" else f.fmu.freeFMUstate(st)
        f.free()
    for x in (again, third, fourth):
        assert x.tobytes() == first.tobytes()


@pytest.mark.parametrize("version", VERSIONS)
def test_many_instances_in_threads_match_one_instance(fmus, unzipped, version):
    n_inst, n = 12, 800

    def run(k):
        u = (1.0 + 0.1 * k) * np.sin(np.arange(n) * 0.01 * (k + 1))
        start = {"sensor.noise_std[1]": 0.001 * k, "sensor.seed": k, "x0.alpha": 0.05 * k}
        s = Slave(fmus, unzipped, version, name=f"p{k}", **start)
        out = s.run(u, 0.002, STATE + ["theta"])
        s.free()
        return out

    serial = [run(k) for k in range(n_inst)]
    with ThreadPoolExecutor(max_workers=6) as pool:
        parallel = list(pool.map(run, range(n_inst)))
    for a, b in zip(serial, parallel):
        assert a.tobytes() == b.tobytes()
    assert not np.array_equal(serial[1], serial[2])


@pytest.mark.parametrize("version", VERSIONS)
def test_plant_directional_derivatives_are_the_analytic_jacobians(fmus, unzipped, version):
    assert all(_dd_flags(plant_fmu(fmus, version)).values())
    rng = np.random.default_rng(int(version))
    x0 = rng.uniform([-1, -3, -5, -8], [1, 3, 5, 8])
    s = Slave(fmus, unzipped, version, **dict(zip(["x0.theta", "x0.alpha", "x0.theta_dot", "x0.alpha_dot"], x0)))
    try:
        s.set(V_m=1.5)
        a, b = rotpen.jacobians(rotpen.Params.paper(), x0, 1.5)
        der = [s.vr[f"der({n})"] for n in STATE]
        knowns = [s.vr[n] for n in STATE] + [s.vr["V_m"]]
        dd = s.fmu.getDirectionalDerivative
        for j, kn in enumerate(knowns):
            col = np.array(dd(der, [kn], [1.0]))
            np.testing.assert_allclose(col, (a[:, j] if j < 4 else b[:, 0]), rtol=1e-12, atol=1e-12)
        # a seed combination is the matching linear combination; outputs follow the states
        seed = rng.normal(size=5)
        np.testing.assert_allclose(dd(der, knowns, list(seed)), np.hstack([a, b]) @ seed, rtol=1e-12, atol=1e-12)
        out = dd([s.vr["theta"], s.vr["alpha"]], knowns, list(seed))
        np.testing.assert_allclose(out, seed[:2], rtol=1e-15)
    finally:
        s.free()


def _dd_flags(path):
    """providesDirectionalDerivative(s) of each interface, read from the XML itself."""
    import xml.etree.ElementTree as ET
    import zipfile

    root = ET.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
    flags = {}
    for tag in ("ModelExchange", "CoSimulation"):
        el = root.find(tag)
        if el is not None:
            v = el.get("providesDirectionalDerivative", el.get("providesDirectionalDerivatives"))
            flags[tag] = v == "true"
    return flags


def test_units_without_derivatives_say_so(fmus):
    for (unit, version), path in fmus.items():
        flags = _dd_flags(str(path))
        assert flags and all(f == (unit == "RotpenPlant") for f in flags.values()), (unit, version, flags)
