"""The command line: demo writes a decodable GIF and summary; bench prints its JSON; the
parser builds without Warp; Warp is quiet unless --verbose; errors of the user's environment
are one line (exit 2) while bugs keep their traceback. The table of user mistakes is in
test_user_mistakes.py."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from softsense.cli import build_parser, main
from softsense.cli import sim as cli_sim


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


def _run(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **(env or {})},
    )


def test_building_the_parser_and_help_import_neither_warp_nor_torch():
    code = (
        "import sys\n"
        "from softsense.cli import build_parser, main\n"
        "build_parser()\n"
        "for argv in (['--help'], ['experiment', '--help'], ['data', 'generate', '--help'],\n"
        "             ['pick', '--help'], ['bench', 'sim', '--help'], ['demo', '--res', '1']):\n"
        "    main(argv)\n"
        "heavy = [m for m in ('warp', 'torch', 'zarr', 'softsense.robots', 'softsense.sim')\n"
        "         if m in sys.modules]\n"
        "print('heavy:', heavy)\n"
    )
    r = _run(code)
    assert r.returncode == 0, r.stderr
    assert "heavy: []" in r.stdout, r.stdout[-500:]
    assert "softsense experiment" in r.stdout  # the help texts were printed


def test_help_texts_name_what_the_real_lists_hold():
    from softsense.cli import args as cli_args
    from softsense.data.generate import KINDS
    from softsense.experiments.config import METHODS
    from softsense.robots.library import ROBOTS
    from softsense.sim import warp_config

    assert cli_args.ROBOT_NAMES == tuple(ROBOTS)
    assert cli_args.METHOD_NAMES == tuple(METHODS)
    assert cli_args.DATA_KINDS == tuple(KINDS)
    assert cli_args.VERBOSE_ENV == warp_config.VERBOSE_ENV


def _parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_no_parser_accepts_abbreviations():
    parsers = list(_parsers(build_parser()))
    assert len(parsers) >= 15  # top level, every command and every nested command
    assert all(p.allow_abbrev is False for p in parsers)


LIBRARY_SIM = (
    "from softsense.robots import make_robot\n"
    "from softsense.sim import as_actuation, rollout\n"
    "r = make_robot('arm2d')\n"
    "model, state = r.finalize()\n"
    "final = rollout(model, state, as_actuation(model, r.periodic_actuation(3, model.dt)))\n"
    "print('simulated', final.x.numpy().shape)\n"
)


def _warp_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if "Warp" in line or line.startswith("Module ")]


def test_library_use_is_quiet_unless_verbose():
    quiet = _run(LIBRARY_SIM, {"SOFTSENSE_VERBOSE": ""})
    assert quiet.returncode == 0, quiet.stderr
    assert "simulated" in quiet.stdout
    assert _warp_lines(quiet.stdout + quiet.stderr) == []
    loud = _run(LIBRARY_SIM, {"SOFTSENSE_VERBOSE": "1"})
    assert loud.returncode == 0, loud.stderr
    assert any("initialized" in line for line in _warp_lines(loud.stdout + loud.stderr))
    assert any(line.startswith("Module ") for line in (loud.stdout + loud.stderr).splitlines())


def test_cli_is_quiet_unless_verbose(tmp_path):
    def simulate(*flags: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "softsense.cli", *flags, "simulate", "arm2d", "--steps", "3"],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
            env={**os.environ, "SOFTSENSE_VERBOSE": ""},
        )

    quiet = simulate()
    assert quiet.returncode == 0, quiet.stderr
    assert _warp_lines(quiet.stdout + quiet.stderr) == []
    loud = simulate("--verbose")
    assert loud.returncode == 0, loud.stderr
    assert any("initialized" in line for line in _warp_lines(loud.stdout + loud.stderr))
    assert (tmp_path / "run.gif").exists()


def test_warp_keeps_other_init_messages(monkeypatch, capfd):
    """Only the known missing-driver warning is filtered out of what wp.init() prints."""
    from softsense.sim import warp_config

    class FakeWarp:
        def init(self):
            os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. x\n")
            os.write(2, b"Warp CUDA error: something else\n")

    capfd.readouterr()
    warp_config._init_without_driver_warning(FakeWarp())
    err = capfd.readouterr().err
    assert err == "Warp CUDA error: something else\n"


@pytest.mark.parametrize(
    "error, code",
    [
        (MemoryError(), 2),
        (OSError(28, "No space left on device", "out/x.zarr"), 2),
        (PermissionError(13, "Permission denied", "out/run.gif"), 2),
    ],
    ids=["memory", "disk-full", "permission"],
)
def test_environment_failures_are_one_line(monkeypatch, capsys, error, code):
    def fail(args):
        raise error

    monkeypatch.setattr(cli_sim, "cmd_robots", fail)
    assert main(["robots"]) == code
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("softsense: error: ")
    if isinstance(error, OSError):
        assert error.filename in err[0] and error.strerror in err[0]


@pytest.mark.parametrize(
    "error",
    [RuntimeError("a bug"), OSError("no path: a bug"), KeyError("x")],
    ids=["runtime", "oserror-without-path", "keyerror"],
)
def test_a_bug_keeps_its_traceback(monkeypatch, error):
    def fail(args):
        raise error

    monkeypatch.setattr(cli_sim, "cmd_robots", fail)
    with pytest.raises(type(error)):
        main(["robots"])


def test_multiline_value_error_becomes_one_line(monkeypatch, capsys):
    def fail(args):
        raise ValueError("first line\n  second line")

    monkeypatch.setattr(cli_sim, "cmd_robots", fail)
    assert main(["robots"]) == 2
    assert capsys.readouterr().err == "softsense: error: first line second line\n"


def test_help_and_version_exit_0(capsys):
    assert main(["--help"]) == 0
    assert "--verbose" in capsys.readouterr().out
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("softsense ")
