"""The examples double as smoke tests of the public API."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gradient_descent_on_actuation_makes_the_crawler_walk():
    history = _load("differentiable_rollout").main(iterations=4)
    assert history[-1] > history[0] + 0.01  # at least 1 cm further after 3 Adam steps
