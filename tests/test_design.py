"""Gain design (Sec. V): spec-to-poles, state feedback, the observer, and the Rust place."""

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
