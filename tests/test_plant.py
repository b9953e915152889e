"""The stateful Plant: stepping, running, resetting and bad input."""

import numpy as np
import pytest
import rotpen

P = rotpen.Params.paper()


def test_step_and_run_agree_and_time_advances():
    a = rotpen.Plant(P, [0, 0.1, 0, 0], substeps=2)
    b = rotpen.Plant(P, [0, 0.1, 0, 0], substeps=2)
    u = np.sin(np.arange(200) * 0.05)
    traj = a.run(u, 1e-3)
    assert traj.shape == (200, 4)
    for k, uk in enumerate(u):
        assert b.step(uk, 1e-3) == tuple(traj[k])
    assert a.t == pytest.approx(0.2) and b.t == pytest.approx(0.2)
    np.testing.assert_array_equal(a.state, traj[-1])


def test_run_accepts_lists_and_reset():
    p = rotpen.Plant(P, np.array([0.0, 0.2, 0.0, 0.0]))
    first = p.run([0.0, 1.0, 2.0], 1e-3)
    p.reset()
    assert p.t == 0 and p.state[1] == 0.2
    np.testing.assert_array_equal(p.run([0.0, 1.0, 2.0], 1e-3), first)
    p.reset([0, 0, 0, 0])
    np.testing.assert_array_equal(p.state, np.zeros(4))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(x0=[0, 0, 0]), "x0"),
        (dict(x0=[0, float("nan"), 0, 0]), "x0"),
        (dict(x0=np.zeros((2, 2))), "x0"),
        (dict(substeps=0), "substeps"),
        (dict(substeps=1.5), "substeps"),
        (dict(substeps="2"), "substeps"),
        (dict(substeps=2**64), "substeps"),
        (dict(substeps=True), "substeps"),
        (dict(substeps=10_001), "substeps"),
        (dict(saturate="no"), "saturate"),
        (dict(saturate=1), "saturate"),
        (dict(x0=[0, 0, 1e200, 0]), r"x0\[2\].*valid state range"),
        (dict(x0=[0, 1e7, 0, 0]), r"x0\[1\]"),
        (dict(x0=np.array([0, 0, 0, 1j])), "x0"),
        (dict(x0=b"\x00\x00\x00\x00"), "x0"),
        (dict(x0=["0", "0", "0", "0"]), r"x0\[0\]"),
        (dict(x0=[True, False, False, False]), r"x0\[0\]"),
    ],
)
def test_bad_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        rotpen.Plant(P, **kwargs)


def test_bad_steps_lose_nothing():
    p = rotpen.Plant(P, [0, 0.1, 0, 0])
    before = p.state.copy()
    for u, dt, match in [(0.0, 0.0, "dt"), (0.0, -1e-3, "dt"), (float("nan"), 1e-3, "u"),
                         (0.0, float("inf"), "dt")]:
        with pytest.raises(ValueError, match=match):
            p.step(u, dt)
    with pytest.raises(ValueError, match="u"):
        p.run([0.0, float("nan")], 1e-3)
    with pytest.raises(ValueError, match="u"):
        p.run(np.zeros((3, 2)), 1e-3)
    np.testing.assert_array_equal(p.state, before)
    assert p.t == 0


def test_bad_params_argument():
    with pytest.raises(ValueError, match="params"):
        rotpen.Plant([1.0, 2.0])
    with pytest.raises(ValueError, match="params"):
        rotpen.derivatives("nope", np.zeros(4), 0.0)
    with pytest.raises(ValueError, match="x"):
        rotpen.derivatives(P, np.zeros(5), 0.0)


def test_help_states_the_state_order_units_and_options():
    doc = rotpen.Plant.__doc__
    for phrase in ("[theta, alpha, theta_dot, alpha_dot]", "rad/s", "alpha = 0 upright", "x0", "substeps",
                   "not clamped", "saturate", "h_max"):
        assert phrase in doc, phrase
    assert "saturate=False" in (rotpen.Plant.__text_signature__ or "")


def test_saturate_clamps_the_input_to_v_max():
    u = np.array([100.0, -100.0, 3.0] * 10)
    clamped = np.clip(u, -P.V_max, P.V_max)
    sat = rotpen.Plant(P, [0, 0.1, 0, 0], saturate=True)
    assert sat.saturate and not rotpen.Plant(P).saturate
    np.testing.assert_array_equal(sat.run(u, 1e-3), rotpen.Plant(P, [0, 0.1, 0, 0]).run(clamped, 1e-3))
    sat.reset()
    assert sat.step(100.0, 1e-3) == rotpen.Plant(P, [0, 0.1, 0, 0]).step(P.V_max, 1e-3)


def test_inputs_must_be_real_numbers_and_nothing_advances():
    p = rotpen.Plant(P, [0, 0.1, 0, 0])
    for u in (b"\x05\x05", np.array([5 + 1j, 5]), np.array(["5", "5"]), ["5"], [1.0, None], np.array([True]),
              "55"):
        with pytest.raises(ValueError, match="u"):
            p.run(u, 1e-3)
    for u in ("5", True, 5j, np.complex128(5), None, [5.0], np.float64("nan")):
        with pytest.raises(ValueError, match="u"):
            p.step(u, 1e-3)
    for dt in ("1e-3", True, None, 1e-3j):
        with pytest.raises(ValueError, match="dt"):
            p.step(0.0, dt)
    # float32, int and non-contiguous inputs are converted, not refused.
    got = p.run(np.arange(6, dtype=np.float32)[::2], 1e-3)
    p.reset()
    np.testing.assert_array_equal(got, p.run([0, 2, 4], 1e-3))
    p.reset()
    assert p.state[1] == 0.1 and p.t == 0


def test_a_step_beyond_rk4_stability_is_refused_not_returned():
    p = rotpen.Plant(P, [0, 0.1, 0, 0], substeps=1)
    assert 0.1 < p.h_max < 0.3
    for call in (lambda: p.step(6.0, 10.0), lambda: p.run([6.0], 10.0)):
        with pytest.raises(ValueError, match="dt, substeps.*stability.*46 substeps"):
            call()
    assert p.t == 0 and p.state[1] == 0.1
    # Substepped, the same 10 s is fine (and its state bounded).
    q = rotpen.Plant(P, [0, 0.1, 0, 0], substeps=50)
    x = q.step(6.0, 10.0)
    assert np.all(np.abs(x) < 1e4)


def test_leaving_the_valid_state_range_is_a_divergence():
    p = rotpen.Plant(P, [0, 0.1, 0, 0])
    with pytest.raises(ValueError, match="diverged.*valid range.*u = 1e300"):
        p.step(1e300, 1e-3)
    with pytest.raises(ValueError, match="step 1: .*diverged"):
        p.run([0.0, 1e12], 1e-3)
    assert p.t == 0 and p.state[1] == 0.1
    with pytest.raises(ValueError, match="state"):
        p.state = [0, 0, 0, 2e4]
    np.testing.assert_array_equal(p.state, [0, 0.1, 0, 0])


@pytest.mark.parametrize("fn", [rotpen.derivatives, rotpen.energy, lambda p, x: rotpen.jacobians(p, x),
                                lambda p, x: rotpen.linearize(p, x)])
def test_model_functions_refuse_states_outside_the_valid_range(fn):
    with pytest.raises(ValueError, match=r"x\[2\].*valid state range"):
        fn(P, [0.0, 0.0, 1e200, 0.0])
    with pytest.raises(ValueError, match=r"x\[3\]"):
        fn(P, [0.0, 0.0, 0.0, -1e5])
    with pytest.raises(ValueError, match="x"):
        fn(P, [0.0, 0.0, 0.0, 1j])


def test_the_edges_of_the_valid_ranges_give_finite_results():
    """Parameters at the ends of their table ranges, states at the corners of the valid range and
    a large voltage: every model function is finite (or refuses the parameter set by name)."""
    rng = np.random.default_rng(5)
    rows = rotpen.PARAM_TABLE
    corners = [np.array([s0 * 1e6, s1 * 1e6, s2 * 1e4, s3 * 1e4]) for s0 in (-1, 1) for s1 in (-1, 1)
               for s2 in (-1, 1) for s3 in (-1, 1)]
    accepted = 0
    for _ in range(120):
        values = {r["name"]: (r["max"] if rng.random() < 0.5 else max(r["min"], 1e-300 if r["min_open"] else 0.0))
                  for r in rows}
        try:
            p = rotpen.Params(**values)
        except ValueError as e:
            assert any(name in str(e) for name in values), e
            continue
        accepted += 1
        for x in corners[:: 1 + int(rng.integers(4))]:
            assert np.all(np.isfinite(rotpen.derivatives(p, x, 1e6)))
            a, b = rotpen.jacobians(p, x, 1e6)
            assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
            assert np.isfinite(rotpen.energy(p, x))
    assert accepted > 15


def test_model_functions_name_a_bad_u():
    for u in ("1", b"1", True, 1j, float("inf")):
        with pytest.raises(ValueError, match="u"):
            rotpen.derivatives(P, np.zeros(4), u)
        with pytest.raises(ValueError, match="u"):
            rotpen.jacobians(P, np.zeros(4), u)
    with pytest.raises(ValueError, match="u = 1e308 V is too large"):
        rotpen.derivatives(P, np.zeros(4), 1e308)
