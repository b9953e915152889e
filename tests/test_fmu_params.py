"""`rotpen fmu build --params`: the FMUs start at a fitted parameter set (the model description
states it and the library starts every instance there), and bad files are refused in one line."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
import rotpen
import rotpen.fmu
from rotpen import Params

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.fmi3 import FMU3Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

FITTED = Params.paper().replace(m_p=0.14, J_p=0.0015, B_r=0.0019, Fc_r=0.002, Fc_p=1e-4)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    base = tmp_path_factory.mktemp("fitted")
    (base / "params.toml").write_text(FITTED.to_toml())
    out = base / "out"
    assert rotpen.fmu.main(["build", "--out", str(out), "--unit", "RotpenPlant", "--unit", "RotpenClosedLoop",
                            "--params", str(base / "params.toml")]) == 0
    return out


def _slave(path, version, tmp_path):
    md = read_model_description(str(path))
    cls = FMU2Slave if version == "2" else FMU3Slave
    f = cls(guid=md.guid, unzipDirectory=extract(str(path), unzipdir=str(tmp_path / f"u{version}")),
            modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fitted")
    f.instantiate()
    return md, f


@pytest.mark.parametrize("version", ["2", "3"])
def test_the_fmus_start_at_the_fitted_parameters(built, version, tmp_path):
    for unit in ("RotpenPlant", "RotpenClosedLoop"):
        path = built / f"fmi{version}" / f"{unit}.fmu"
        assert validate_fmu(str(path)) == [], unit
        starts = {v.name: v.start for v in read_model_description(str(path)).modelVariables}
        for name in rotpen.PARAM_NAMES:
            assert float(starts[name]) == FITTED[name], (unit, name)
        with zipfile.ZipFile(path) as z:
            assert "resources/start_values.txt" in z.namelist()
    # The library starts there without the importer setting anything, and simulates that rig.
    md, f = _slave(built / f"fmi{version}" / "RotpenPlant.fmu", version, tmp_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    get = f.getReal if version == "2" else f.getFloat64
    set_ = f.setReal if version == "2" else f.setFloat64
    if version == "2":
        f.setupExperiment(startTime=0.0)
    set_([vr["x0.alpha"]], [0.3])
    f.enterInitializationMode() if version == "2" else f.enterInitializationMode(startTime=0.0)
    f.exitInitializationMode()
    assert get([vr[n] for n in rotpen.PARAM_NAMES]) == list(FITTED.values)
    states = [vr[f"state.{n}"] for n in ("theta", "alpha", "theta_dot", "alpha_dot")]
    t = 0.0
    for _ in range(300):
        set_([vr["V_m"]], [1.0])
        f.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
        t += 1e-3
    got = np.array(get(states))
    want = rotpen.Plant(FITTED, [0, 0.3, 0, 0], substeps=2).run(np.ones(300), 1e-3)[-1]
    paper = rotpen.Plant(Params.paper(), [0, 0.3, 0, 0], substeps=2).run(np.ones(300), 1e-3)[-1]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.max(np.abs(got - paper)) > 1e-3
    # A reset returns to the fitted start values, not the table's.
    f.reset()
    if version == "2":
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
    else:
        f.enterInitializationMode(startTime=0.0)
    assert get([vr["m_p"], vr["Fc_r"]]) == [FITTED.m_p, FITTED.Fc_r]
    f.exitInitializationMode()
    f.terminate()
    f.freeInstance()


def test_a_preset_name_and_bad_files_are_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "out"
    bad = tmp_path / "bad.toml"
    for text, says in [(None, "cannot read it"), ("m_p = ", "not valid TOML"),
                       ("mass = 1.0", "unknown parameter(s) ['mass']"), ("m_p = -1.0", "m_p")]:
        if text is not None:
            bad.write_text(text)
        path = bad if text is not None else tmp_path / "missing.toml"
        assert rotpen.fmu.main(["build", "--out", str(out), "--unit", "RotpenPlant", "--params", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("rotpen fmu: error: params file") and says in err and err.count("\n") == 1, err
    assert rotpen.fmu.main(["build", "--out", str(out), "--unit", "RotpenPlant", "--version", "3",
                            "--params", "qube_servo2"]) == 0
    md = read_model_description(str(out / "fmi3" / "RotpenPlant.fmu"))
    assert float(next(v.start for v in md.modelVariables if v.name == "K_g")) == 1.0
    with pytest.raises(ValueError, match="params must be a rotpen.Params"):
        rotpen.fmu.build(out, ["RotpenPlant"], params={"m_p": 0.1}, quiet=True)
