"""System identification: df/dp, the fit on synthetic experiments, identifiability, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rotpen
from reference_model import f_numpy
from rotpen import Experiment, IdentifiabilityError, Params, excitation, identify
from rotpen.identify import simulate

# The rig the synthetic experiments come from: not a preset (inertias and damping off by tens
# of percent), and the fit starts from the paper's set.
TRUE = Params.paper().replace(J_p=0.0012 * 1.3, B_p=0.0005 * 0.7, B_r=0.0015 * 1.25, J_r=0.0020 * 0.8)
FREE = ["J_p", "B_p", "B_r", "J_r"]
RIG = {"counts_per_rev": 4096, "noise_std": 3e-4, "delay": 0.0015}


def _rig_experiments():
    # 500 Hz, a 4096-count encoder, noise and a 1.5 ms delay; the plant integrates 8 substeps
    # of the shifted-stage RK4 per sample where the fit takes plain RK4 steps of 1 ms.
    chirp = excitation.chirp(6.0, 0.002, 2.5, 0.2, 4.0, theta_range=1.5).simulate(
        TRUE, x0=(0, math.pi, 0, 0), seed=1, name="chirp", **RIG)
    swing = excitation.free_swing(6.0, 0.002).simulate(TRUE, x0=(0, 0.7, 0, 0), seed=2, name="swing", **RIG)
    return chirp, swing


@pytest.fixture(scope="module")
def fit():
    return identify(list(_rig_experiments()), Params.paper(), FREE)


# -- df/dp ---------------------------------------------------------------------------------------


def test_param_jacobian_matches_differences_of_the_independent_model():
    rng = np.random.default_rng(5)
    base = Params.table1().replace(B_p=0.002, m_p=0.2, Fc_r=0.004, Fc_p=2e-4)
    for _ in range(20):
        x = rng.uniform([-2, -4, -10, -20], [2, 4, 10, 20])
        u = rng.uniform(-6, 6)
        jp = rotpen._core.param_jacobian(base, x, u)
        for j, name in enumerate(rotpen.PARAM_NAMES):
            v = base[name]
            h = 1e-6 * v
            lo, hi = base.replace(**{name: v - h}), base.replace(**{name: v + h})
            fd = (f_numpy(hi, x, u) - f_numpy(lo, x, u)) / (hi[name] - lo[name])
            scale = np.abs(f_numpy(base, x, u)) / v + np.abs(fd)
            assert np.all(np.abs(jp[:, j] - fd) <= 1e-5 * scale + 1e-12), (name, jp[:, j], fd)
    j = rotpen._core.param_jacobian(base, [0, 0.3, 1, 2], 1.0)
    assert np.all(j[:, rotpen.PARAM_NAMES.index("m_r")] == 0)
    assert np.all(j[:, rotpen.PARAM_NAMES.index("V_max")] == 0)


def test_sensitivities_of_a_simulation_match_differences():
    p = Params.paper()
    t = 0.002 * np.arange(300)
    u = 2.0 * np.sin(3 * t)
    x0 = [0.0, 2.8, 0.0, 0.5]
    x, s = rotpen._core.simulate_sensitivities(p, ["J_p", "B_r"], x0, t, u, 0.001)
    assert x.shape == (300, 4) and s.shape == (300, 4, 6)
    for col, name in ((4, "J_p"), (5, "B_r")):
        h = 1e-6 * p[name]
        xp, _ = rotpen._core.simulate_sensitivities(p.replace(**{name: p[name] + h}), [], x0, t, u, 0.001)
        xm, _ = rotpen._core.simulate_sensitivities(p.replace(**{name: p[name] - h}), [], x0, t, u, 0.001)
        fd = (xp - xm) / (2 * h)
        assert np.max(np.abs(s[:, :, col] - fd)) <= 1e-5 * np.max(np.abs(fd))


# -- the fit ------------------------------------------------------------------------------------


def test_recovers_the_rig_within_two_percent_and_three_sigma(fit):
    for name in FREE:
        got, want, se = fit.values[name], TRUE[name], fit.stderr[name]
        assert abs(got - want) <= 0.02 * want, (name, got, want)
        assert abs(got - want) <= 3 * se, (name, got, want, se)
        assert 0 < se < 0.02 * want
    # Started from the paper's set: each was off by 20-30 %.
    assert all(abs(Params.paper()[n] - TRUE[n]) >= 0.19 * TRUE[n] for n in FREE)
    assert fit.params.m_p == TRUE.m_p and fit.params.k_t == TRUE.k_t
    assert fit.correlation.shape == (4, 4) and np.allclose(np.diag(fit.correlation), 1.0)
    for chans in fit.nrmse.values():
        assert all(v < 0.05 for v in chans.values())
    assert set(fit.residuals) == {"chirp", "swing"}


def test_predicts_a_held_out_experiment_with_a_different_input(fit):
    prbs = excitation.prbs(4.0, 0.002, 2.0, 0.08, seed=7).simulate(TRUE, x0=(0, math.pi, 0, 0), seed=3, **RIG)
    for params, bound in ((fit.params, 0.03), (Params.paper(), None)):
        sim = simulate(params, prbs, [0, math.pi, 0, 0])
        nrmse = {ch: np.linalg.norm(sim[ch] - prbs.y[ch]) / np.linalg.norm(prbs.y[ch] - prbs.y[ch].mean())
                 for ch in prbs.channels}
        if bound is not None:
            assert max(nrmse.values()) < bound, nrmse
        else:
            # The starting set predicts it clearly worse: the test can fail.
            assert max(nrmse.values()) > 0.1, nrmse


def test_report_and_files(fit, tmp_path):
    paths = fit.write(tmp_path)
    names = {p.name for p in paths}
    assert {"params.toml", "report.md", "fit_chirp.png", "fit_swing.png"} <= names
    back = Params.from_file(tmp_path / "params.toml")
    assert back == fit.params
    assert rotpen.scenario.params_of(str(tmp_path / "params.toml")) == fit.params
    text = (tmp_path / "report.md").read_text()
    assert "J_p" in text and "NRMSE" in text and "br_eff" in text and "nan" not in text


def test_given_initial_state_and_single_shooting():
    chirp, _ = _rig_experiments()
    short = chirp.window(0.0, 3.0)
    # Everything but B_r known: one long simulation from the given state fits it.
    f = identify([short], TRUE.replace(B_r=0.0015), ["B_r"], x0=[[0, math.pi, 0, 0]], segment=None)
    assert np.allclose(f.x0["chirp"], [0, math.pi, 0, 0])
    assert abs(f.values["B_r"] - TRUE.B_r) <= 0.03 * TRUE.B_r


def test_recovers_coulomb_friction_next_to_viscous_damping():
    # A rig with Coulomb friction on both joints: the fit tells it from the viscous damping
    # (friction's torque keeps its size as the motion slows, damping's shrinks with it).
    rig = TRUE.replace(Fc_r=0.003, Fc_p=1.5e-4)
    chirp = excitation.chirp(6.0, 0.002, 2.5, 0.2, 4.0, theta_range=1.5).simulate(
        rig, x0=(0, math.pi, 0, 0), seed=1, name="chirp", **RIG)
    swing = excitation.free_swing(6.0, 0.002).simulate(rig, x0=(0, 0.7, 0, 0), seed=2, name="swing", **RIG)
    free = ["Fc_r", "Fc_p", "B_r", "B_p"]
    # Starting 30-40 % off, from a nonzero guess (the fit scales each value).
    start = rig.replace(Fc_r=0.002, Fc_p=1e-4, B_r=0.0015, B_p=0.0005)
    f = identify([chirp, swing], start, free)
    for name in free:
        got, want, se = f.values[name], rig[name], f.stderr[name]
        assert abs(got - want) <= 0.03 * want, (name, got, want, se)
        assert abs(got - want) <= 3 * se, (name, got, want, se)
    assert "fc_r" in f.constants and "Fc_r" in f.report()
    # The frictionless model cannot fit the same logs as well.
    plain = identify([chirp, swing], start.replace(Fc_r=0.0, Fc_p=0.0), ["B_r", "B_p"])
    worst = max(v for chans in f.nrmse.values() for v in chans.values())
    assert max(v for chans in plain.nrmse.values() for v in chans.values()) > 1.5 * worst


def test_friction_is_fitted_from_a_nonzero_start():
    chirp, _ = _rig_experiments()
    with pytest.raises(ValueError, match="Fc_r starts at Fc_r = 0; give a nonzero starting value"):
        identify([chirp], Params.paper(), ["Fc_r"])


# -- identifiability ----------------------------------------------------------------------------


@pytest.mark.parametrize("free, named", [
    (["k_m", "B_r"], ["k_m", "B_r", "br_eff"]),
    (["k_t", "R_m", "J_p"], ["k_t", "R_m", "kv"]),
    (["m_r", "J_p"], ["m_r"]),
    (["eta_m", "eta_g"], ["eta_m", "eta_g"]),
])
def test_a_structurally_unidentifiable_set_is_named(free, named):
    chirp, _ = _rig_experiments()
    with pytest.raises(IdentifiabilityError) as err:
        identify([chirp], Params.paper(), free)
    msg = str(err.value)
    for n in named:
        assert n in msg, msg
    if "J_p" in free:
        # The identifiable one is not blamed.
        assert all("J_p" not in line for line in msg.splitlines()[1:-1]), msg


def test_data_that_cannot_separate_is_named_and_groups_fit_the_combination():
    _, swing = _rig_experiments()
    # With u = 0, k_t acts only through the back-EMF damping, which B_r adds to.
    with pytest.raises(IdentifiabilityError) as err:
        identify([swing.window(0, 3)], Params.paper(), ["k_t", "B_r"])
    assert "k_t" in str(err.value) and "B_r" in str(err.value)
    chirp, _ = _rig_experiments()
    f = identify([chirp.window(0, 3)], TRUE.replace(B_r=0.001, k_m=0.007), ["k_m", "B_r"], groups=True)
    assert f.free == ["br_eff"] and f.dropped == [["k_m", "B_r"]]
    want = rotpen._core.model_constants(TRUE)["br_eff"]
    assert abs(f.values["br_eff"] - want) <= 0.03 * want
    assert abs(f.constants["br_eff"][0] - want) <= 0.03 * want


def test_kv_group_keeps_the_back_emf_term():
    base = Params.paper()
    f = identify([_rig_experiments()[0].window(0, 2)], base, ["kv"], max_nfev=3)
    k0, k1 = rotpen._core.model_constants(base), rotpen._core.model_constants(f.params)
    assert math.isclose(k1["br_eff"] - f.params.B_r, k0["br_eff"] - base.B_r, rel_tol=1e-9)


# -- bad input ----------------------------------------------------------------------------------


def _cols(n=50):
    t = 0.002 * np.arange(n)
    return {"time": t, "V": np.zeros(n), "arm": np.zeros(n), "pend": np.full(n, math.pi)}


def test_bad_columns_and_time_stamps_are_named():
    c = _cols()
    with pytest.raises(ValueError, match="column 'volts' is missing"):
        Experiment.from_frame(c, t="time", u="volts", theta="arm", alpha="pend")
    bad = dict(c, time=c["time"].copy())
    bad["time"][10] = bad["time"][9]
    with pytest.raises(ValueError, match=r"'time' must be strictly increasing: t\[10\] .* repeats"):
        Experiment.from_frame(bad, t="time", u="V", theta="arm", alpha="pend")
    bad["time"][10] = bad["time"][9] - 1e-3
    with pytest.raises(ValueError, match="goes back"):
        Experiment.from_frame(bad, t="time", u="V", theta="arm", alpha="pend")
    nan = dict(c, pend=c["pend"].copy())
    nan["pend"][3] = np.nan
    with pytest.raises(ValueError, match="column 'pend': row 3"):
        Experiment.from_frame(nan, t="time", u="V", theta="arm", alpha="pend")
    with pytest.raises(ValueError, match="no angle measured"):
        Experiment.from_frame(c, t="time", u="V", theta=None, alpha=None)
    with pytest.raises(ValueError, match="at least 3"):
        Experiment(c["time"][:2], c["V"][:2], c["arm"][:2])
    with pytest.raises(ValueError, match="counts_per_rev"):
        Experiment(c["time"], c["V"], c["arm"], counts_per_rev=2048.0)
    with pytest.raises(ValueError, match="alpha_zero"):
        Experiment.from_frame(c, t="time", u="V", theta="arm", alpha="pend", alpha_zero="down")


def test_bad_fit_arguments_are_named():
    c = _cols()
    e = Experiment.from_frame(c, t="time", u="V", theta="arm", alpha="pend")
    with pytest.raises(ValueError, match="'J_q' is not a parameter"):
        identify([e], free=["J_q"])
    with pytest.raises(ValueError, match="free must be a list"):
        identify([e], free="J_p")
    hot = Experiment(c["time"], np.full(50, 7.5), c["arm"], c["pend"], name="hot")
    with pytest.raises(ValueError, match=r"experiment 'hot': the voltage u reaches 7.5 V .* V_max = 6 V"):
        identify([hot], free=["J_p"])
    with pytest.raises(ValueError, match="shorter than a control period"):
        identify([e], free=["J_p"], control_period=1.0)
    with pytest.raises(ValueError, match="shorter than a control period"):
        e.window(0.0, 0.003)
    with pytest.raises(ValueError, match=r"experiments\[0\] must be a rotpen.Experiment"):
        identify(["x.csv"], free=["J_p"])
    with pytest.raises(ValueError, match="x0: give one initial state per experiment"):
        identify([e], free=["J_p"], x0=[])


def test_conventions_of_real_rigs(tmp_path):
    # A log in degrees, alpha zero hanging down and counted the other way, columns renamed.
    t = 0.002 * np.arange(20)
    path = tmp_path / "rig.csv"
    path.write_text("# logged on the rig\ntime,V,arm,pend\n"
                    + "".join(f"{float(ti)!r},0.5,10.0,-5.0\n" for ti in t))
    e = Experiment.from_csv(path, t="time", u="V", theta="arm", alpha="pend", degrees=True,
                            alpha_zero="hanging", alpha_sign=-1)
    assert e.name == "rig"
    assert np.allclose(e.y["theta"], math.radians(10.0))
    assert np.allclose(e.y["alpha"], math.pi + math.radians(5.0))
    theta_only = Experiment.from_csv(path, t="time", u="V", theta="arm", alpha=None)
    assert theta_only.channels == ("theta",)


def test_a_run_csv_is_an_experiment(tmp_path):
    run = rotpen.run("swing-up")
    paths = run.write(tmp_path)
    csv_path = next(p for p in paths if p.suffix == ".csv")
    e = Experiment.from_csv(csv_path)
    assert e.t.size == run["t"].size and np.allclose(e.y["alpha"], run["alpha"])
    x0 = [run["theta"][0], run["alpha"][0], run["theta_dot"][0], run["alpha_dot"][0]]
    # The loop records the state at each tick before the tick's voltage acts, so the model
    # replays its own run from the recorded voltage.
    sim = simulate(run.params, e.window(0, 2.0), x0, max_step=run.scenario["dt"] / 4)
    assert np.max(np.abs(sim["alpha"] - e.window(0, 2.0).y["alpha"])) < 1e-3


# -- excitation ---------------------------------------------------------------------------------


def test_excitations_respect_the_limit_and_write_csv(tmp_path):
    for exc in (excitation.chirp(2.0), excitation.prbs(2.0), excitation.multisine(2.0), excitation.steps(),
                excitation.free_swing(2.0)):
        assert np.max(np.abs(exc.u)) <= exc.v_max
        path = exc.write_csv(tmp_path / f"{exc.name}.csv")
        lines = path.read_text().splitlines()
        assert lines[0] == "t,u" and len(lines) == exc.t.size + 1
    with pytest.raises(ValueError, match="amplitude = 7 V is beyond the motor's limit V_max = 6 V"):
        excitation.chirp(2.0, amplitude=7.0)
    with pytest.raises(ValueError, match="Nyquist"):
        excitation.chirp(2.0, dt=0.1, f1=6.0)


def test_weak_theta_feedback_keeps_the_arm_in_range():
    free = excitation.steps((3.0, 3.0, 3.0), hold=1.0).simulate(Params.paper(), counts_per_rev=None)
    held = excitation.steps((3.0, 3.0, 3.0), hold=1.0, theta_range=1.0).simulate(Params.paper(), counts_per_rev=None)
    assert np.max(np.abs(free.y["theta"])) > 5.0
    assert np.max(np.abs(held.y["theta"])) < 1.0
    assert np.max(np.abs(held.u)) <= 6.0


def test_qube_servo2_preset_is_a_preset_name():
    q = Params.qube_servo2()
    assert (q.m_p, q.L_p, q.m_r, q.L_r, q.R_m, q.k_t, q.K_g) == (0.024, 0.129, 0.095, 0.085, 8.4, 0.042, 1.0)
    assert Params.preset("qube_servo2") == q
    assert rotpen.scenario.params_of({"preset": "qube_servo2", "B_p": 1e-5}) == q.replace(B_p=1e-5)
    assert repr(q) == "Params.qube_servo2()"
    with pytest.raises(ValueError, match="preset must be one of"):
        Params.preset("qube")


def test_the_guide_python_runs_as_written(tmp_path):
    """Every Python block of docs/guide/identification.md, in order in one process."""
    import re
    import subprocess
    import sys
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "guide" / "identification.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 5
    proc = subprocess.run([sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "fit" / "params.toml").is_file()


def test_cli_identify_writes_a_params_file_and_refuses_in_one_line(tmp_path, capsys):
    from rotpen import cli

    chirp, swing = _rig_experiments()
    logs = [chirp.window(0, 3).write_csv(tmp_path / "chirp.csv"), swing.window(0, 3).write_csv(tmp_path / "swing.csv")]
    start = tmp_path / "start.toml"
    # Start from the rig's set except the two fitted (a params file with a preset and values).
    start.write_text(f'preset = "paper"\nJ_r = {TRUE.J_r!r}\nB_p = {TRUE.B_p!r}\nJ_p = 0.0012\n')
    out = tmp_path / "fit"
    code = cli.main(["identify", *map(str, logs), "--free", "J_p,B_r", "--params", str(start), "--counts", "4096",
                     "--delay", "0.0015", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    fitted = Params.from_file(out / "params.toml")
    assert abs(fitted.J_p / TRUE.J_p - 1) < 0.02 and abs(fitted.B_r / TRUE.B_r - 1) < 0.02
    assert {"report.md", "fit_chirp.png", "fit_swing.png"} <= {p.name for p in out.iterdir()}
    capsys.readouterr()
    for argv, words in ((["--free", "J_q"], ["'J_q' is not a parameter"]),
                        (["--free", "k_m,B_r"], ["k_m, B_r cannot be told apart", "--groups"]),
                        (["--columns", "u=volts"], ["column 'volts' is missing"]),
                        (["--window", "1:x"], ["--window takes T0:T1"])):
        assert cli.main(["identify", str(logs[0]), "--out", str(tmp_path / "x"), *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and all(w in err for w in words), err
