"""The command line as a person meets it: help everywhere, one-line errors, quiet pipes."""

from __future__ import annotations

import subprocess
import sys

import pytest
from rotpen.cli import main


def rotpen(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rotpen", *args], capture_output=True, text=True, **kw)


@pytest.mark.parametrize("sub", ["", "run", "reproduce", "list", "params", "sweep", "fmu", "cosim", "bench"])
def test_every_subcommand_answers_help(sub):
    out = rotpen(*([sub] if sub else []), "--help")
    assert out.returncode == 0 and "usage:" in out.stdout, out.stderr
    assert out.stderr == ""


def test_version_and_list():
    assert rotpen("--version").stdout.startswith("rotpen ")
    out = rotpen("list").stdout
    assert "swing-up-nl-observer" in out and "robustness" in out and "swing-up-map" in out


def test_defaults_are_in_the_help():
    assert "(default: results)" in rotpen("run", "--help").stdout


def test_a_pipe_closed_early_is_quiet():
    p = subprocess.run(f"{sys.executable} -m rotpen params | head -1", shell=True, capture_output=True, text=True)
    assert p.stdout.startswith("| name") and "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr


def test_run_summary_is_short_and_only_what_applies(tmp_path, capsys):
    assert main(["run", "nl-observer", "--out", str(tmp_path), "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "None" not in out and "error:" not in out
    assert "alpha_below_15deg" not in out  # a falling pendulum is not judged on being upright
    assert "estimator" in out
    assert main(["run", "tracking", "--out", str(tmp_path), "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "requirements: alpha_below_15deg yes" in out and "waypoints reached: 4 of 4" in out


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["run", "nope"], "no scenario"),
        (["run", ""], "scenario must be"),
        (["run", "."], "is a directory"),
        (["sweep", "swing-up", "--vary", "swing_up.mu"], "FIELD=SPEC"),
        (["sweep", "swing-up", "--vary", "swing_up.mu=[1,"], "must be JSON"),
        (["sweep", "swing-up", "--vary", "swing_up.mu=[1e3]", "--n", "10000000000"], "cap is"),
        (["sweep", "swing-up", "--vary", "swing_up.mu=[1e3]", "--plot", "x.svg"], "PNG"),
    ],
)
def test_mistakes_are_one_line(args, match):
    out = rotpen(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], out.stderr


def test_an_output_folder_that_cannot_be_made_fails_before_the_run(tmp_path):
    f = tmp_path / "a-file"
    f.write_text("x")
    out = rotpen("run", "tracking", "--out", str(f))
    assert out.returncode == 2 and "cannot write" in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_reproduce_strict_says_which_claims_fail(monkeypatch, tmp_path, capsys):
    from rotpen import reproduce as rp
    from rotpen.report import Claim

    monkeypatch.setattr(rp, "reproduce", lambda out, figures=True: [Claim("a", "p", "o", True),
                                                                      Claim("the b claim", "p", "ours b", False)])
    assert main(["reproduce", "--strict", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "1 of 2 claims do not hold" in err and "the b claim: ours ours b" in err
