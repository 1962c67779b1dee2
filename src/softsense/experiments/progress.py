"""The progress bar of one training run (`train.train_run` with ``progress=True``).

One tqdm bar per run on stderr: the phase while there is no epoch to count (loading data,
placing sensors, reading a checkpoint, scoring), then one step per epoch, with the minibatch
inside a long epoch and the placements greedy rounding has scored. Its total is the most
epochs the run's method can train (`PlacementMethod.most_epochs`), so the bar never runs past
it: a fixed placement trains `RunConfig.fixed_epochs`, ``learned_retrain`` Algorithm 1's
phases 0 and 1 before that. Quiet when disabled or when stderr is not a terminal; it is
redrawn at most every `Progress.INTERVAL` seconds inside an epoch, so it costs nothing worth
measuring.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from ..placement.methods import make_method
from .config import RunConfig

__all__ = ["Progress", "most_epochs"]


def most_epochs(cfg: RunConfig) -> int:
    """The most epochs the run ``cfg`` can train, asked of its method: for Algorithm 1 and a
    fixed placement `RunConfig.fixed_epochs`; a learned run may stop phase 1 early and train
    fewer."""
    method = make_method(cfg.method, cfg.manual)
    return method.most_epochs(cfg.warmup_epochs, cfg.max_sparsify_epochs, cfg.epochs)


class Progress:
    """A run's bar (see the module docstring).

    Args:
        cfg: the run (its name on the bar; `most_epochs` is the bar's total).
        enabled: show a bar at all (then only when stderr is a terminal).

    Attributes:
        total: the bar's total, `most_epochs` of ``cfg`` (set whether or not a bar is shown).
        bar: the tqdm bar, or None when nothing is shown (every method is then a no-op).
    """

    INTERVAL = 0.5

    def __init__(self, cfg: RunConfig, enabled: bool) -> None:
        self.bar = None
        self.shown = 0.0
        self.total = most_epochs(cfg)
        if enabled:
            from tqdm import tqdm

            bar = tqdm(
                desc=f"{cfg.problem} {cfg.method} tau={cfg.budget} seed={cfg.seed}",
                total=self.total,
                unit="ep",
                file=sys.stderr,
                disable=None,  # quiet when stderr is not a terminal
                leave=False,
            )
            self.bar = None if bar.disable else bar

    def phase(self, text: str) -> None:
        """Show what the run is doing (no epoch to count)."""
        if self.bar is not None:
            self.bar.set_postfix_str(text)

    def _due(self) -> bool:
        """Whether the bar may be redrawn now (at most every `INTERVAL` s)."""
        now = time.monotonic()
        if now - self.shown < self.INTERVAL:
            return False
        self.shown = now
        return True

    def training(self, done: int) -> None:
        """Training starts (``done`` epochs already trained, from a checkpoint)."""
        if self.bar is not None:
            self.bar.n = done
            self.bar.set_postfix_str(f"resumed at epoch {done}" if done else "training")

    def batches(self, batches: list, phase: str):
        """``batches`` as they are, or (bar shown) a generator of them that shows the
        minibatch of an epoch that takes more than `INTERVAL` seconds."""
        if self.bar is None:
            return batches
        return self._counted(batches, phase)

    def _counted(self, batches: list, phase: str):
        self.shown = time.monotonic()
        for i, batch in enumerate(batches):
            if self._due():
                self.bar.set_postfix_str(f"{phase}, batch {i + 1}/{len(batches)}")
            yield batch

    def counting(self, fn: Callable, text: str) -> Callable:
        """``fn`` unchanged, or (bar shown) ``fn`` that shows how often it was called."""
        if self.bar is None:
            return fn
        calls = 0

        def counted(*args, **kwargs):
            nonlocal calls
            calls += 1
            if self._due():
                self.bar.set_postfix_str(f"{text} {calls}")
            return fn(*args, **kwargs)

        return counted

    def epoch(self, phase: str, val: float) -> None:
        """One epoch of ``phase`` was trained; ``val``: its validation error."""
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(phase=phase, val=f"{val:.4f}")
            self.shown = time.monotonic()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
