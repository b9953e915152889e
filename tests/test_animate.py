"""rotpen animate: a run's CSV drawn as a GIF (MP4 with ffmpeg), through the CLI."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import rotpen
from rotpen import animate, cli


@pytest.fixture(scope="module")
def swing_csv(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    sc = {"name": "swing", "duration": 3.0, "plant": {"x0": [0.0, np.pi - 0.1, 0.0, 0.0]},
          "swing_up": {"enabled": True}}
    rotpen.run(sc).write(out)
    return out / "swing.csv"


def test_cli_writes_a_gif_of_the_run(swing_csv, tmp_path, capsys):
    from PIL import Image

    gif = tmp_path / "swing.gif"
    assert cli.main(["animate", str(swing_csv), "--out", str(gif), "--fps", "10", "--size", "320x240"]) == 0
    assert capsys.readouterr().out.strip() == str(gif)
    with Image.open(gif) as im:
        assert im.size == (320, 240) and im.n_frames == 30  # rows t = 0 .. 2.999 s: frames 0, 0.1, .. 2.9 s
        im.seek(0)
        a = np.asarray(im.convert("RGB"))
        im.seek(29)
        b = np.asarray(im.convert("RGB"))
    assert (np.abs(a.astype(int) - b).sum(axis=2) > 0).mean() > 0.005  # the pendulum moved


def test_frames_follow_the_csv_rows():
    t = np.arange(0, 1.0005, 0.001)
    rows = animate.frame_rows(t, fps=10, speed=1.0, start=None, end=None)
    assert rows.tolist() == list(range(0, 1001, 100))
    assert animate.frame_rows(t, 10, 2.0, 0.2, 0.6).tolist() == [200, 400, 600]


def test_geometry_follows_the_model_convention():
    g = animate.geometry(0.0, 0.0, 0.1, 0.2, 0.3)
    assert np.allclose(g["end"], [0.1, 0.0, 0.5])  # upright
    g = animate.geometry(np.pi / 2, np.pi / 2, 0.1, 0.2, 0.3)
    # Arm along +y; positive alpha leans against positive arm motion (-tangent = +x).
    assert np.allclose(g["tip"], [0.0, 0.1, 0.3]) and np.allclose(g["end"], [0.2, 0.1, 0.3])


def test_cli_errors_are_one_line(swing_csv, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,theta\n0,0\n")
    cases = [([str(tmp_path / "none.csv"), "--out", str(tmp_path / "a.gif")], "no such file"),
             ([str(bad), "--out", str(tmp_path / "a.gif")], "no column 'alpha'"),
             ([str(swing_csv), "--out", str(tmp_path / "a.png")], ".gif or .mp4"),
             ([str(swing_csv), "--out", str(tmp_path / "a.gif"), "--fps", "0"], "--fps must be > 0"),
             ([str(swing_csv), "--out", str(tmp_path / "a.gif"), "--fps", "1e4"], "frames exceed")]
    if shutil.which("ffmpeg") is None:
        cases.append(([str(swing_csv), "--out", str(tmp_path / "a.mp4")], "needs ffmpeg"))
    for args, msg in cases:
        assert cli.main(["animate", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("rotpen: error:") and msg in err and "\n" not in err, err


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs ffmpeg")
def test_mp4_with_ffmpeg(swing_csv, tmp_path):
    mp4 = animate.animate(swing_csv, tmp_path / "s.mp4", fps=10, end=1.0)
    assert mp4.stat().st_size > 1000
