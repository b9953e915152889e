"""Gain design (Sec. V): spec-to-poles, state feedback, the observer, and the Rust place."""

import control
import numpy as np
import pytest
import rotpen
from rotpen import design

SYS = rotpen.linearize(rotpen.Params.paper())
PAPER_K = [-13.977, 293.838, -8.328, 31.379]


def test_spec_to_poles_gives_paper_poles():
    p = design.poles_from_specs(overshoot=0.05, settling_time=2.0, extra=(-30, -40))
    np.testing.assert_allclose(p[:2], [-2 + 2.04j, -2 - 2.04j], atol=5e-3)
    np.testing.assert_allclose(p[2:], [-30, -40])
    assert design.damping_from_overshoot(0.05) == pytest.approx(0.690, abs=1e-3)
    exact = design.poles_from_specs(round_zeta=None)
    assert exact[0].real == pytest.approx(-2.0) and exact[0].imag == pytest.approx(2.098, abs=1e-3)


def test_state_feedback_matches_paper_gain():
    K = design.state_feedback(SYS, design.poles_from_specs())
    assert K.shape == (1, 4)
    np.testing.assert_allclose(K[0], PAPER_K, rtol=1e-3)
    cl = np.sort_complex(np.linalg.eigvals(SYS.A - SYS.B @ K))
    np.testing.assert_allclose(cl, np.sort_complex(design.poles_from_specs()), rtol=1e-8)


def test_observer_gain_places_poles():
    poles = [-4, -4.5, -5, -5.5]
    L = design.observer_gain(SYS, poles)
    assert L.shape == (4, 2)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(SYS.A - L @ SYS.C).real), sorted(poles), rtol=1e-8)
    # the paper's printed L is another valid solution, to its printing precision
    L_paper = np.array([[1.37, -0.134], [-2.72, 8.64], [13.26, 12.51], [-0.296, 68.95]])
    eig_paper = np.sort(np.linalg.eigvals(SYS.A - L_paper @ SYS.C).real)
    np.testing.assert_allclose(eig_paper, sorted(poles), atol=0.1)


def test_design_rejects_bad_arguments():
    with pytest.raises(ValueError, match="sys"):
        design.state_feedback(np.eye(4), [-1, -2, -3, -4])
    with pytest.raises(ValueError, match="poles"):
        design.state_feedback(SYS, [-1, -2, -3])
    with pytest.raises(ValueError, match="poles"):
        design.observer_gain(SYS, [-1, -2, np.nan, -4])
    with pytest.raises(ValueError, match="overshoot"):
        design.poles_from_specs(overshoot=1.5)
    with pytest.raises(ValueError, match="settling_time"):
        design.poles_from_specs(settling_time=-1)


# --- the Rust pole placement against SciPy / python-control ---------------------------------

def _rel_eig_error(a, b, k, poles):
    got = np.sort_complex(np.linalg.eigvals(a - b @ k))
    want = np.sort_complex(np.asarray(poles, dtype=complex))
    return np.max(np.abs(got - want) / np.abs(want))


def test_rust_place_single_input_matches_control_place():
    poles = design.poles_from_specs()
    k_rust = design.place(SYS.A, SYS.B, poles)
    k_ctrl = design.state_feedback(SYS, poles)
    np.testing.assert_allclose(k_rust, k_ctrl, rtol=1e-8)  # single input: the gain is unique
    assert _rel_eig_error(SYS.A, SYS.B, k_rust, poles) < 1e-8


@pytest.mark.parametrize("seed", range(20))
def test_rust_place_two_inputs_achieves_the_poles_like_scipy(seed):
    from scipy.signal import place_poles

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(4, 4))
    b = rng.normal(size=(4, 2))
    if seed % 2:
        re, im = rng.uniform(-6, -0.5, 2), rng.uniform(0.2, 5, 2)
        poles = [complex(re[0], im[0]), complex(re[0], -im[0]), complex(re[1], im[1]), complex(re[1], -im[1])]
    else:
        poles = list(-np.sort(rng.uniform(0.5, 8, 4)))
    k_rust = design.place(a, b, poles)
    k_scipy = place_poles(a, b, poles).gain_matrix
    assert _rel_eig_error(a, b, k_rust, poles) < 1e-8
    assert _rel_eig_error(a, b, k_scipy, poles) < 1e-6


def test_rust_place_observer_gain_at_random_states():
    # The nonlinear observer's job: L(x) on the Jacobian at any state.
    rng = np.random.default_rng(5)
    poles = [-4, -4.5, -5, -5.5]
    for x in rng.uniform([-3, -4, -10, -20], [3, 4, 10, 20], size=(50, 4)):
        a, _ = rotpen.jacobians(rotpen.Params.paper(), x, 0.0)
        lt = design.place(a.T, SYS.C.T, poles)
        eig = np.sort(np.linalg.eigvals(a - lt.T @ SYS.C).real)
        np.testing.assert_allclose(eig, sorted(poles), rtol=1e-8)


def test_rust_place_rejects_bad_input():
    with pytest.raises(ValueError, match="poles"):
        design.place(SYS.A, SYS.B, [-1 + 1j, -2, -3, -4])  # not closed under conjugation
    with pytest.raises(ValueError):
        design.place(SYS.A, np.zeros((4, 1)), [-1, -2, -3, -4])
    with pytest.raises(ValueError, match="a must be 4x4"):
        design.place(np.eye(3), SYS.B, [-1, -2, -3, -4])


def test_poles_out_of_numerical_reach_are_refused_as_the_core_refuses_them():
    # python-control's place returns a K of ~1e14 for these whose closed loop is unstable in
    # floating point; the core refuses them (the scenario path), and so does design.
    poles = [-1e4, -2e4, -3e4, -4e4]
    with pytest.raises(ValueError, match="poles: .*out of reach"):
        design.state_feedback(SYS, poles)
    with pytest.raises(ValueError, match="controller poles: .*out of reach"):
        rotpen.run({"controller": {"poles": poles}, "duration": 0.01})
    # With both angles measured the observer reaches them; with theta alone it does not.
    assert np.allclose(np.sort(np.linalg.eigvals(SYS.A - design.observer_gain(SYS, poles) @ SYS.C).real), sorted(poles))
    theta_only = control.ss(SYS.A, SYS.B, SYS.C[:1], 0)
    with pytest.raises(ValueError, match="poles: .*out of reach"):
        design.observer_gain(theta_only, poles)


def test_poles_from_specs_is_the_cores_rule():
    assert list(design.poles_from_specs(0.05, 2.0, (-30, -40), 0.1)) == rotpen._core.poles_from_specs(
        0.05, 2.0, [-30, -40], 0.1)
    assert list(design.poles_from_specs(round_zeta=None)) == rotpen._core.poles_from_specs(0.05, 2.0, [-30, -40], 0.0)
    with pytest.raises(ValueError, match="round_zeta"):
        design.poles_from_specs(round_zeta=0)
    with pytest.raises(ValueError, match="extra"):
        design.poles_from_specs(extra=[-30])
