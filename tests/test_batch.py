"""BatchPlant: agreement with N single Plants, per-pendulum parameters, threads, bad input."""

import numpy as np
import pytest
import rotpen
from rotpen import _core

P = rotpen.Params.paper()
DT = 1e-3
# The vectorized sin/cos is within 2 eps relative (+1e-28 absolute) of libm's (see
# rust_core/src/simd/trig.rs, TRIG_REL_BOUND); over these short, mostly non-chaotic runs those
# last-bit differences stay far below this. exact=True batches are compared bit for bit.
TOL = 1e-12


def _setup(n, steps, seed=0):
    rng = np.random.default_rng(seed)
    params = [P.replace(m_p=P.m_p * rng.uniform(0.6, 1.4), L_r=P.L_r * rng.uniform(0.6, 1.4),
                        B_p=P.B_p * rng.uniform(0, 2)) for _ in range(n)]
    x0 = rng.uniform(-1, 1, (n, 4))
    x0[:, 1] += np.pi * rng.integers(0, 2, n)  # some hanging, some upright
    u = rng.uniform(-3, 3, (steps, n))
    return params, x0, u


def _singles(params, x0, u, substeps):
    out = np.empty((u.shape[0], len(params), 4))
    for i, p in enumerate(params):
        out[:, i] = rotpen.Plant(p, x0[i], substeps=substeps).run(u[:, i], DT)
    return out


@pytest.mark.parametrize("n", [1, 6, 37])  # not multiples of the lane widths (4, 8)
@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("exact", [False, True])
def test_batch_matches_single_plants(n, substeps, exact):
    params, x0, u = _setup(n=n, steps=150)
    want = _singles(params, x0, u, substeps)
    b = rotpen.BatchPlant(params, x0, substeps=substeps, exact=exact)
    got = b.run(u, DT)
    assert got.shape == (150, n, 4)
    if exact:
        np.testing.assert_array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
    np.testing.assert_array_equal(b.state, got[-1])
    assert b.t == pytest.approx(150 * DT)


def test_step_and_run_record_false_agree_with_run():
    params, x0, u = _setup(n=10, steps=20, seed=1)
    a = rotpen.BatchPlant(params, x0)
    b = rotpen.BatchPlant(params, x0)
    c = rotpen.BatchPlant(params, x0)
    traj = a.run(u, DT)
    for k in range(20):
        np.testing.assert_array_equal(b.step(u[k], DT), traj[k])
    final = c.run(u, DT, record=False)
    assert final.shape == (10, 4)
    np.testing.assert_array_equal(final, traj[-1])
    np.testing.assert_array_equal(c.state, traj[-1])


def test_per_pendulum_params_are_honoured():
    x0 = np.tile([0.0, 0.3, 0.0, 0.0], (3, 1))
    plist = [P, P.replace(m_p=0.2), rotpen.Params.table1()]
    u = np.full((200, 3), 1.0)
    got = rotpen.BatchPlant(plist, x0).run(u, DT)
    for i, p in enumerate(plist):
        np.testing.assert_allclose(got[:, i], rotpen.Plant(p, x0[i]).run(u[:, i], DT), rtol=0, atol=TOL)
    assert np.abs(got[-1, 0] - got[-1, 1]).max() > 1e-3
    # One Params for all, and a (N, 16) array of values, give the same as the list.
    same = rotpen.BatchPlant(P, x0).run(u, DT)
    np.testing.assert_array_equal(same[:, 0], got[:, 0])
    np.testing.assert_array_equal(same[:, 0], same[:, 2])
    rows = np.array([p.values for p in plist])
    np.testing.assert_array_equal(rotpen.BatchPlant(rows, x0).run(u, DT), got)


def test_threads_do_not_change_results():
    params, x0, u = _setup(n=3000, steps=10, seed=2)
    one = rotpen.BatchPlant(params, x0, threads=1)
    two = rotpen.BatchPlant(params, x0, threads=2)
    assert (one.threads, two.threads) == (1, 2)
    np.testing.assert_array_equal(one.run(u, DT), two.run(u, DT))
    np.testing.assert_array_equal(one.step(u[0], DT), two.step(u[0], DT))


def test_reset_len_and_views():
    x0 = np.zeros((4, 4))
    x0[:, 1] = 0.1
    b = rotpen.BatchPlant(P, x0)
    assert b.n == len(b) == 4 and b.substeps == _core.DEFAULT_SUBSTEPS == 2 and b.kernel == _core.batch_kernels()[0]
    first = b.run(np.ones((5, 4)), DT)
    b.reset()
    assert b.t == 0
    np.testing.assert_array_equal(b.state, x0)
    np.testing.assert_array_equal(b.run(np.ones((5, 4)), DT), first)
    b.reset(np.ones((4, 4)))
    np.testing.assert_array_equal(b.state, np.ones((4, 4)))
    # Non-contiguous, float32 and list inputs are converted.
    bb = rotpen.BatchPlant(P, x0)
    uu = np.ones((5, 8))[:, ::2]
    np.testing.assert_array_equal(bb.run(uu, DT), first)
    bb.reset()
    np.testing.assert_array_equal(bb.run(np.ones((5, 4), np.float32), DT), first)
    bb.reset()
    np.testing.assert_array_equal(bb.step([1, 1, 1, 1], DT), first[0])
    empty = bb.run(np.zeros((0, 4)), DT)
    assert empty.shape == (0, 4, 4)


@pytest.mark.parametrize(
    "args,kwargs,match",
    [
        ((P, np.zeros((3, 3))), {}, "x0"),
        ((P, np.zeros(4)), {}, "x0"),
        ((P, [[0, np.nan, 0, 0]]), {}, "x0"),
        ((P, "abc"), {}, "x0"),
        (([P, P], np.zeros((3, 4))), {}, "params"),
        ((np.zeros((3, 16)), np.zeros((3, 4))), {}, "params"),
        (([P, P, [1.0] * 15], np.zeros((3, 4))), {}, "params"),
        ((P, np.zeros((3, 4))), {"substeps": 0}, "substeps"),
        ((P, np.zeros((3, 4))), {"threads": 0}, "threads"),
    ],
)
def test_bad_construction(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        rotpen.BatchPlant(*args, **kwargs)


def test_bad_params_name_the_pendulum():
    bad = np.array([P.values] * 3)
    bad[1, 1] = -1.0  # m_p
    with pytest.raises(ValueError, match=r"params\[1\].*m_p"):
        rotpen.BatchPlant(bad, np.zeros((3, 4)))


def test_coulomb_friction_is_refused_by_name():
    # The SIMD kernels do not model it: refused, never simulated without it.
    rows = np.array([P.values] * 3)
    rows[2, rotpen.PARAM_NAMES.index("Fc_p")] = 1e-4
    with pytest.raises(ValueError, match=r"params\[2\].*Fc_p.*do not model Coulomb friction"):
        rotpen.BatchPlant(rows, np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"Fc_r.*do not model Coulomb friction"):
        rotpen.BatchPlant(P.replace(Fc_r=0.01), np.zeros((2, 4)))


def test_bad_steps_and_runs_advance_nothing():
    x0 = np.tile([0.0, 0.1, 0.0, 0.0], (3, 1))
    b = rotpen.BatchPlant(P, x0)
    cases = [
        (b.step, (np.zeros(3), 0.0), "dt"),
        (b.step, (np.zeros(3), -1e-3), "dt"),
        (b.step, (np.zeros(3), float("nan")), "dt"),
        (b.step, (np.zeros(2), 1e-3), "u"),
        (b.step, (np.zeros((3, 1)), 1e-3), "u"),
        (b.step, (np.array([0.0, np.inf, 0.0]), 1e-3), r"u\[1\]"),
        (b.run, (np.zeros((5, 2)), 1e-3), "u"),
        (b.run, (np.zeros(3), 1e-3), "u"),
        (b.run, (np.zeros((5, 3)), 0.0), "dt"),
        (b.run, (np.where(np.arange(15).reshape(5, 3) == 13, np.nan, 0.0), 1e-3), r"u\[4, 1\]"),
        # Divergence: pendulum 2 blows up at step 1; everyone stays put.
        (b.run, (np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1e308]]), 0.1), "step 1: pendulum 2"),
        # A substep beyond RK4's stability limit (about 0.22 s here) is refused up front.
        (b.run, (np.zeros((2, 3)), 1.0), "dt, substeps"),
        (b.step, (np.zeros(3), 1.0), "dt, substeps"),
        (b.reset, (np.zeros((2, 4)),), "x0"),
        (b.reset, (np.full((3, 4), np.nan),), "x0"),
    ]
    for fn, args, match in cases:
        with pytest.raises(ValueError, match=match):
            fn(*args)
    np.testing.assert_array_equal(b.state, x0)
    assert b.t == 0


def test_bench_smoke(tmp_path, capsys):
    """rotpen.bench runs end to end (tiny budget, no FMU build, no memory probe) and writes JSON."""
    import json

    from rotpen import bench

    path = tmp_path / "bench.json"
    assert bench.main(["--seconds", "0.02", "--no-fmu", "--no-memory", "--no-envs", "--sweep-cases", "8",
                       "--json", str(path)]) == 0
    out = json.loads(path.read_text())
    assert {"rust_plant_run", "batchplant_t1", "batchplant_t2", "scipy_solve_ivp_rk45", "closed_loop_nl_observer_knv",
            "run_python_controller", "python_calls_f", "composed_blocks_loop", "sweep_e2e_t1", "sweep_batch_t2",
            "sweep_e2e_1tick"} <= set(out["results"])
    # A cost found as the difference of two timings is marked " [noise]" when the machine's noise
    # makes it come out at or below zero: the row is there either way.
    names = {r["name"].removesuffix(" [noise]") for r in out["ratios"] if r["ratio"] is not None}
    assert {"sweep end to end vs the batch alone, 2 thread(s)", "sweep: Python's cost per case (us, target <= 20)",
            "run(controller=f): loop cost per tick beyond f (ns, target <= 1000)"} <= names
    assert all(r["rate"] > 0 for r in out["results"].values())
    assert "BatchPlant 2 threads vs 1 thread" in capsys.readouterr().out


FAST_KERNELS = [k for k in ("avx512", "avx2", "x8", "x4") if k in _core.batch_kernels()]


def test_forced_kernels_are_bit_identical_and_exact_matches_plants():
    params, x0, u = _setup(n=45, steps=120, seed=3)
    runs = {k: rotpen.BatchPlant(params, x0, substeps=2, kernel=k).run(u, DT) for k in FAST_KERNELS}
    first = runs[FAST_KERNELS[0]]
    for k, got in runs.items():
        np.testing.assert_array_equal(got, first, err_msg=k)
        assert rotpen.BatchPlant(params, x0, kernel=k).kernel == k
    want = _singles(params, x0, u, 2)
    np.testing.assert_allclose(first, want, rtol=0, atol=TOL)
    exact = rotpen.BatchPlant(params, x0, substeps=2, kernel="exact")
    assert exact.kernel == "exact"
    np.testing.assert_array_equal(exact.run(u, DT), want)
    assert rotpen.BatchPlant(params, x0, exact=True, kernel="exact").kernel == "exact"


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"kernel": "avx9"}, "kernel"),
        ({"kernel": 4}, "kernel"),
        ({"kernel": "avx2", "exact": True}, "kernel"),
        ({"exact": "yes"}, "exact"),
        ({"exact": 1}, "exact"),
        ({"substeps": 1.5}, "substeps"),
        ({"substeps": "2"}, "substeps"),
        ({"substeps": 2**64}, "substeps"),
        ({"substeps": True}, "substeps"),
        ({"substeps": 10_001}, "substeps"),
        ({"threads": "2"}, "threads"),
        ({"threads": 2.0}, "threads"),
        ({"threads": 2**70}, "threads"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        rotpen.BatchPlant(P, np.zeros((3, 4)), **kwargs)


def test_a_kernel_the_cpu_lacks_is_refused_by_name():
    lacking = [k for k in ("avx512", "avx2") if k not in _core.batch_kernels()]
    if not lacking:
        pytest.skip("this CPU runs every kernel")
    with pytest.raises(ValueError, match=lacking[0]):
        rotpen.BatchPlant(P, np.zeros((3, 4)), kernel=lacking[0])


@pytest.mark.parametrize(
    "x0,match",
    [
        (np.array([[0, 0, 1e200, 0]]), r"x0\[0, 2\].*valid range"),
        (np.array([[0, 2e6, 0, 0]]), r"x0\[0, 1\]"),
        (np.array([[0, 0, 0, 1j]]), "x0.*real"),
        (np.array([[b"a", b"b", b"c", b"d"]]), "x0"),
        (np.array([[True, False, True, False]]), "x0"),
        ([["0", "0", "0", "0"]], "x0"),
        (b"\x00\x00\x00\x00", "x0"),
    ],
)
def test_x0_must_be_real_and_in_the_valid_range(x0, match):
    with pytest.raises(ValueError, match=match):
        rotpen.BatchPlant(P, x0)


def test_inputs_must_be_real_numbers():
    b = rotpen.BatchPlant(P, np.zeros((2, 4)))
    for bad in (np.array([1 + 1j, 0]), b"\x05\x05", np.array(["1", "2"]), np.array([True, False]),
                [1.0, "2"], [1.0, None]):
        with pytest.raises(ValueError, match="u"):
            b.step(bad, DT)
    with pytest.raises(ValueError, match="u"):
        b.run(np.ones((3, 2), complex), DT)
    for bad_dt in ("1e-3", 1e-3j, True, None):
        with pytest.raises(ValueError, match="dt"):
            b.step(np.zeros(2), bad_dt)
    with pytest.raises(ValueError, match="record"):
        b.run(np.zeros((3, 2)), DT, record="no")
    assert b.t == 0 and not b.state.any()


def test_step_into_out_writes_in_place_and_matches_run():
    params, x0, u = _setup(n=70, steps=30, seed=4)
    a = rotpen.BatchPlant(params, x0)
    b = rotpen.BatchPlant(params, x0)
    traj = a.run(u, DT)
    out = np.empty((70, 4))
    for k in range(30):
        got = b.step(u[k], DT, out=out)
        assert got is out
        np.testing.assert_array_equal(out, traj[k])
        np.testing.assert_array_equal(b.state, traj[k])
    assert b.t == pytest.approx(30 * DT)


def test_bad_out_is_refused_and_nothing_advances():
    x0 = np.tile([0.0, 0.1, 0.0, 0.0], (3, 1))
    b = rotpen.BatchPlant(P, x0)
    buf = np.zeros(3 * 5)
    ro = np.empty((3, 4))
    ro.flags.writeable = False
    shared = np.zeros(12 + 3)
    for out in (np.empty((3, 5)), np.empty((4, 3)), np.empty((3, 4), np.float32), np.empty((4, 3)).T, ro,
                buf, [[0.0] * 4] * 3, "out"):
        with pytest.raises(ValueError, match="out"):
            b.step(np.zeros(3), DT, out=out)
    # out overlapping the input u: refused, not a data race.
    with pytest.raises(ValueError, match="out"):
        b.step(shared[10:13], DT, out=shared[:12].reshape(3, 4))
    np.testing.assert_array_equal(b.state, x0)
    assert b.t == 0
    # A divergent step leaves the state as it was (out may have been written).
    with pytest.raises(ValueError, match="pendulum 1"):
        b.step(np.array([0.0, 1e308, 0.0]), 0.1, out=np.empty((3, 4)))
    np.testing.assert_array_equal(b.state, x0)


def test_states_leaving_the_valid_range_are_a_divergence():
    b = rotpen.BatchPlant(P, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="step 0: pendulum 0.*valid range"):
        b.run(np.array([[1e12, 0.0]]), DT)  # finite, but 1e12 V drives rates past 1e4 rad/s
    assert b.t == 0 and not b.state.any()


def test_h_max_is_the_smallest_models():
    b = rotpen.BatchPlant([P, rotpen.Params.table1()], np.zeros((2, 4)), substeps=1)
    assert b.h_max == rotpen.Plant(rotpen.Params.table1()).h_max < rotpen.Plant(P).h_max
    with pytest.raises(ValueError, match="pendulum 1"):
        b.step(np.zeros(2), 1.5 * b.h_max)
    b.step(np.zeros(2), b.h_max)
