"""The command line: demo writes a decodable GIF and summary; bench prints its JSON."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np

from softsense.cli import main


def test_demo_writes_gif_and_summary(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--seconds", "0.2", "--res", "64"]) == 0
    frames = iio.imread(out / "demo.gif")
    assert frames.ndim == 4 and frames.shape[0] >= 5 and frames.shape[-1] == 3
    assert frames.std() > 1.0  # not a blank image
    assert not np.array_equal(frames[0], frames[-1])  # it moved
    summary = json.loads((out / "summary.json").read_text())
    assert summary["particles"] > 0 and summary["steps"] > 0
    assert np.isfinite(summary["distance_travelled_m"])
    assert summary["max_abs_green_strain"] > 0
    assert "wrote" in capsys.readouterr().out


def test_bench_sim_json(capsys):
    assert (
        main(
            [
                "bench",
                "sim",
                "--json",
                "--steps",
                "5",
                "--backward-steps",
                "4",
                "--repeats",
                "1",
                "--no-peer",
            ]
        )
        == 0
    )
    r = json.loads(capsys.readouterr().out)
    for key in ("forward_pps", "backward_pps", "peak_rss_mib", "device", "versions", "machine"):
        assert key in r
    assert r["particles"] == 6400 and r["grid"] == [128, 128]
    assert r["forward_pps"] > 0 and r["backward_pps"] > 0


def test_bad_input_gives_clean_error(capsys):
    assert main(["demo", "--out", "/tmp/x", "--res", "4"]) == 2
    assert "res (grid nodes per axis) must be >= 8" in capsys.readouterr().err
