"""Alternate ours and the peer, and summarise the ratios (no Taichi, no Warp here).

`interleave` times two `Contender` objects in turn, A B A B ..., after an untimed warm-up of
both, so that a slow spell of a busy machine hits both sides of a pair alike; the ratio of a
pair is ours / peer in particle-steps per second, and the median with its range is reported.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Contender:
    """One side of the comparison: ``forward()`` runs one forward rollout and ``gradient()`` one
    forward+backward, each returning when the work is done; ``forward_particle_steps`` and
    ``backward_particle_steps`` are P * T of each (for particle-steps per second); ``engine``:
    whatever runs the gradient (e.g. ours' ``CheckpointedRollout``), for reporting."""

    forward: Callable[[], object]
    gradient: Callable[[], object]
    forward_particle_steps: int
    backward_particle_steps: int
    engine: object = None


def _timed(fn: Callable[[], object], clock, cpu_clock) -> tuple[float, float]:
    """Wall seconds of one call of ``fn``, and the process CPU seconds per wall second."""
    c0, t0 = cpu_clock(), clock()
    fn()
    t1, c1 = clock(), cpu_clock()
    wall = t1 - t0
    return wall, (c1 - c0) / wall if wall > 0 else float("nan")


def _ratio_summary(pairs: list[dict]) -> tuple[float, list[float]]:
    ratios = [p["ratio"] for p in pairs]
    return statistics.median(ratios), [min(ratios), max(ratios)]


def interleave(
    ours: Contender,
    peer: Contender,
    pairs: int,
    announce: Callable[[str], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
    cpu_clock: Callable[[], float] = time.process_time,
) -> dict:
    """Time ours and the peer alternately: the ratio of particle-steps per second per pair.

    First an untimed warm-up (compilation) of each: ours' forward, the peer's forward, ours'
    gradient, the peer's gradient. Then ``pairs`` forward pairs, each ours then the peer, then
    ``pairs`` forward+backward pairs in the same order: A B A B ... Each timed call is one
    call of the contender's function, measured with ``clock`` (s) and ``cpu_clock`` (process
    CPU s). ``announce`` is called with one line before the warm-up and before each pair.

    Returns:
        ``forward_pairs`` / ``backward_pairs``: per pair ``ours_pps``, ``peer_pps``, ``ratio``
        (ours_pps / peer_pps) and each side's CPU seconds per wall second; the medians
        ``forward_ratio_vs_peer`` / ``backward_ratio_vs_peer`` with ``forward_ratio_range`` /
        ``backward_ratio_range`` ([min, max] over the pairs); ``peer_forward_pps`` /
        ``peer_backward_pps``, the peer's median.

    Raises:
        ValueError: ``pairs`` < 1.
    """
    if pairs < 1:
        raise ValueError(f"pairs must be >= 1, got {pairs}")
    say = announce or (lambda _line: None)
    say("warm-up of ours and the peer (compilation): forward, then forward+backward, untimed")
    ours.forward()
    peer.forward()
    ours.gradient()
    peer.gradient()
    out: dict = {}
    for kind, label in (("forward", "forward"), ("backward", "forward+backward")):
        rows = []
        for i in range(pairs):
            say(f"{label} pair {i + 1}/{pairs}: ours, then the peer")
            a_fn, b_fn = (
                (ours.forward, peer.forward)
                if kind == "forward"
                else (ours.gradient, peer.gradient)
            )
            a_s, a_cpu = _timed(a_fn, clock, cpu_clock)
            b_s, b_cpu = _timed(b_fn, clock, cpu_clock)
            a_ps = getattr(ours, f"{kind}_particle_steps")
            b_ps = getattr(peer, f"{kind}_particle_steps")
            rows.append(
                {
                    "ours_pps": a_ps / a_s,
                    "peer_pps": b_ps / b_s,
                    "ratio": (a_ps / a_s) / (b_ps / b_s),
                    "ours_cpu_per_wall": a_cpu,
                    "peer_cpu_per_wall": b_cpu,
                }
            )
        median, span = _ratio_summary(rows)
        out[f"{kind}_pairs"] = rows
        out[f"{kind}_ratio_vs_peer"] = median
        out[f"{kind}_ratio_range"] = span
        out[f"peer_{kind}_pps"] = statistics.median(r["peer_pps"] for r in rows)
    return out
