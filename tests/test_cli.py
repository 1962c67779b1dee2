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


def test_bad_input_gives_clean_error(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "x"), "--res", "4"]) == 2
    err = capsys.readouterr().err
    assert "argument --res: expected an integer in [8, 1024], got '4'" in err
    assert "softsense demo --help" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_robots_lists_the_library(capsys):
    assert main(["robots", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    names = [r["name"] for r in rows]
    assert names == [
        "biped2d",
        "arm2d",
        "elephant2d",
        "gripper2d",
        "arm3d",
        "quadruped3d",
        "hexapod3d",
    ]
    assert all(r["particles"] > 400 and r["actuator_groups"] >= 4 for r in rows)
    assert main(["robots"]) == 0
    assert "quadruped3d" in capsys.readouterr().out


def test_show_writes_a_picture_with_candidates(tmp_path, capsys):
    out = tmp_path / "arm.png"
    assert main(["show", "arm2d", "--out", str(out), "--candidates", "50", "--size", "256"]) == 0
    img = iio.imread(out)
    assert img.shape[:2] == (256, 256)
    # Candidate markers are yellow (255, 230, 0); the arm's actuator groups are coloured.
    yellow = np.all(img[..., :3] == (255, 230, 0), axis=-1)
    assert 50 <= yellow.sum() <= 50 * 25
    assert "50 candidate sensors" in capsys.readouterr().out


def test_show_3d_robot(tmp_path):
    out = tmp_path / "hexapod.png"
    assert main(["show", "hexapod3d", "--out", str(out), "--size", "128"]) == 0
    assert iio.imread(out).std() > 1.0


def test_simulate_writes_video_and_summary(tmp_path, capsys):
    out = tmp_path / "biped.gif"
    assert (
        main(
            [
                "simulate",
                "biped2d",
                "--steps",
                "400",
                "--out",
                str(out),
                "--fps",
                "100",
                "--size",
                "128",
            ]
        )
        == 0
    )
    frames = iio.imread(out)
    assert frames.shape[0] >= 4 and not np.array_equal(frames[0], frames[-1])
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["robot"] == "biped2d" and summary["steps"] == 400
    assert summary["max_abs_green_strain"] > 0 and summary["wall_time_s"] > 0
    assert np.isfinite(summary["distance_travelled_m"])


def test_simulate_unknown_robot_is_a_clean_error(capsys):
    assert main(["simulate", "octopus", "--steps", "5"]) == 2
    assert "unknown robot 'octopus'" in capsys.readouterr().err


def test_simulate_writes_mp4(tmp_path):
    out = tmp_path / "arm.mp4"
    assert (
        main(
            [
                "simulate",
                "arm2d",
                "--steps",
                "300",
                "--out",
                str(out),
                "--fps",
                "100",
                "--size",
                "96",
            ]
        )
        == 0
    )
    frames = iio.imread(out)
    assert frames.shape[0] >= 2 and frames.shape[1:3] == (96, 96)
    assert frames.std() > 1.0


def test_simulate_colours_by_a_strain_channel(tmp_path, capsys):
    out = tmp_path / "arm.gif"
    args = ["simulate", "arm2d", "--steps", "2000", "--out", str(out), "--fps", "20"]
    assert main([*args, "--size", "96", "--color", "strain_yy"]) == 0
    last = iio.imread(out)[-1].astype(int)
    # Bending: the stretched side is drawn red, the compressed side blue.
    red = (last[..., 0] > last[..., 2] + 60).sum()
    blue = (last[..., 2] > last[..., 0] + 60).sum()
    assert red > 5 and blue > 5
    assert main(["simulate", "arm2d", "--steps", "5", "--color", "temperature"]) == 2
    assert "unknown colour field 'temperature'" in capsys.readouterr().err
