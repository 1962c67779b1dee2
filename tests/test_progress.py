"""The run's progress bar (`experiments.progress`): its total is the most epochs the run's
method can train, so it never runs past it (``learned_retrain`` trains Algorithm 1's phases 0
and 1 before a fixed placement's epochs, more than `RunConfig.fixed_epochs`)."""

from __future__ import annotations

import pytest

from softsense.experiments import RunConfig
from softsense.experiments.layout import read_json
from softsense.experiments.progress import Progress, most_epochs
from softsense.experiments.train import train_run
from softsense.placement.methods import LEARNED, LEARNED_RETRAIN, METHODS

SETTINGS = dict(epochs=2, warmup_epochs=1, max_sparsify_epochs=3, batch_size=4)


def _cfg(method: str, data: str = "unused.zarr", **kw) -> RunConfig:
    return RunConfig(
        robot="biped2d",
        method=method,
        budget=3,
        seed=0,
        data=data,
        manual="mine.json",
        **{**SETTINGS, **kw},
    )


@pytest.mark.parametrize("method", METHODS)
def test_the_bar_total_is_the_most_epochs_of_the_method(method):
    cfg = _cfg(method)
    expected = cfg.fixed_epochs  # 1 + 3 + 2: phases 0-2 of Algorithm 1, a fixed placement's
    if method == LEARNED_RETRAIN:
        expected += cfg.warmup_epochs + cfg.max_sparsify_epochs  # Algorithm 1's part first
    assert most_epochs(cfg) == expected
    assert Progress(cfg, enabled=False).total == expected


def test_the_bar_total_is_what_a_run_that_never_converges_trains(motion_store, tmp_path):
    """Phase 1 cannot converge in 1 epoch with w_s = 0 (theta stays at init_theta 0.5 > tau),
    so each run trains its method's most epochs: the bar's total, no more, no less."""
    for method in (LEARNED, LEARNED_RETRAIN):
        cfg = _cfg(method, motion_store, max_sparsify_epochs=1, w_s=0.0)
        metrics = train_run(cfg, tmp_path / method)
        curves = read_json(tmp_path / method / "curves.json")
        assert metrics["epochs"] == len(curves["phase"]) == Progress(cfg, False).total
    assert Progress(_cfg(LEARNED_RETRAIN, motion_store, max_sparsify_epochs=1), False).total == (
        1 + 1 + (1 + 1 + 2)
    )
