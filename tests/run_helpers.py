"""The tiny run that tests of finished runs train (on conftest's ``motion_store``)."""

from __future__ import annotations

from softsense.experiments import RunConfig


def tiny_run(data: str, method: str) -> RunConfig:
    """A run of ``method`` at tau = 3 on ``data`` that trains 4 epochs in all (split seed 0, so
    runs of one test share their split)."""
    return RunConfig(
        robot="biped2d", method=method, budget=3, seed=0, data=data, epochs=2,
        warmup_epochs=1, max_sparsify_epochs=1, batch_size=4, split_seed=0,
    )  # fmt: skip
