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
