"""rotpen.sweep: the Rust batch against single runs, backends, specifications, invalid cases,
interrupts and resume."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import rotpen
from rotpen import scenario
from rotpen import sweep as S

pd = pytest.importorskip("pandas")

# A short swing-up sweep: grids on the swing-up, noise with its own seed per case.
SWING = {
    "swing_up.mu": [400.0, 1000.0, 2000.0],
    "swing_up.u_max": {"uniform": [4.0, 10.0]},
    "x0[1]": {"uniform": [np.pi - 0.6, np.pi + 0.6]},
    "duration": 5.0,
}


def _same(a, b) -> bool:
    if a is None or (isinstance(a, float) and math.isnan(a)):
        return b is None or (isinstance(b, float) and math.isnan(b))
    return a == b and type(a) is type(b) or (isinstance(a, (bool, np.bool_)) and bool(a) == bool(b))


@pytest.mark.parametrize("name", ["swing-up", "observer", "tracking-noise", "swing-up-ekf"])
def test_batch_metrics_are_the_single_run_metrics_exactly(name):
    single = rotpen.run(name).metrics
    [m] = S.run_batch([scenario.load(name)])
    assert m.pop("invalid") is None
    m.pop("final_state")
    assert m == single  # every number bit for bit (== on floats), and the same keys


def test_a_sweep_of_default_cases_reproduces_the_single_run():
    single = S.flatten(rotpen.run("swing-up").metrics)
    df = S.sweep("swing-up", vary={"params.m_p": {"rel_pct": 0}, "sensor.seed": [1]}, n=3, seed=5, progress=False)
    assert len(df) == 3 and (df["params.m_p"] == rotpen.Params.paper().m_p).all()
    for _, row in df.iterrows():
        for k, v in single.items():
            if k.startswith("final_") or k == "invalid":
                continue
            assert _same(row[k], v) or (isinstance(v, float) and row[k] == v), (k, row[k], v)


def test_threads_do_not_change_rows():
    a = S.sweep("swing-up", vary=SWING, n=2, seed=3, threads=1, progress=False)
    b = S.sweep("swing-up", vary=SWING, n=2, seed=3, threads=2, chunk_size=4, progress=False)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert len(a) == 6 and a["case_id"].tolist() == list(range(6))


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_dask_and_local_rows_are_identical(dask_client):
    vary = {**SWING, "sensor.noise_std": [0.0, 1e-3], "sensor.seed": {"randint": [0, 2**31]}}
    base = dict(scenario.load("swing-up"), controller=dict(scenario.DEFAULTS["controller"], feedback="measured"))
    local = S.sweep(base, vary=vary, n=2, seed=11, progress=False)
    dask = S.sweep(base, vary=vary, n=2, seed=11, backend=dask_client, chunk_size=3, progress=False)
    assert len(local) == 12
    pd.testing.assert_frame_equal(local, dask, check_exact=True)


def test_a_killed_worker_loses_no_rows(dask_client, tmp_path):
    ref = S.sweep("swing-up", vary=SWING, n=4, seed=2, progress=False)
    killed = []

    def kill_one(done, total):
        if not killed:
            workers = list(dask_client.scheduler_info()["workers"])
            pids = dask_client.run(os.getpid, workers=workers[:1])
            os.kill(next(iter(pids.values())), 9)
            killed.append(done)

    out = tmp_path / "k.parquet"
    df = S.sweep("swing-up", vary=SWING, n=4, seed=2, backend=dask_client, chunk_size=2, out=out, progress=kill_one)
    assert killed
    pd.testing.assert_frame_equal(ref, df, check_exact=True)
    pd.testing.assert_frame_equal(ref, pd.read_parquet(out), check_exact=True)


@pytest.mark.parametrize(
    ("vary", "n", "match"),
    [
        ({"params.m_q": {"rel_pct": 10}}, 5, "params.m_q"),
        ({"controler.K": [[1, 2, 3, 4]]}, None, "controler.K"),
        ({"swing_up.muu": [1.0]}, None, "swing_up.muu"),
        ({"sensor.noise_std": {"normal": [0.0, -1e-3]}}, 5, "sensor.noise_std.*std must be >= 0"),
        ({"swing_up.mu": []}, None, "swing_up.mu.*empty grid"),
        ({"swing_up.mu": {"grid": []}}, None, "swing_up.mu.*empty grid"),
        ({"params.m_p": {"rel_pct": -5}}, 5, "params.m_p"),
        ({"params.m_p": {"uniform": [0.2, 0.1]}}, 5, "params.m_p"),
        ({"params.m_p": {"gauss": [0.1, 0.01]}}, 5, "params.m_p.*unknown distribution"),
        ({"x0[7]": {"uniform": [0, 1]}}, 5, "x0\\[7\\].*out of range"),
        ({"params.m_p": {"uniform": [0.1, 0.2]}}, None, "n .*required"),
        ({"swing_up.mu": [1.0]}, 0, "n must be"),
    ],
)
def test_bad_specifications_fail_before_any_run(monkeypatch, vary, n, match):
    def no_run(*a, **k):
        raise AssertionError("a case ran")

    monkeypatch.setattr(S._core, "run_sweep_batch", no_run)
    with pytest.raises(ValueError, match=match):
        S.sweep("swing-up", vary=vary, n=n, progress=False)


def test_invalid_samples_are_rows_with_their_reason(tmp_path):
    vary = {"params.m_p": [0.127, -0.05, 0.0], "plant_substeps": [2, 0], "duration": 1.0}
    df = S.sweep("tracking", vary=vary, progress=False, out=tmp_path / "bad.csv")
    assert len(df) == 6
    ok = df["invalid"].isna()
    assert ok.tolist() == [True, False, False, False, False, False]
    reasons = df.loc[~ok, "invalid"].tolist()
    assert "substeps" in reasons[0] and all("m_p" in r for r in reasons[1:])
    assert df.loc[0, "success"] and df.loc[0, "steps"] == 1000
    assert len(pd.read_csv(tmp_path / "bad.csv")) == 6


def test_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path):
    out = tmp_path / "swing.parquet"
    ref = S.sweep("swing-up", vary=SWING, n=3, seed=4, progress=False)

    def interrupt(done, total):
        if done >= 6:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        S.sweep("swing-up", vary=SWING, n=3, seed=4, chunk_size=3, out=out, progress=interrupt)
    kept = pd.read_parquet(out)
    assert kept["case_id"].tolist() == list(range(6))
    pd.testing.assert_frame_equal(kept, ref.iloc[:6].reset_index(drop=True), check_exact=True)
    calls = []
    df = S.sweep("swing-up", vary=SWING, n=3, seed=4, chunk_size=3, out=out, resume=True,
                 progress=lambda d, t: calls.append(d))
    assert calls == [9]  # only the missing chunk ran
    pd.testing.assert_frame_equal(df, ref, check_exact=True)
    pd.testing.assert_frame_equal(pd.read_parquet(out), ref, check_exact=True)
    with pytest.raises(ValueError, match="different sweep"):
        S.sweep("swing-up", vary=SWING, n=3, seed=5, out=out, resume=True, progress=False)


def test_redesign_is_explicit():
    vary = {"params.m_p": [0.127 * 1.3]}
    held = S.run_batch([S.Plan("tracking", vary).scenario_of(0)], nominal=rotpen.Params.paper())
    redesigned = S.run_batch([S.Plan("tracking", vary).scenario_of(0)], nominal=None)
    assert held[0]["max_abs_u"] != redesigned[0]["max_abs_u"]
    kept = S.sweep("tracking", vary={**vary, "duration": 3.0}, progress=False)
    again = S.sweep("tracking", vary={**vary, "duration": 3.0}, redesign=True, progress=False)
    assert kept.loc[0, "max_abs_u"] != again.loc[0, "max_abs_u"]


def test_studies_and_plots(tmp_path):
    assert set(S.studies()) >= {"robustness", "swing-up-map"}
    assert "robustness" not in scenario.available()
    st = S.load_study("swing-up-map")
    df = S.run_study(st, vary={"swing_up.mu": [300.0, 1000.0], "swing_up.u_max": [3.0, 6.0]}, progress=False)
    assert len(df) == 4
    row = df[(df["swing_up.mu"] == 1000.0) & (df["swing_up.u_max"] == 6.0)].iloc[0]
    assert row["success"] and row["held_catch_time"] < 5.0
    assert S.plot_study(st, df, tmp_path / "map.png").stat().st_size > 1000


def test_cli_sweep(tmp_path, capsys):
    from rotpen.cli import main

    out = tmp_path / "cli.csv"
    rc = main(["sweep", "swing-up", "--vary", "swing_up.mu=[500, 1000]", "--vary", "duration=4",
               "--out", str(out), "--no-progress", "--plot", str(tmp_path / "cli.png")])
    assert rc == 0 and len(pd.read_csv(out)) == 2 and (tmp_path / "cli.png").exists()
    assert "2 cases" in capsys.readouterr().out
    assert main(["sweep", "swing-up", "--vary", "nope.x=[1]", "--no-progress"]) == 2
