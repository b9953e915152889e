"""rotpen.sweep: cases built and run in bulk by the core against single runs, backends,
specifications, invalid cases, interrupts, resume and damaged output."""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest
import rotpen
from rotpen import sweeps as S

pd = pytest.importorskip("pandas")

# A short swing-up sweep: grids on the swing-up, a sampled start, a fixed duration.
SWING = {
    "swing_up.mu": [400.0, 1000.0, 2000.0],
    "swing_up.u_max": {"uniform": [4.0, 10.0]},
    "plant.x0[1]": {"uniform": [np.pi - 0.6, np.pi + 0.6]},
    "duration": 5.0,
}


def _same(a, b) -> bool:
    missing = (a is None or a is pd.NA or (isinstance(a, float) and math.isnan(a)))
    if missing:
        return b is None or b is pd.NA or (isinstance(b, float) and math.isnan(b))
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return bool(a) == bool(b) and isinstance(b, (bool, np.bool_))
    return a == b


def flatten(metrics: dict, prefix: str = "") -> dict:
    """One flat row from a metrics dict, written here independently of the core's flattening
    (which names a sweep's columns): nested keys joined by '.', list items as [i]."""
    out: dict = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, dict):
                    out.update(flatten(item, f"{name}[{i}]."))
                else:
                    out[f"{name}[{i}]"] = item
        else:
            out[name] = value
    return out


def _row_equals_metrics(row, m: dict) -> None:
    for k, v in flatten(m).items():
        assert _same(v, row[k]), (k, v, row[k])


@pytest.mark.parametrize("name", ["swing-up", "observer", "tracking-noise", "swing-up-ekf"])
def test_a_case_is_the_single_run_exactly(name):
    single = rotpen.run(name).metrics
    df = S.sweep(name, vary={"duration": rotpen.scenario.load(name)["duration"]}, progress=False)
    assert len(df) == 1
    _row_equals_metrics(df.iloc[0], single)  # every number bit for bit (== on floats)


def test_every_case_is_its_scenario_run_alone():
    plan = S.Plan("swing-up", SWING, n=2, seed=3)
    df = S.sweep("swing-up", vary=SWING, n=2, seed=3, progress=False)
    for cid in (0, 3, 5):
        _row_equals_metrics(df.iloc[cid], rotpen.run(plan.scenario_of(cid)).metrics)
    # ... and the per-case path (a choice field varied) gives the same rows as the bulk one.
    both = S.sweep("swing-up", vary={**SWING, "controller.feedback": ["true"]}, n=2, seed=3, progress=False)
    assert not S.Plan("swing-up", {**SWING, "controller.feedback": ["true"]}, n=2, seed=3).bulk and plan.bulk
    pd.testing.assert_frame_equal(df, both.drop(columns=["controller.feedback"]), check_exact=True)


def test_threads_and_chunks_do_not_change_rows():
    a = S.sweep("swing-up", vary=SWING, n=2, seed=3, threads=1, progress=False)
    b = S.sweep("swing-up", vary=SWING, n=2, seed=3, threads=2, chunk_size=4, progress=False)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert len(a) == 6 and a["case_id"].tolist() == list(range(6))
    # One case per chunk, two chunks in flight at once: the same rows, in order.
    done = []
    c = S.sweep("swing-up", vary=SWING, n=2, seed=3, chunk_size=1, progress=lambda d, t: done.append(d))
    pd.testing.assert_frame_equal(a, c, check_exact=True)
    assert done == [1, 2, 3, 4, 5, 6]
    with pytest.raises(ValueError, match="threads must be at most 1024"):
        S.sweep("swing-up", vary=SWING, n=1, threads=100_000, progress=False)


def test_lanes_and_the_scalar_loop_give_the_same_rows():
    """The core runs packs of cases in SIMD lanes; every kernel and the scalar loop (one case at
    a time, the reference) give the same rows bit for bit: in bulk, and per case with the
    estimators and feedbacks mixed within a chunk (an invalid combination included)."""
    kernels = [None, *rotpen._core.batch_kernels()]
    ref = S.sweep("swing-up", vary=SWING, n=2, seed=3, kernel="scalar", progress=False)
    for k in kernels:
        got = S.sweep("swing-up", vary=SWING, n=2, seed=3, kernel=k, progress=False)
        pd.testing.assert_frame_equal(ref, got, check_exact=True)
    vary = {"swing_up.mu": [400.0, 1000.0], "sensor.noise_std": [0.0, 2e-3],
            "sensor.seed": {"randint": [0, 2**31 - 1]}, "estimator.kind": ["none", "linear", "nonlinear", "ekf"],
            "controller.feedback": ["measured", "estimate"], "duration": 4.0}
    assert not S.Plan("swing-up", vary, n=1, seed=5).bulk
    ref = S.sweep("swing-up", vary=vary, n=1, seed=5, kernel="scalar", progress=False)
    assert ref["invalid"].notna().sum() == 4 and ref["caught"].eq(True).sum() >= 4
    for k in kernels:
        got = S.sweep("swing-up", vary=vary, n=1, seed=5, kernel=k, chunk_size=7, progress=False)
        pd.testing.assert_frame_equal(ref, got, check_exact=True)
    with pytest.raises(ValueError, match="kernel must be"):
        S.sweep("swing-up", vary=SWING, n=1, kernel="avx9", progress=False)


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def test_dask_and_local_rows_are_identical(dask_client):
    vary = {**SWING, "sensor.noise_std": [0.0, 1e-3], "sensor.seed": {"randint": [0, 2**31 - 1]}}
    base = rotpen.scenario.load("swing-up")
    base["controller"]["feedback"] = "measured"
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
    pd.testing.assert_frame_equal(ref, pd.read_parquet(out).drop(columns=["_digest"]), check_exact=True)


def test_an_unreachable_scheduler_is_one_error_soon():
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="cannot reach the Dask scheduler"):
        S.sweep("swing-up", vary={"swing_up.mu": [1000.0]}, backend="tcp://127.0.0.1:1", progress=False)
    assert time.perf_counter() - t0 < 30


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
        ({"params.m_p": {"rel_pct": "5"}}, 5, "params.m_p.*must be numbers"),
        ({"params.m_p": {"uniform": [0.2, 0.1]}}, 5, "params.m_p"),
        ({"params.m_p": {"gauss": [0.1, 0.01]}}, 5, "params.m_p.*unknown distribution"),
        ({"plant.x0[7]": {"uniform": [0, 1]}}, 5, r"plant.x0\[7\].*out of range"),
        ({"params.m_p": {"uniform": [0.1, 0.2]}}, None, "n .*required"),
        ({"swing_up.mu": [1.0]}, 0, "n must be"),
        ({"swing_up.mu": [1000.0, float("nan")]}, None, "swing_up.mu.*finite"),
        ({"swing_up.mu": [1000.0, float("inf")]}, None, "swing_up.mu.*finite"),
        ({"swing_up.mu": ["a"]}, None, "swing_up.mu.*numbers"),
        ({"swing_up.enabled": ["yes"]}, None, "swing_up.enabled.*true or false"),
        ({"estimator.kind": ["kalman"]}, None, "estimator.kind.*one of"),
        ({"swing_up.mu": [1.0]}, 10**10, "cap is 10,000,000"),
        ({"swing_up": [1.0]}, None, "table fields cannot be varied"),
        ({"name": ["x"]}, None, "unknown field"),
    ],
)
def test_bad_specifications_fail_before_any_run(monkeypatch, vary, n, match):
    def no_run(*a, **k):
        raise AssertionError("a case ran")

    monkeypatch.setattr(S.cases._core, "run_sweep", no_run)
    monkeypatch.setattr(S.cases._core, "run_cases", no_run)
    with pytest.raises(ValueError, match=match):
        S.sweep("swing-up", vary=vary, n=n, progress=False)


def test_invalid_samples_are_rows_with_their_reason(tmp_path):
    vary = {"params.m_p": [0.127, -0.05, 0.0], "plant.substeps": [2, 0], "duration": 1.0}
    df = S.sweep("tracking", vary=vary, progress=False, out=tmp_path / "bad.csv")
    assert len(df) == 6
    ok = df["invalid"].isna()
    assert ok.tolist() == [True, False, False, False, False, False]
    reasons = df.loc[~ok, "invalid"].tolist()
    assert "plant.substeps" in reasons[0] and all("m_p" in r for r in reasons[1:])
    assert df.loc[0, "success"] and df.loc[0, "steps"] == 1000
    assert df["plant.substeps"].dtype.kind == "i"
    assert len(pd.read_csv(tmp_path / "bad.csv")) == 6


def test_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path):
    out = tmp_path / "swing.parquet"
    ref = S.sweep("swing-up", vary=SWING, n=3, seed=4, progress=False)

    def interrupt(done, total):
        if done >= 6:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        S.sweep("swing-up", vary=SWING, n=3, seed=4, chunk_size=3, out=out, progress=interrupt)
    kept = pd.read_parquet(out).drop(columns=["_digest"])
    assert kept["case_id"].tolist() == list(range(6))
    pd.testing.assert_frame_equal(kept, ref.iloc[:6].reset_index(drop=True), check_exact=True)
    calls = []
    df = S.sweep("swing-up", vary=SWING, n=3, seed=4, chunk_size=3, out=out, resume=True,
                 progress=lambda d, t: calls.append(d))
    assert calls == [9]  # only the missing chunk ran
    pd.testing.assert_frame_equal(df, ref, check_exact=True)
    with pytest.raises(ValueError, match="different sweep"):
        S.sweep("swing-up", vary=SWING, n=3, seed=5, out=out, resume=True, progress=False)


TRACK = {"params.m_p": {"rel_pct": 10}, "duration": 3.0}


@pytest.mark.parametrize("cut", [120, 7, 400])
def test_a_truncated_csv_is_resumed_with_its_damaged_rows_recomputed(tmp_path, cut):
    out = tmp_path / "x.csv"
    ref = S.sweep("tracking", vary=TRACK, n=12, seed=1, out=out, progress=False)
    data = out.read_bytes()
    out.write_bytes(data[:-cut])
    ran = []
    df = S.sweep("tracking", vary=TRACK, n=12, seed=1, out=out, resume=True, progress=lambda d, t: ran.append(d))
    assert ran, "the damaged rows ran again"
    pd.testing.assert_frame_equal(df, ref, check_exact=True)
    assert df["success"].notna().all()
    again = pd.read_csv(out)
    assert len(again) == 12 and again["success"].notna().all()


def test_a_truncated_part_is_recomputed(tmp_path):
    # As after a crash between a part and the gathered file: the rows only in OUT.parts/,
    # the last part cut short.
    out = tmp_path / "p.csv"
    ref = S.sweep("tracking", vary=TRACK, n=12, seed=1, out=out, progress=False)
    parts = tmp_path / "p.csv.parts"
    parts.mkdir()
    data = pd.read_csv(out)
    data.iloc[:6].to_csv(parts / "chunk-0000000000.csv", index=False)
    data.iloc[6:].to_csv(parts / "chunk-0000000006.csv", index=False)
    out.unlink()
    last = parts / "chunk-0000000006.csv"
    last.write_bytes(last.read_bytes()[:-50])
    ran = []
    df = S.sweep("tracking", vary=TRACK, n=12, seed=1, out=out, resume=True, progress=lambda d, t: ran.append(d))
    assert ran
    pd.testing.assert_frame_equal(df, ref, check_exact=True)


def test_resume_refuses_rows_it_cannot_confirm(tmp_path):
    out = tmp_path / "x.csv"
    S.sweep("tracking", vary=TRACK, n=4, seed=1, out=out, progress=False)
    (tmp_path / "x.csv.json").unlink()
    with pytest.raises(ValueError, match="missing or unreadable"):
        S.sweep("tracking", vary=TRACK, n=4, seed=2, out=out, resume=True, progress=False)


def test_a_fresh_sweep_does_not_overwrite_a_file_it_did_not_write(tmp_path):
    out = tmp_path / "mine.csv"
    out.write_text("my,own\n1,2\n")
    with pytest.raises(ValueError, match="not written by a sweep"):
        S.sweep("tracking", vary=TRACK, n=2, out=out, progress=False)
    assert out.read_text() == "my,own\n1,2\n"
    S.sweep("tracking", vary=TRACK, n=2, out=out, overwrite=True, progress=False)
    assert len(pd.read_csv(out)) == 2
    # An earlier sweep's own output is replaced only when asked, too.
    S.sweep("tracking", vary=TRACK, n=3, out=out, overwrite=True, progress=False)
    assert len(pd.read_csv(out)) == 3
    meta = json.loads((tmp_path / "mine.csv.json").read_text())
    assert meta["written_by"] == "rotpen.sweep" and meta["rows"] == 3


def test_out_must_be_a_writable_file(tmp_path):
    with pytest.raises(ValueError, match="directory"):
        S.sweep("tracking", vary=TRACK, n=2, out=tmp_path / "d.csv" if (tmp_path / "d.csv").mkdir() is None else None,
                progress=False)
    with pytest.raises(ValueError, match="must end in"):
        S.sweep("tracking", vary=TRACK, n=2, out=tmp_path / "x.txt", progress=False)


def test_redesign_is_explicit():
    vary = {"params.m_p": [0.127 * 1.3], "duration": 3.0}
    held = rotpen.run(S.Plan("tracking", vary).scenario_of(0))
    again = rotpen.run(S.Plan("tracking", vary, redesign=True).scenario_of(0))
    assert held.gains["K"] != again.gains["K"]
    kept = S.sweep("tracking", vary=vary, progress=False)
    redesigned = S.sweep("tracking", vary=vary, redesign=True, progress=False)
    assert kept.loc[0, "max_abs_u"] == held.metrics["max_abs_u"]
    assert redesigned.loc[0, "max_abs_u"] == again.metrics["max_abs_u"]


def test_studies_and_plots(tmp_path):
    assert set(S.studies()) >= {"robustness", "swing-up-map"}
    assert "robustness" not in rotpen.scenario.available()
    st = S.load_study("swing-up-map")
    df = S.run_study(st, vary={"swing_up.mu": [300.0, 1000.0], "swing_up.u_max": [3.0, 6.0]}, progress=False)
    assert len(df) == 4
    row = df[(df["swing_up.mu"] == 1000.0) & (df["swing_up.u_max"] == 6.0)].iloc[0]
    assert row["success"] and row["held_catch_time"] < 5.0
    assert S.plot_study(st, df, tmp_path / "map.png").stat().st_size > 1000
    ax = S.plot_map(df, "swing_up.mu", "swing_up.u_max")
    assert ax.get_xlabel() == "swing_up.mu [m/(s^2 J)]" and ax.get_ylabel() == "swing_up.u_max [m/s^2]"


def test_plots_leave_the_matplotlib_backend_alone(tmp_path):
    import matplotlib

    before = matplotlib.get_backend()
    df = S.sweep("swing-up", vary={"swing_up.mu": [300.0, 1000.0], "duration": 3.0}, progress=False)
    S.plot_hist(df, "max_abs_u")
    S.plot_study({"plots": {"success_by": "swing_up.mu"}}, df, tmp_path / "s.png")
    assert matplotlib.get_backend() == before


def test_cli_sweep(tmp_path, capsys):
    from rotpen.cli import main

    out = tmp_path / "cli.csv"
    rc = main(["sweep", "swing-up", "--vary", "swing_up.mu=[500, 1000]", "--vary", "duration=4",
               "--out", str(out), "--no-progress", "--plot", str(tmp_path / "cli.png")])
    assert rc == 0 and len(pd.read_csv(out)) == 2 and (tmp_path / "cli.png").exists()
    assert "2 cases" in capsys.readouterr().out
    assert main(["sweep", "swing-up", "--vary", "nope.x=[1]", "--no-progress"]) == 2
    # The figure's path is checked before anything runs.
    rc = main(["sweep", "swing-up", "--vary", "swing_up.mu=[500]", "--no-progress", "--plot", str(tmp_path)])
    assert rc == 2 and "directory" in capsys.readouterr().err


def test_a_scalar_grid_on_a_vector_field_is_one_column():
    df = S.sweep("tracking-noise", vary={"sensor.noise_std": [0.0, 1e-3], "duration": 0.5}, progress=False)
    assert "sensor.noise_std" in df and df["sensor.noise_std"].tolist() == [0.0, 1e-3]
    per = S.sweep("tracking-noise", vary={"sensor.noise_std": {"uniform": [0.0, 1e-3]}, "duration": 0.5}, n=2,
                  progress=False)
    assert {"sensor.noise_std[0]", "sensor.noise_std[1]"} <= set(per.columns)


@pytest.mark.parametrize("ext", ["csv", "parquet"])
def test_a_fresh_sweep_refuses_to_replace_an_earlier_sweeps_rows(tmp_path, ext):
    if ext == "parquet":
        pytest.importorskip("pyarrow")
    out = tmp_path / f"big.{ext}"
    S.sweep("tracking", vary=TRACK, n=5, seed=1, out=out, progress=False)
    before = out.read_bytes(), (tmp_path / f"big.{ext}.json").read_bytes()
    for vary, n in ((TRACK, 1), (TRACK, 5), ({"duration": 1.0}, None)):  # another sweep, or the same again
        with pytest.raises(ValueError, match=r"already holds the 5 rows of an earlier sweep; pass resume=True "
                                             r"\(--resume\).*overwrite=True \(--overwrite\)") as e:
            S.sweep("tracking", vary=vary, n=n, seed=1, out=out, progress=False)
        assert "\n" not in str(e.value)
    assert (out.read_bytes(), (tmp_path / f"big.{ext}.json").read_bytes()) == before
    # resume keeps them (nothing left to run), overwrite replaces them.
    ran = []
    kept = S.sweep("tracking", vary=TRACK, n=5, seed=1, out=out, resume=True, progress=lambda d, t: ran.append(d))
    assert len(kept) == 5
    assert ran == []
    S.sweep("tracking", vary=TRACK, n=1, seed=1, out=out, overwrite=True, progress=False)
    assert len(pd.read_csv(out) if ext == "csv" else pd.read_parquet(out)) == 1


def test_a_fresh_sweep_refuses_the_parts_of_an_interrupted_one(tmp_path):
    # A sweep killed hard leaves its rows only in OUT.parts/: they are not thrown away either.
    out = tmp_path / "p.csv"
    S.sweep("tracking", vary=TRACK, n=4, seed=1, out=out, progress=False)
    parts = tmp_path / "p.csv.parts"
    parts.mkdir()
    pd.read_csv(out).to_csv(parts / "chunk-0000000000.csv", index=False)
    out.unlink()
    with pytest.raises(ValueError, match="earlier sweep.*--resume.*--overwrite"):
        S.sweep("tracking", vary=TRACK, n=4, seed=1, out=out, progress=False)
    assert (parts / "chunk-0000000000.csv").exists()
    ran = []
    kept = S.sweep("tracking", vary=TRACK, n=4, seed=1, out=out, resume=True, progress=lambda d, t: ran.append(d))
    assert len(kept) == 4
    assert ran == []


def test_a_fresh_sweep_keeps_a_foreign_file_where_its_specification_goes(tmp_path):
    out = tmp_path / "x.csv"
    (tmp_path / "x.csv.json").write_text('{"mine": 1}')
    with pytest.raises(ValueError, match="x.csv.json.*not written by a sweep.*--overwrite"):
        S.sweep("tracking", vary=TRACK, n=1, out=out, progress=False)
    assert (tmp_path / "x.csv.json").read_text() == '{"mine": 1}'


def test_an_interrupt_before_the_first_row_leaves_nothing(tmp_path, monkeypatch):
    import rotpen.sweeps.backends as B

    def interrupted(*args, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(B, "run_chunk", interrupted)
    with pytest.raises(KeyboardInterrupt):
        S.sweep("tracking", vary=TRACK, n=4, seed=1, out=tmp_path / "early.csv", progress=False)
    assert os.listdir(tmp_path) == []


def test_fmu_names_count_from_one_and_map_to_the_sweeps_fields():
    assert S.fmi_field("K[1]") == "controller.K[0]"
    assert S.fmi_field("controller.K[4]") == "controller.K[3]"
    assert S.fmi_field("sensor.noise_std[2]") == "sensor.noise_std[1]"
    assert S.fmi_field("plant.x0.alpha") == "plant.x0[1]"
    assert S.fmi_field("waypoints[1]") == "reference.waypoints[0]"
    assert S.fmi_field("m_p") == "params.m_p" and S.fmi_field("swing_up.mu") == "swing_up.mu"
    for bad, match in (("x0.alpha", "plant.x0.*estimator.x0"), ("K[0]", "count from 1"), ("L[1,2]", "cannot|can vary"),
                       ("controller.poles[1].re", "can vary"), ("nope", "no loop field")):
        with pytest.raises(ValueError, match=match):
            S.fmi_field(bad)
    # A mapped field varies the element the FMU name means.
    plan = S.Plan("tracking", {S.fmi_field("K[2]"): [250.0]})
    assert plan.scenario_of(0)["controller"]["K"][1] == 250.0
    # Where the two meet, the sweep's errors say so.
    with pytest.raises(ValueError, match=r"the FMU's K\[1\] is the sweep's controller.K\[0\]"):
        S.Plan("tracking", {"K[1]": [1.0]})
    with pytest.raises(ValueError, match=r"count from 0.*sensor.noise_std\[1\] here"):
        S.Plan("tracking", {"sensor.noise_std[2]": [0.0]})


def test_the_sweeps_guide_python_runs_as_written(tmp_path):
    import re
    import subprocess
    import sys
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "guide" / "sweeps.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks
    proc = subprocess.run([sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "already holds the 4 rows of an earlier sweep" in proc.stdout
