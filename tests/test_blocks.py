"""The blocks in Python (rotpen.blocks): a composed loop reproduces rotpen.run bit for bit,
blocks checkpoint and pickle, and rotpen.run takes a Python controller, estimator or plant."""

from __future__ import annotations

import math
import pickle
import sys
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import control
import numpy as np
import pytest
import rotpen
from rotpen import blocks, scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
from compose import compose  # noqa: E402 - the shipped example loop
from lqr_integral import table as lqr_table  # noqa: E402 - the shipped controller example

COLS = ["t", "theta", "alpha", "theta_dot", "alpha_dot", "u", "theta_ref", "theta_hat", "alpha_hat",
        "theta_dot_hat", "alpha_dot_hat", "y_theta", "y_alpha", "mode"]


@pytest.mark.parametrize("name", scenario.available())
def test_the_composed_loop_is_rotpen_run_bit_for_bit(name):
    rows = np.array(compose(name))
    r = rotpen.run(name)
    assert rows.shape[0] == r.data["t"].size
    for i, c in enumerate(COLS):
        if c == "mode" and not r.scenario["swing_up"]["enabled"]:
            continue
        np.testing.assert_array_equal(rows[:, i], r.data[c], err_msg=c)


def _tick_all(b, n=200):
    """A few ticks of every block of a composed loop (for checkpoint tests)."""
    out = []
    for _ in range(n):
        x = tuple(b.plant.state)
        y = b.sensor.measure(x)
        b.estimator.update(y, b.dt)
        xh = b.estimator.estimate
        b.swing_up.update_mode(xh)
        r = b.reference.step(xh, b.dt)[0]
        u = b.swing_up.output(xh, b.feedback.voltage(r, xh))
        b.plant.step(u, b.dt)
        b.estimator.set_input(u)
        out.append((*x, *y, *xh, u))
    return np.array(out)


@pytest.mark.parametrize("kind", ["linear", "nonlinear", "ekf"])
def test_blocks_checkpoint_and_pickle(kind):
    sc = scenario.load("swing-up-nl-observer")
    sc["estimator"]["kind"] = kind
    sc["sensor"]["noise_std"] = [1e-3, 1e-3]
    a = blocks.from_scenario(sc)
    _tick_all(a, 100)
    saved = {k: getattr(a, k).state for k in ("sensor", "estimator", "reference", "swing_up")}
    x = a.plant.state
    later = _tick_all(a, 100)
    # Restore by assigning the state back ...
    for k, s in saved.items():
        getattr(a, k).state = s
    a.plant.state = x
    np.testing.assert_array_equal(_tick_all(a, 100), later)
    # ... and through pickle (a copy continues exactly like the original).
    for k, s in saved.items():
        getattr(a, k).state = s
    a.plant.state = x
    copies = {k: pickle.loads(pickle.dumps(getattr(a, k))) for k in ("sensor", "estimator", "reference", "swing_up")}
    for k, c in copies.items():
        assert c.state == getattr(a, k).state, k
        setattr(a, k, c)
    np.testing.assert_array_equal(_tick_all(a, 100), later)


def test_blocks_take_the_scenario_fields_and_refuse_bad_ones():
    s = blocks.Sensor(noise_std=[0.01, 0.0], seed=3)
    assert s.config["noise_std"] == [0.01, 0.0] and s.config["seed"] == 3
    assert blocks.Sensor({"seed": 3}, noise_std=[0.01, 0.0]).measure((0, 0, 0, 0)) == s.measure((0, 0, 0, 0))
    with pytest.raises(rotpen.ConfigError, match="noise_std"):
        blocks.Sensor(noise_std=[-1.0, 0.0])
    with pytest.raises(ValueError, match="kind"):
        blocks.LinearObserver(rotpen.Params.paper(), kind="ekf")
    fb = blocks.StateFeedback(rotpen.Params.paper())
    np.testing.assert_allclose(fb.K, [-13.977, 293.84, -8.328, 31.379], rtol=2e-4)
    assert fb.v_max == 6.0 and blocks.StateFeedback(rotpen.Params.paper(), v_max=3.0).v_max == 3.0
    with pytest.raises(ValueError, match="x"):
        fb.voltage(0.0, (0.0, float("nan"), 0.0, 0.0))
    obs = blocks.NonlinearObserver(rotpen.Params.paper(), x0=[0.5] * 4)
    assert obs.estimate == (0.5, 0.5, 0.5, 0.5) and obs.L.shape == (4, 2)
    assert blocks.Ekf(rotpen.Params.paper()).P.shape == (4, 4)
    with pytest.raises(ValueError, match="state"):
        obs.state = [0.0] * 3




def _sat_k(k, v_max=6.0):
    def f(t, x, r):
        e = (r[0] - x[0], math.remainder(-x[1], 2 * math.pi), -x[2], -x[3])
        return max(-v_max, min(v_max, sum(ki * ei for ki, ei in zip(k, e))))
    return f


@pytest.mark.parametrize("name", ["tracking", "observer", "swing-up", "swing-up-nl-observer"])
def test_a_python_controller_equal_to_the_state_feedback_gives_the_same_run(name):
    ref = rotpen.run(name)
    mine = rotpen.run(name, controller=_sat_k(ref.gains["K"]))
    assert mine.gains["controller"] == "external"
    for c in ("theta", "alpha", "u", "theta_hat"):
        np.testing.assert_allclose(mine.data[c], ref.data[c], atol=1e-12, rtol=0, err_msg=c)
    assert mine.metrics["success"] and mine.metrics["waypoints_reached"] == ref.metrics["waypoints_reached"]


@pytest.mark.parametrize("form", ["continuous", "discrete"])
def test_an_lti_controller_fed_the_error(form):
    ref = rotpen.run("tracking")
    k = np.asarray(ref.gains["K"]).reshape(1, 4)
    sys_ = control.ss([], [], [], k)  # a static gain as an LTI system: u = K (r - x)
    if form == "discrete":
        sys_ = control.ss(np.zeros((1, 1)), np.zeros((1, 4)), np.zeros((1, 1)), k, dt=1e-3)
    mine = rotpen.run("tracking", controller=sys_)
    np.testing.assert_allclose(mine["u"], ref["u"], atol=1e-9)
    with pytest.raises(ValueError, match="control period"):
        rotpen.run("tracking", controller=control.ss(np.zeros((1, 1)), np.zeros((1, 4)), np.zeros((1, 1)), k, dt=0.01))
    with pytest.raises(ValueError, match="4 errors"):
        rotpen.run("tracking", controller=control.tf([1], [1, 1]))


def test_an_error_in_a_python_block_is_raised_as_itself_with_the_tick():
    class Boom(RuntimeError):
        pass

    def f(t, x, r):
        if t >= 0.25:
            raise Boom("no more")
        return 0.0

    with pytest.raises(Boom) as e:
        rotpen.run({"duration": 1.0}, controller=f)
    assert any("tick 250" in n and "t = 0.25" in n for n in getattr(e.value, "__notes__", []))
    with pytest.raises(ValueError, match="finite voltage"):
        rotpen.run({"duration": 0.1}, controller=lambda t, x, r: float("nan"))
    with pytest.raises(ValueError, match="number of volts"):
        rotpen.run({"duration": 0.1}, controller=lambda t, x, r: "1 V")


def test_a_python_estimator_stands_in_for_the_scenarios():
    ref = rotpen.run("observer")
    params = rotpen.Params.paper()
    mine = rotpen.run("observer", estimator=blocks.LinearObserver(params, scenario.load("observer")["estimator"]))
    for c in ("theta", "theta_hat", "alpha_hat", "u"):
        np.testing.assert_array_equal(mine[c], ref[c], err_msg=c)


class AnglesOnlyRig:
    """A stand-in for a real rig: only the encoder angles are known."""

    def __init__(self):
        self.p = rotpen.Plant(rotpen.Params.paper(), x0=[0.0, 0.05, 0.0, 0.0], substeps=2)

    def reset(self):
        self.p.reset()

    def step(self, u, dt):
        self.p.step(u, dt)

    @property
    def state(self):
        return tuple(self.p.state[:2])


def test_a_python_plant_with_only_its_angles():
    sc = scenario.load("observer")
    sc["duration"] = 8.0
    sc["sensor"]["noise_std"] = [0.0, 0.0]
    r = rotpen.run(sc, plant=AnglesOnlyRig())
    assert r.metrics["basis"] == "measured angles"
    assert np.all(np.isnan(r["theta_dot"])) and np.isfinite(r["theta"]).all()
    assert r.metrics["estimator_rms_after_1s"]["theta"] is None  # nothing is judged on the unknown truth
    assert r.metrics["upright_throughout"] and r.metrics["max_abs_alpha_deg"] < 5
    with pytest.raises(ValueError, match="full state"):
        rotpen.run({"duration": 0.1}, plant=AnglesOnlyRig())  # feedback = true needs the rates


def test_an_lqr_with_integral_action_against_the_papers_k():
    """Issue example (examples/lqr_integral.py, its table in the README): an LQR with integral
    action on the arm angle, designed with control.lqr on rotpen.linearize, run through
    rotpen.run(..., controller=...) beside the paper's K, with and without an input bias."""
    runs, text = lqr_table()
    m = {name: r.metrics for name, r in runs.items()}
    assert all(x["success"] and x["waypoints_reached"] == 4 for x in m.values()), text

    def final_error(run):
        last = run["t"] > run["t"][-1] - 0.5
        return np.degrees(np.max(np.abs(run["theta"] - run["theta_ref"])[last]))
    # The bias leaves the paper's K a steady arm error (it never settles within 2 %); the
    # integrator removes it.
    assert final_error(runs["paper K + 0.3 V"]) > 1.0 and m["paper K + 0.3 V"]["max_settling_time"] == np.inf
    assert final_error(runs["LQR+I + 0.3 V"]) < 0.05 and final_error(runs["LQR+I"]) < 0.05
    assert m["paper K"] == rotpen.run("tracking").metrics
    assert "| paper K | LQR+I | paper K + 0.3 V | LQR+I + 0.3 V" in text


def test_the_nonlinear_observer_feeds_a_python_controller_through_the_swing_up():
    ref = rotpen.run("swing-up-nl-observer")
    mine = rotpen.run("swing-up-nl-observer", controller=_sat_k(ref.gains["K"]))
    assert mine.metrics["caught"] and not mine.metrics["lost_after_catch"]
    np.testing.assert_allclose(mine["theta"], ref["theta"], atol=1e-9)


def test_the_sensor_noise_is_gaussian_with_its_standard_deviation():
    """An oracle independent of the core's generator: SciPy's normal distribution. The noise is
    seeded, so this test is deterministic; a sampler that misplaced its tails or wedges fails
    the Kolmogorov-Smirnov test and the tail counts at this size."""
    from scipy import stats

    std = [0.5, 2.0]
    s = blocks.Sensor(noise_std=std, seed=11)
    y = np.array([s.measure([0.0, 0.0, 0.0, 0.0]) for _ in range(100_000)])
    for k in range(2):
        z = y[:, k] / std[k]
        assert stats.kstest(z, "norm").pvalue > 1e-3, k
        for c in (2.0, 3.0):
            expected = 2 * stats.norm.sf(c) * len(z)
            assert abs(np.sum(np.abs(z) > c) - expected) < 5 * math.sqrt(expected), (k, c)
    # The two channels are independent of each other.
    assert abs(np.corrcoef(y[:, 0], y[:, 1])[0, 1]) < 5 / math.sqrt(len(y))


def test_a_tuple_state_gets_the_same_checks_as_a_list():
    """The tuple fast path of the blocks' hot calls checks what the general path checks."""
    s = blocks.Sensor()
    for bad, match in [((1e7, 0.0, 0.0, 0.0), "valid state range"), ((True, 0.0, 0.0, 0.0), "bool"),
                       ((math.nan, 0.0, 0.0, 0.0), "not finite"), ((0.0, 0.0, 0.0), "4 entries")]:
        for x in (bad, list(bad)):
            with pytest.raises(ValueError, match=match):
                s.measure(x)
    assert s.measure((0.1, 0.2, 0.0, 0.0)) == s.measure([0.1, 0.2, 0, 0]) == (0.1, 0.2)


# ---------------------------------------------------------------------------------------------
# The hooks' contract and the blocks' refusals (issue 25; issue 18 item 1).
# ---------------------------------------------------------------------------------------------


def test_a_controller_callable_gets_the_nearest_upright_in_r():
    """r = (theta_ref, alpha_up, 0, 0): alpha_up a whole number of turns, the upright nearest
    x's alpha, so r - x is the built-in law's wrapped alpha error."""
    seen = []

    def f(t, x, r):
        seen.append((x, r))
        return float(np.dot([-13.98, 293.8, -8.33, 31.38], np.subtract(r, x)))

    run = rotpen.run("swing-up", controller=f)
    assert run.metrics["success"]
    xs = np.array([s[0] for s in seen])
    rs = np.array([s[1] for s in seen])
    assert np.max(np.abs(xs[:, 1])) > 2 * math.pi  # turns away from 0 at some tick
    turns = rs[:, 1] / (2 * math.pi)
    np.testing.assert_array_equal(turns, np.round(turns))
    wrapped = np.array([math.remainder(-a, 2 * math.pi) for a in xs[:, 1]])
    np.testing.assert_allclose(rs[:, 1] - xs[:, 1], wrapped, atol=1e-12)
    assert np.all(np.abs(rs[:, 1] - xs[:, 1]) <= math.pi + 1e-12)
    assert np.all(rs[:, 2:] == 0.0) and all(type(v) is float for v in seen[0][1])


@pytest.mark.parametrize("value", [np.bool_(True), True, Fraction(1, 2), Decimal("0.5"), "1", b"1", 1j, None, [1.0],
                                   np.array([1.0])])
def test_a_controller_returning_a_non_real_is_refused_with_the_tick(value):
    def f(t, x, r):
        return 0.0 if t < 0.0045 else value

    with pytest.raises(ValueError, match=r"controller returned .* not a number of volts.*tick 5 \(t = 0\.005 s\)"):
        rotpen.run({"duration": 0.05}, controller=f)


def test_real_numbers_from_a_controller_are_taken():
    for value in (1, np.float64(0.5), np.int32(1), np.float32(0.25)):
        assert rotpen.run({"duration": 0.01}, controller=lambda t, x, r, v=value: v).metrics["error"] is None


class _Reports:
    """An estimator and plant that report a fixed value from tick 3 on (a healthy state before)."""

    def __init__(self, value):
        self.value, self.k = value, 0

    def reset(self):
        self.k = 0

    def update(self, y, dt):
        self.k += 1

    def set_input(self, u):
        pass

    def step(self, u, dt):
        self.k += 1

    @property
    def estimate(self):
        return self.value if self.k > 3 else (0.0, 0.0, 0.0, 0.0)

    state = estimate


BAD_STATES = [((1e300, 0.0, 0.0, 0.0), "valid state range"), ((0.0, 0.0, 1e5, 0.0), "valid state range"),
              ((True, 0.0, 0.0, 0.0), "bool"), ((np.bool_(True), 0.0, 0.0, 0.0), "bool"),
              ((math.nan, 0.0, 0.0, 0.0), "valid state range"), ((0.0, 0.0, math.inf, 0.0), "valid state range"),
              ((Fraction(1, 2), 0.0, 0.0, 0.0), "real number"), (("0", 0.0, 0.0, 0.0), "real number"),
              ((0.0, 0.0, 0.0), "4 entries"), (np.zeros(4, dtype=bool), "real numbers")]


@pytest.mark.parametrize("value,match", BAD_STATES)
def test_a_python_estimator_reporting_an_invalid_state_is_refused(value, match):
    sc = {"duration": 0.05, "estimator": {"kind": "linear"}, "controller": {"feedback": "estimate"}}
    with pytest.raises(ValueError, match=match) as e:
        rotpen.run(sc, estimator=_Reports(value))
    assert "estimator.estimate" in str(e.value) and "tick 3" in str(e.value)


@pytest.mark.parametrize("value,match", BAD_STATES)
def test_a_python_plant_reporting_an_invalid_state_is_refused(value, match):
    with pytest.raises(ValueError, match=match) as e:
        rotpen.run({"duration": 0.05}, plant=_Reports(value))
    assert "plant.state" in str(e.value) and "tick 3" in str(e.value)


@pytest.mark.parametrize("kind", ["linear", "nonlinear", "ekf"])
def test_a_refused_update_leaves_the_estimator_exactly_as_it_was(kind):
    est = blocks.ESTIMATORS[kind](rotpen.Params.paper())
    est.update((0.0, 0.01), 1e-3)
    est.set_input(1.0)
    est.update((0.001, 0.02), 1e-3)
    before, estimate = list(est.state), est.estimate
    gain = (est.P if kind == "ekf" else est.L).copy()
    for y, dt in [((0.0, 1e6), 1e-3), ((1e300, 0.0), 1e-3), ((0.0, 0.0), 0.0), ((0.0, 0.0), "1e-3"),
                  ((0.0, 0.0), 10.0), (("0", 0.0), 1e-3), ((True, 0.0), 1e-3)]:
        if kind == "linear" and dt == 10.0:
            continue  # discretized exactly: no RK4 limit
        with pytest.raises(ValueError, match=r"\by\b|dt|update"):
            est.update(y, dt)
        assert est.state == before and est.estimate == estimate, (y, dt)
        np.testing.assert_array_equal(est.P if kind == "ekf" else est.L, gain)


def test_the_nonlinear_observer_refuses_a_diverging_step_atomically():
    """The issue's case: the estimate became non-finite (or left the range) and the gain slots
    changed anyway."""
    o = blocks.NonlinearObserver(rotpen.Params.paper())
    o.update((0.0, 0.0), 1e-3)
    o.set_input(5.0)
    before = list(o.state)
    with pytest.raises(ValueError, match="left as it was"):
        o.update((0.0, 9e5), 1e-3)
    assert o.state == before and o.place_failures == 0


@pytest.mark.parametrize("name,bad,match", [
    ("reference", [-5.0, 0, 0, 0, 0], r"state\[0\].*index"), ("reference", [99.0, 0, 0, 0, 0], r"state\[0\]"),
    ("reference", [1.5, 0, 0, 0, 0], r"state\[0\]"), ("reference", [0, -5.0, 0, 0, 0], r"state\[1\].*held"),
    ("reference", [0, 0, 0, 0.5, 0], r"state\[3\].*finished"), ("reference", [0, 0, 0, 0, 1.0], r"state\[4\].*turns"),
    ("reference", [0, 0, 1e300, 0, 0], r"state\[2\]"), ("reference", [0, 0, math.nan, 0, 0], r"state\[2\]"),
    ("sensor", [0.0] * 8, "all zeros"), ("sensor", [0.5] + [1.0] * 7, r"state\[0\].*whole"),
    ("sensor", [2.0**32] + [1.0] * 7, r"state\[0\]"), ("sensor", [-1.0] + [1.0] * 7, r"state\[0\]"),
    ("swing_up", [0.5], "mode"), ("swing_up", [math.inf], "mode"),
    ("estimator", "failures=-1", r"state\[24\].*placement failures"),
    ("estimator", "failures=0.5", r"state\[24\]"), ("estimator", "x=1e300", r"state\[0\].*valid state range"),
    ("estimator", "x=nan", r"state\[0\]"), ("estimator", "flag=0.5", r"state\[4\]"),
    ("estimator", "gain=inf", r"state\[8\]"),
])
def test_an_assigned_or_unpickled_state_is_checked_field_by_field(name, bad, match):
    b = blocks.from_scenario("swing-up-nl-observer")
    block = getattr(b, name)
    if isinstance(bad, str):
        s = list(block.state)
        field, value = bad.split("=")
        s[{"failures": 24, "x": 0, "flag": 4, "gain": 8}[field]] = float(value)
        bad = s
    before = list(block.state)
    with pytest.raises(ValueError, match=match):
        block.state = bad
    assert list(block.state) == before
    # A tampered pickle is refused the same way.
    cls, args, _ = block.__reduce__()
    with pytest.raises(ValueError, match=match):
        cls(*args).__setstate__(bad)


def test_every_block_pickles_and_deep_copies_and_continues_bit_for_bit():
    """The README says every block pickles: Plant and Pulses included, so a whole
    from_scenario(...) does."""
    import copy

    a = blocks.from_scenario("swing-up-nl-observer")
    _tick_all(a, 50)
    for clone in (pickle.loads(pickle.dumps(a)), copy.deepcopy(a)):
        assert type(clone.plant) is rotpen.Plant and clone.plant.t == a.plant.t
        assert clone.pulses.pulses == a.pulses.pulses
        np.testing.assert_array_equal(_tick_all(clone, 50), _tick_all(copy.deepcopy(a), 50))
    p = blocks.Pulses([{"start": 0.1, "duration": 0.02, "amplitude": 1.0}])
    q = pickle.loads(pickle.dumps(p))
    assert q.pulses == p.pulses and q.voltage(0.11, 1e-3) == 1.0 and q.voltage(0.2, 1e-3) == 0.0
    plant = rotpen.Plant(rotpen.Params.paper(), x0=[0.0, 0.1, 0.0, 0.0], substeps=3, saturate=True)
    plant.step(2.0, 1e-3)
    c = pickle.loads(pickle.dumps(plant))
    assert (c.t, c.substeps, c.saturate, list(c.state)) == (plant.t, 3, True, list(plant.state))
    assert c.step(9.0, 1e-3) == plant.step(9.0, 1e-3)  # saturated alike
    c.reset()
    assert list(c.state) == [0.0, 0.1, 0.0, 0.0] and c.t == 0.0
    for bad, match in [([0.0, 0.0, 0.0, 0.0, -1.0], r"state\[4\].*time"),
                       ([0.0, 2e6, 0.0, 0.0, 0.0], "valid state range"), ([0.0] * 4, "5 entries")]:
        with pytest.raises(ValueError, match=match):
            c.__setstate__(bad)


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, "1e-3", True])
def test_pulses_refuse_a_control_period_that_is_not_positive(dt):
    with pytest.raises(ValueError, match="dt"):
        blocks.Pulses([{"start": 0.0, "duration": 1.0, "amplitude": 1.0}]).voltage(0.0, dt)


def test_blocks_take_the_deg_fields_that_scenarios_take():
    """Every field in rad of a block's table may be given as NAME_deg, converted as a scenario
    file's are (the same radians, bit for bit)."""
    tables = {"sensor": blocks.Sensor, "reference": blocks.ReferenceGenerator,
              "swing_up": lambda **f: blocks.SwingUp(rotpen.Params.paper(), **f)}
    values = {"noise_std": [0.5, 0.25], "quantization": 0.1, "waypoints": [30.0, -60.0], "position_tol": 2.0,
              "alpha_tol": 2.5, "catch_angle": 12.0, "release_angle": 25.0}
    tried = 0
    for entry in scenario.LOOP_SCHEMA:
        table, _, field = entry["path"].partition(".")
        if entry["unit"] != "rad" or table not in tables or "." in field:
            continue
        deg = values[field]
        via_scenario = scenario.load({table: {f"{field}_deg": deg}})[table][field]
        block = tables[table](**{f"{field}_deg": deg})
        assert block.config[field] == via_scenario, field
        with pytest.raises(ValueError, match=f"{field}_deg|not both"):
            tables[table](**{f"{field}_deg": "30"})
        with pytest.raises(ValueError, match="not both"):
            tables[table](**{f"{field}_deg": deg, field: via_scenario})
        tried += 1
    assert tried >= 7


@pytest.mark.parametrize("call,match", [
    (lambda b: b.reference.step((0, 0, 0, 0), "0.001"), "dt must be a real number"),
    (lambda b: b.reference.reset("0"), "theta_ref0 must be a real number"),
    (lambda b: b.reference.reset(1e300), "theta_ref0 = 1e300"),
    (lambda b: b.reference.reset_near(b"1"), "theta must be a real number"),
    (lambda b: b.feedback.voltage("0", (0, 0, 0, 0)), "theta_ref must be a real number"),
    (lambda b: b.feedback.raw(1e7, (0, 0, 0, 0)), "theta_ref = 1e7"),
    (lambda b: b.swing_up.output((0, 0, 0, 0), "1"), "v_balance must be a real number"),
    (lambda b: b.estimator.set_input(True), "u must be a real number"),
    (lambda b: b.estimator.set_input(math.inf), "u must be finite"),
    (lambda b: blocks.SwingUp(rotpen.Params.paper(), balance_v_max="6"), "balance_v_max must be a real number"),
])
def test_a_wrong_argument_is_a_value_error_naming_it(call, match):
    b = blocks.from_scenario("swing-up-nl-observer")
    with pytest.raises(ValueError, match=match):
        call(b)


def test_the_custom_blocks_guide_runs_top_to_bottom():
    """docs/guide/custom-blocks.md: every Python block, in order, in one namespace."""
    import re

    page = Path(__file__).resolve().parents[1] / "docs" / "guide" / "custom-blocks.md"
    code = "\n".join(re.findall(r"```python\n(.*?)```", page.read_text(), re.S))
    assert "my_controller" in code
    exec(compile(code, str(page), "exec"), {})


def test_the_blocks_count_ticks_as_the_loop_does():
    # duration / dt = 2.5: the core rounds half away from zero (3 ticks); Python's round gave 2.
    sc = rotpen.scenario.load("observer")
    sc["duration"] = 2.5 * sc["dt"]
    assert rotpen.blocks.from_scenario(sc).steps == 3 == len(rotpen.run(sc).data["t"])
