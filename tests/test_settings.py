"""Settings are typed once: `RunSettings` holds every training setting a grid shares (default,
one-line doc, range, choices), `RunConfig` is a run's identity plus those fields with the same
defaults, and ``softsense experiment``'s training flags are generated from the fields. tau has
one name: ``softsense control --budget`` (``--sensors`` is its old, hidden alias)."""

from __future__ import annotations

import argparse
from dataclasses import MISSING, fields

import pytest

import softsense.experiments
import softsense.experiments.control_run
from softsense.cli import build_parser, main
from softsense.cli.args import flag_of
from softsense.experiments import GridConfig, RunConfig, plan_runs
from softsense.experiments.config import (
    READING_SCALES,
    ROUNDINGS,
    RUN_SETTINGS,
    RunSettings,
    run_settings,
)
from softsense.experiments.tasks import TASKS
from softsense.experiments.validation import validate_grid

IDENTITY = ("robot", "method", "budget", "seed", "data", "task", "manual")
# The RunConfig fields after the identity, in the order config.json has always had them
# (issue 17's split settings appended).
SETTINGS_ORDER = (
    "epochs", "warmup_epochs", "max_sparsify_epochs", "w_s", "w_s_growth", "logit_lr",
    "estimator", "init_theta", "batch_size", "lr", "w_r", "latent", "weight_decay", "split_seed",
    "noise",
    "rounding", "greedy_pool", "frame_stride", "reading_scale", "split_unit", "train_restarts",
    "augment_noise",
)  # fmt: skip
# What `softsense experiment` passed as GridConfig.run before the flags were generated.
OLD_CLI_RUN = {
    "epochs": None,
    "max_sparsify_epochs": None,
    "warmup_epochs": 10,
    "w_s": None,
    "estimator": "straight_through",
    "noise": 0.0,
    "rounding": "greedy",
    "frame_stride": 1,
    "reading_scale": None,
}
# `make demo`'s grid.
DEMO = ["--robots", "elephant2d", "--budgets", "5", "--methods", "learned", "random", "qr"]
DEMO += ["--seeds", "3", "--profile", "quick"]


def _subparser(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _actions(name: str) -> dict[str, argparse.Action]:
    return {s: a for a in _subparser(name)._actions for s in a.option_strings}


@pytest.fixture
def grids(monkeypatch):
    """The GridConfigs `softsense experiment` hands to run_grid (which does nothing here)."""
    seen = []
    monkeypatch.setattr(softsense.experiments, "run_grid", lambda grid, **kw: seen.append(grid))
    return seen


def test_run_config_is_the_identity_then_every_run_setting_in_the_old_order():
    assert RUN_SETTINGS == SETTINGS_ORDER
    assert tuple(f.name for f in fields(RunConfig)) == IDENTITY + SETTINGS_ORDER


def test_every_setting_has_a_one_line_doc_and_a_checked_flag_with_its_default():
    actions = _actions("experiment")
    for f in fields(RunSettings):
        doc = f.metadata["doc"]
        assert doc and "\n" not in doc, f.name
        action = actions[flag_of(f.name)]
        assert action.dest == f.name and action.default == f.default, f.name
        assert action.help, f.name
        if f.metadata["bounds"] is not None:
            assert action.type is not None, f.name  # the range is checked while parsing
        if f.metadata["choices"]:
            assert tuple(action.choices) == f.metadata["choices"], f.name


def test_the_old_flags_keep_their_names_defaults_and_help():
    actions = _actions("experiment")
    assert actions["--epochs"].help.startswith("fine-tuning epochs once the learned placement")
    assert actions["--max-sparsify-epochs"].help == "(task default)"
    assert actions["--w-s"].help == "sparsity weight w_s (task default)"
    assert actions["--estimator"].help == "paper, straight_through, concrete"
    assert actions["--estimator"].choices is None  # refused by the grid's validation, as before
    assert actions["--rounding"].choices == ["greedy", "theta"]
    assert actions["--reading-scale"].choices == ["channel", "sensor"]
    assert actions["--noise"].help.startswith("Gaussian read noise, fraction of each channel")
    assert {k: actions[flag_of(k)].default for k in OLD_CLI_RUN} == OLD_CLI_RUN


def test_the_flags_choices_are_the_lists_the_runs_check():
    from softsense.models import ESTIMATORS
    from softsense.placement.learned import ROUNDINGS as LEARNED_ROUNDINGS

    assert sorted(ROUNDINGS) == sorted(LEARNED_ROUNDINGS)  # greedy first: the default
    assert READING_SCALES == ("channel", "sensor")
    assert RunSettings().estimator in ESTIMATORS


def test_defaults_are_defined_once_in_run_settings():
    """RunConfig's field defaults are RunSettings' (added from it, not written twice); a None
    default means the task's default (`LearningTask.defaults`), filled in by RunConfig --
    except split_seed, whose None means the run's own seed and stays None."""
    config_defaults = {f.name: f.default for f in fields(RunConfig)}
    for f in fields(RunSettings):
        assert config_defaults[f.name] == f.default, f.name
    assert all(config_defaults[k] is MISSING for k in IDENTITY[:5])
    for name, task in TASKS.items():
        robot = task.robot or "arm2d"
        cfg = RunConfig(robot=robot, method="learned", budget=3, seed=0, data="", task=name)
        for f in fields(RunSettings):
            if f.name == "split_seed":
                assert f.name not in task.defaults and cfg.split_seed is None, name
                continue
            expected = task.defaults[f.name] if f.default is None else f.default
            assert getattr(cfg, f.name) == expected, (name, f.name)
        assert cfg.settings() == RunSettings(**{k: getattr(cfg, k) for k in RUN_SETTINGS})
    assert RunConfig(robot="arm2d", method="qr", budget=3, seed=0, data="").lr == 1e-3


def test_the_cli_builds_the_grid_the_old_hand_written_dict_did(grids, tmp_path):
    out = str(tmp_path / "demo")
    assert main(["experiment", *DEMO, "--out", out, "--no-report"]) == 0
    (grid,) = grids
    old = GridConfig(
        robots=["elephant2d"],
        budgets=[5],
        methods=["learned", "random", "qr"],
        seeds=3,
        profile="quick",
        out=out,
        tasks=["proprioception"],
        run=dict(OLD_CLI_RUN),
    )
    assert isinstance(old.run, RunSettings)  # the dict is converted
    assert grid == old
    assert grid.run == RunSettings()
    assert plan_runs(grid) == plan_runs(old)


def test_a_new_flag_reaches_every_planned_run(grids, tmp_path):
    new = {"lr": 0.002, "batch_size": 3, "latent": 4, "split_seed": 7, "logit_lr": 0.05,
           "w_s_growth": 1.1, "init_theta": 0.9, "greedy_pool": 16, "w_r": 0.001}  # fmt: skip
    flags = [x for k, v in new.items() for x in (flag_of(k), str(v))]
    args = ["experiment", "--tasks", "proprioception", "grasp-shape", "--robots", "arm2d"]
    args += ["--budgets", "3", "--methods", "learned", "random", "full", "--seeds", "2"]
    args += ["--profile", "smoke", "--out", str(tmp_path / "exp"), "--no-report", *flags]
    assert main(args) == 0
    (grid,) = grids
    validate_grid(grid)
    runs = plan_runs(grid)
    assert {r.task for r in runs} == {"proprioception", "grasp-shape"} and len(runs) == 12
    for run in runs:
        assert {k: getattr(run, k) for k in new} == new


@pytest.mark.parametrize(
    "flag, value, text",
    [
        ("--lr", "0", "expected a number > 0"),
        ("--init-theta", "1", "expected a number in (0, 1)"),
        ("--batch-size", "0", "expected an integer in [1,"),
        ("--split-seed", "-1", "expected an integer in [0,"),
        ("--w-r", "nan", "expected a number >= 0"),
        ("--latent", "2.5", "expected an integer"),
    ],
)
def test_a_new_flag_out_of_range_is_refused_while_parsing(
    grids, tmp_path, capsys, flag, value, text
):
    out = tmp_path / "exp"
    assert main(["experiment", *DEMO, "--out", str(out), flag, value]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"argument {flag}: {text}" in err, err
    assert not grids and not out.exists()


def test_a_run_setting_out_of_range_names_its_range_in_python():
    with pytest.raises(ValueError, match=r"^init_theta must lie in \(0, 1\), got 1.5$"):
        RunConfig(robot="arm2d", method="qr", budget=3, seed=0, data="", init_theta=1.5)
    with pytest.raises(ValueError, match=r"lr must be > 0 and finite \(learning rate\)"):
        RunConfig(robot="arm2d", method="qr", budget=3, seed=0, data="", lr=0.0)
    with pytest.raises(ValueError, match=r"^latent must be an integer >= 1, got 0$"):
        RunConfig(robot="arm2d", method="qr", budget=3, seed=0, data="", latent=0)


def test_a_plain_dict_of_settings_is_converted_and_unknown_keys_are_refused(tmp_path):
    base = dict(robots=["arm2d"], budgets=[3], methods=["random"], seeds=1, profile="smoke")
    base["out"] = str(tmp_path / "exp")
    assert GridConfig(**base, run={"lr": 0.002}).run == RunSettings(lr=0.002)
    assert GridConfig(**base).run == RunSettings()
    bad = GridConfig(**base, run={"epoch": 3})  # kept as given: validate_grid refuses it
    with pytest.raises(ValueError, match=r"^unknown run settings \['epoch'\]; choose from epochs,"):
        validate_grid(bad)
    with pytest.raises(ValueError, match="run must be a RunSettings"):
        run_settings(["lr", 0.002])
    assert not (tmp_path / "exp").exists()


@pytest.fixture
def control_calls(monkeypatch):
    """The arguments `softsense control` hands to run_control (which does nothing here)."""
    calls = []

    def fake(*args, **kw):
        calls.append((args, kw))
        return {"controllers": {}}

    monkeypatch.setattr(softsense.experiments.control_run, "run_control", fake)
    return calls


def test_control_budget_and_its_old_name_sensors_give_the_same_settings(control_calls, tmp_path):
    out = str(tmp_path / "ctl")
    for flag in ("--budget", "--sensors"):
        assert main(["control", "biped2d", flag, "7", "--out", out]) == 0
    assert main(["control", "biped2d", "--out", out]) == 0
    (a, b, default) = control_calls
    assert a == b and a[0] == ("biped2d", 7, out)
    assert default[0][1] == softsense.experiments.control_run.DEFAULT_BUDGET == 20
    actions = _actions("control")
    assert actions["--budget"].dest == actions["--sensors"].dest == "budget"
    assert actions["--sensors"].help == argparse.SUPPRESS  # the old name is not listed
    assert "--sensors" in actions["--budget"].help


def test_run_control_takes_budget_and_refuses_a_different_old_sensors_keyword(tmp_path):
    with pytest.raises(ValueError, match="budget=5 and sensors=3 differ"):
        softsense.experiments.control_run.run_control("biped2d", budget=5, sensors=3, out=tmp_path)
    assert not any(tmp_path.iterdir())  # refused before any work
