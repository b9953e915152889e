"""The plant: parameters, the printed linearization, Jacobians, invariants, and Rust against
an independent NumPy/SciPy integration."""

import numpy as np
import pytest
import rotpen
from reference_model import energy_numpy, f_numpy
from rotpen import Params
from scipy.integrate import solve_ivp

P = Params.paper()
rng = np.random.default_rng(1)


def random_states(n):
    return rng.uniform([-3, -4, -10, -20], [3, 4, 10, 20], size=(n, 4))


# --- parameters -------------------------------------------------------------------------


def test_presets_and_fields():
    assert P.m_p == 0.127 and P.L_r == 0.085 and P.K_g == 70
    assert P.k_t == pytest.approx(7.68e-3)
    assert Params.table1().k_t == 0.042 and Params.table1().k_m == 0.042
    assert P.eta == pytest.approx(0.621)
    q = P.replace(m_p=0.14)
    assert q.m_p == 0.14 and P.m_p == 0.127 and q != P
    assert Params(m_p=0.14) == q
    assert len(rotpen.PARAM_TABLE) == len(P.values) == 18


@pytest.mark.parametrize(
    "field,value",
    [("m_p", -0.1), ("L_r", 0.0), ("J_p", float("nan")), ("R_m", float("inf")), ("B_r", -1e-3),
     ("K_g", 0.0), ("eta_m", -0.5)],
)
def test_bad_parameter_is_named(field, value):
    with pytest.raises(ValueError, match=field):
        P.replace(**{field: value})


@pytest.mark.parametrize(
    "field,value",
    [("m_p", 1e300), ("L_p", 1e200), ("K_g", 1e300), ("R_m", 1e-320), ("eta_m", 5.0), ("eta_g", 0.0),
     ("eta_g", 1.0 + 1e-15), ("J_r", 1e-300), ("V_max", 1e300), ("g", 0.0), ("k_m", -1e-300)],
)
def test_values_outside_the_physical_range_are_refused(field, value):
    row = next(r for r in rotpen.PARAM_TABLE if r["name"] == field)
    with pytest.raises(ValueError, match=rf"parameter {field} = .* must be in [\[(]"):
        P.replace(**{field: value})
    # The ends of each range are accepted (the lower one unless it is open).
    assert P.replace(**{field: row["max"]})[field] == row["max"]
    if not row["min_open"]:
        assert P.replace(**{field: row["min"]})[field] == row["min"]


@pytest.mark.parametrize("value", ["0.2", b"0.2", True, np.bool_(False), None, 0.2j, [0.2], np.array([0.2]), 10**400])
def test_parameters_must_be_real_numbers_not_coerced(value):
    with pytest.raises(ValueError, match="m_p"):
        Params(m_p=value)
    with pytest.raises(ValueError, match="m_p"):
        P.replace(m_p=value)
    with pytest.raises(ValueError, match="m_p"):
        Params.from_values([value if n == "m_p" else v for n, v in P.as_dict().items()])
    # numpy and Python reals are taken as they are.
    assert Params(m_p=np.float32(0.25)).m_p == 0.25 and Params(K_g=np.int64(60)).K_g == 60.0


def test_a_numerically_singular_mass_matrix_is_refused():
    # Inertias negligible against m_p L^2: det H cancels to nothing in floating point.
    with pytest.raises(ValueError, match="J_r, J_p.*mass matrix"):
        Params(J_r=1e-12, J_p=1e-12, m_p=1e3, L_r=1e2, L_p=1e2)


def test_repr_rebuilds_the_value_from_the_nearer_preset():
    t1 = Params.table1()
    for p, text in [(P, "Params()"), (P.replace(m_p=0.14), "Params(m_p=0.14)"), (t1, "Params.table1()"),
                    (t1.replace(m_p=0.2), "Params.table1().replace(m_p=0.2)"),
                    (P.replace(k_t=0.042), "Params(k_t=0.042)")]:
        assert repr(p) == text
        assert eval(repr(p), {"Params": Params}) == p
    q = P.replace(m_p=0.1 + 0.2, R_m=8.400000000000002)
    assert eval(repr(q), {"Params": Params}) == q


def test_the_markdown_table_shows_each_range():
    from rotpen.params import markdown_table

    table = markdown_table()
    assert "| range |" in table and "| (0, 1] |" in table and "| [1e-06, 1000] |" in table


def test_model_constants_have_one_source():
    from rotpen import _core, bench

    k = _core.model_constants(P)
    assert list(k) == ["a1", "c1", "h12", "h22", "gt", "kv", "br_eff", "bp"]
    assert bench.constants(P) == tuple(k.values())
    assert k["a1"] == P.J_r + P.m_p * P.L_r * P.L_r
    assert k["kv"] == P.eta_m * P.eta_g * P.K_g * P.k_t / P.R_m


def test_unknown_parameter_and_immutability():
    with pytest.raises(ValueError, match="bogus"):
        Params(bogus=1.0)
    with pytest.raises(AttributeError):
        P.m_p = 1.0


# --- the printed linearization (Sec. IV) --------------------------------------------------


def test_linearize_reproduces_printed_matrices():
    sys = rotpen.linearize(P)
    a_rows = {2: [0, 12.2761, -8.6711, -0.0764], 3: [0, 51.4399, -3.4932, -0.3201]}
    for i, row in a_rows.items():
        np.testing.assert_allclose(sys.A[i], row, rtol=5e-4, atol=1e-12)
    np.testing.assert_allclose(sys.A[:2], [[0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_allclose(sys.B.ravel(), [0, 0, 15.0712, 6.0715], rtol=1e-4)
    np.testing.assert_array_equal(sys.C, [[1, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_array_equal(sys.D, np.zeros((2, 1)))
    assert rotpen.design.controllable(sys) and rotpen.design.observable(sys)


def test_eigenvalues_match_paper():
    eig = np.sort(np.linalg.eigvals(rotpen.linearize(P).A).real)
    # The paper's eigenvalues are those of its 4-digit rounded A; ours are exact, hence 3e-4.
    np.testing.assert_allclose(eig, [-9.777, -6.040, 0.0, 6.827], rtol=3e-4, atol=1e-9)


def test_table1_does_not_reproduce_printed_matrices():
    sys = rotpen.linearize(Params.table1())
    assert sys.A[2, 2] == pytest.approx(-242.9, rel=1e-3)
    assert sys.B[2, 0] == pytest.approx(82.4, rel=1e-3)


def test_linearize_elsewhere_and_hanging_is_stable():
    sys = rotpen.linearize(P, x_eq=rotpen.HANGING)
    eig = np.linalg.eigvals(sys.A)
    assert np.all(eig.real <= 1e-12)


# --- Jacobians and the independent model ---------------------------------------------------


def test_derivatives_match_independent_numpy_model():
    for x in random_states(200):
        u = rng.uniform(-6, 6)
        np.testing.assert_allclose(rotpen.derivatives(P, x, u), f_numpy(P, x, u), rtol=1e-12, atol=1e-10)
        assert rotpen.energy(P, x) == pytest.approx(energy_numpy(P, x), rel=1e-12, abs=1e-15)


def test_coulomb_friction_matches_the_independent_model_and_dissipates():
    q = P.replace(Fc_r=0.004, Fc_p=2e-4)
    for x in random_states(100):
        u = rng.uniform(-6, 6)
        x = x * np.array([1, 1, 0.01, 0.01]) if rng.uniform() < 0.5 else x  # rates where tanh turns
        np.testing.assert_allclose(rotpen.derivatives(q, x, u), f_numpy(q, x, u), rtol=1e-12, atol=1e-10)
        a, _ = rotpen.jacobians(q, x, u)
        for j in range(4):
            h = 1e-7 if j >= 2 else 1e-6 * (1 + abs(x[j]))  # small against the tanh's 0.01 rad/s
            e = np.zeros(4)
            e[j] = h
            fd = (f_numpy(q, x + e, u) - f_numpy(q, x - e, u)) / (2 * h)
            np.testing.assert_allclose(a[:, j], fd, rtol=1e-6, atol=1e-6)
    # Off by default, and then the same numbers as before it existed (no friction term at all).
    assert P.Fc_r == P.Fc_p == 0.0
    x = np.array([0.1, 0.2, 0.3, 0.4])
    assert rotpen.derivatives(P.replace(Fc_r=0.0), x, 1.0).tobytes() == rotpen.derivatives(P, x, 1.0).tobytes()
    # Only friction dissipates here: the energy falls at every sample of a free swing.
    still = P.replace(B_r=0.0, B_p=0.0, k_m=0.0)
    for f in (still, still.replace(Fc_r=0.002, Fc_p=1e-4)):
        traj = rotpen.Plant(f, [0.0, 2.0, 1.0, 0.0], substeps=4).run(np.zeros(5000), 1e-3)
        e = np.array([rotpen.energy(f, x) for x in traj])
        if f.Fc_r == 0.0:
            assert np.ptp(e) < 1e-7
        else:
            assert np.all(np.diff(e) <= 1e-12) and e[-1] < e[0] - 0.01


def test_jacobians_match_central_differences():
    for x in random_states(100):
        u = rng.uniform(-6, 6)
        a, b = rotpen.jacobians(P, x, u)
        assert a.shape == (4, 4) and b.shape == (4, 1)
        for j in range(4):
            h = 1e-6 * (1 + abs(x[j]))
            e = np.zeros(4)
            e[j] = h
            fd = (f_numpy(P, x + e, u) - f_numpy(P, x - e, u)) / (2 * h)
            np.testing.assert_allclose(a[:, j], fd, rtol=1e-6, atol=1e-6)
        fd = (f_numpy(P, x, u + 1e-6) - f_numpy(P, x, u - 1e-6)) / 2e-6
        np.testing.assert_allclose(b[:, 0], fd, rtol=1e-6, atol=1e-8)


def test_energy_is_conserved_without_damping_back_emf_and_input():
    q = P.replace(B_r=0.0, B_p=0.0, k_m=0.0)
    x0 = [0.0, 0.1, 0.0, 0.0]
    plant = rotpen.Plant(q, x0)
    e0 = plant.energy()
    traj = plant.run(np.zeros(10_000), 1e-3)
    e = np.array([rotpen.energy(q, x) for x in traj[::10]])
    assert np.max(np.abs(e - e0)) / abs(e0) < 1e-7
    # and it really moved: the pendulum fell through the bottom
    assert np.max(np.abs(traj[:, 1])) > 3.0


def test_damping_dissipates_energy():
    plant = rotpen.Plant(P, [0.0, 0.1, 0.0, 0.0])
    e0 = plant.energy()
    traj = plant.run(np.zeros(5000), 1e-3)
    e = np.array([rotpen.energy(P, x) for x in traj])
    assert e[-1] < e0 - 0.05 and np.all(np.diff(e) < 1e-12)


def test_rust_trajectory_matches_independent_scipy_dop853():
    x0 = np.array([0.0, 0.1, 0.0, 0.0])
    t = np.arange(1, 10_001) * 1e-3
    rust = rotpen.Plant(P, x0, substeps=4).run(np.zeros(t.size), 1e-3)
    ref = solve_ivp(lambda _t, x: f_numpy(P, x, 0.0), (0, 10), x0, method="DOP853",
                    rtol=1e-12, atol=1e-12, t_eval=t)
    assert ref.success
    np.testing.assert_allclose(rust, ref.y.T, atol=1e-6, rtol=0)
    # the Rust adaptive reference agrees too
    dp = rotpen.integrate_adaptive(P, x0, t[::1000])
    np.testing.assert_allclose(dp, ref.y.T[::1000], atol=1e-7, rtol=0)


def test_rk4_converges_at_fourth_order():
    x0 = [0.0, 0.1, 0.0, 0.0]
    ref = rotpen.integrate_adaptive(P, x0, [1.0], rtol=1e-13, atol=1e-14)[0]

    def err(sub):
        return np.abs(rotpen.Plant(P, x0, substeps=sub).run(np.zeros(100), 1e-2)[-1] - ref).max()

    order = np.log2(err(1) / err(2))
    assert 3.7 < order < 4.3


# --- Fig. 3: linear vs nonlinear ----------------------------------------------------------


def test_fig3_linear_and_nonlinear_agree_small_and_part_large():
    from scipy.linalg import expm

    dt, n = 1e-3, 1500
    u = np.zeros(n)
    u[:50] = 0.5  # a short 0.5 V pulse, then the open-loop unstable system falls
    sys = rotpen.linearize(P)
    M = expm(np.block([[sys.A, sys.B], [np.zeros((1, 5))]]) * dt)
    Ad, Bd = M[:4, :4], M[:4, 4:]
    xl = np.zeros(4)
    lin = []
    for uk in u:
        xl = Ad @ xl + Bd[:, 0] * uk
        lin.append(xl)
    lin = np.array(lin)
    nl = rotpen.Plant(P, np.zeros(4), substeps=2).run(u, dt)
    alpha_l, alpha_n = lin[:, 1], nl[:, 1]
    # relative gap in alpha at the first time |alpha| crosses each level
    levels = [0.01, 0.05, 0.1, 0.3, 1.0, 2.0, 3.0]
    gaps = []
    for level in levels:
        k = int(np.argmax(np.abs(alpha_n) > level))
        assert k > 0, level
        gaps.append(abs(alpha_l[k] - alpha_n[k]) / abs(alpha_n[k]))
    assert gaps[1] < 1e-3  # below ~3 deg the models are the same to 0.1 %
    assert np.all(np.diff(gaps) > 0)  # and they part steadily as the angle grows
    assert gaps[-1] > 0.2  # by 3 rad the linear model is plainly wrong
    # the arm angle agrees at small angles too
    k = int(np.argmax(np.abs(alpha_n) > 0.05))
    assert abs(lin[k, 0] - nl[k, 0]) < 1e-3 * max(abs(nl[k, 0]), 1e-3)
