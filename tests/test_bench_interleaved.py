"""`softsense bench sim`'s ratio to the peer: ours and the peer timed in turn (A B A B ..) after a
warm-up, the median ratio with its range; the DiffTaichi walker scene and its sizes."""

from __future__ import annotations

import json
import math
import statistics
import sys

import numpy as np
import pytest

from softsense.bench import taichi_peer
from softsense.bench.sim_bench import WALKER_DENSITY, WALKER_DT, run_sim_benchmark, walker_scene
from softsense.bench.taichi_peer.pairs import Contender, interleave
from softsense.bench.taichi_peer.walker import walker_particles
from softsense.cli import main

needs_taichi = pytest.mark.skipif(
    sys.version_info >= (3, 13) and not taichi_peer.available(),
    reason="Taichi has no wheels for this Python",
)


#: Scripted wall seconds of the timed calls, per contender and function (f: forward, g:
#: forward+backward); the ratios of the pairs differ, so median, min and max differ too.
SCRIPT = {
    "A.f": [1.0, 4.0, 2.0],
    "B.f": [3.0, 1.0, 5.0],
    "A.g": [2.0, 1.0, 3.0],
    "B.g": [1.0, 6.0, 2.0],
}


class _Clocked:
    """Contenders whose calls are logged and advance a fake clock: the first call of each
    function (the warm-up) takes 1000 s, so a warm-up inside a timed region would show in a
    ratio; the later calls take the `SCRIPT` durations in turn."""

    def __init__(self) -> None:
        self.now = 0.0
        self.log: list[str] = []

    def clock(self) -> float:
        return self.now

    def contender(self, name: str, fwd_ps: int, bwd_ps: int) -> Contender:
        def call(kind: str):
            def run() -> None:
                key = f"{name}.{kind}"
                done = self.log.count(key)
                self.log.append(key)
                self.now += 1000.0 if done == 0 else SCRIPT[key][done - 1]

            return run

        return Contender(call("f"), call("g"), fwd_ps, bwd_ps)


@pytest.mark.parametrize("pairs", [1, 2, 3])
def test_interleave_alternates_ours_and_the_peer_after_a_warm_up(pairs):
    c = _Clocked()
    ours = c.contender("A", fwd_ps=600, bwd_ps=300)
    peer = c.contender("B", fwd_ps=400, bwd_ps=200)
    lines: list[str] = []
    r = interleave(ours, peer, pairs, lines.append, clock=c.clock, cpu_clock=c.clock)
    warm = ["A.f", "B.f", "A.g", "B.g"]
    assert c.log == warm + ["A.f", "B.f"] * pairs + ["A.g", "B.g"] * pairs
    assert len(lines) == 1 + 2 * pairs and "warm-up" in lines[0]
    assert [line.split(" pair")[0] for line in lines[1:]] == ["forward"] * pairs + [
        "forward+backward"
    ] * pairs
    for kind, key, ps_a, ps_b in (("forward", "f", 600, 400), ("backward", "g", 300, 200)):
        rows = r[f"{kind}_pairs"]
        t_a, t_b = SCRIPT[f"A.{key}"][:pairs], SCRIPT[f"B.{key}"][:pairs]
        expected = [(ps_a / a) / (ps_b / b) for a, b in zip(t_a, t_b)]
        assert [row["ratio"] for row in rows] == pytest.approx(expected)
        assert [row["ours_pps"] for row in rows] == pytest.approx([ps_a / a for a in t_a])
        assert [row["ours_cpu_per_wall"] for row in rows] == [1.0] * pairs
        lo, hi = r[f"{kind}_ratio_range"]
        assert lo <= r[f"{kind}_ratio_vs_peer"] <= hi
        assert (lo, hi) == pytest.approx((min(expected), max(expected)))
        assert r[f"{kind}_ratio_vs_peer"] == pytest.approx(statistics.median(expected))
        assert r[f"peer_{kind}_pps"] == pytest.approx(statistics.median(ps_b / b for b in t_b))


def test_interleave_needs_a_pair():
    c = _Clocked()
    with pytest.raises(ValueError, match="pairs must be >= 1, got 0"):
        interleave(c.contender("A", 1, 1), c.contender("B", 1, 1), 0)
    assert c.log == []  # refused before anything ran


def _boxes_of(x: np.ndarray, actuator: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per actuator: the box (lo, hi) that its particles' lattice fills (each lattice point the
    centre of one cell of the lattice spacing), checking that it is a full lattice."""
    boxes = {}
    for k in np.unique(actuator):
        pts = x[actuator == k]
        lo, hi = [], []
        for axis in (0, 1):
            coords = np.unique(pts[:, axis].round(12))
            step = np.diff(coords)
            np.testing.assert_allclose(step, step[0])  # an even lattice
            lo.append(coords[0] - step[0] / 2)
            hi.append(coords[-1] + step[0] / 2)
        n_axes = [len(np.unique(pts[:, a].round(12))) for a in (0, 1)]
        assert len(pts) == n_axes[0] * n_axes[1]  # every lattice point once
        boxes[int(k)] = (np.array(lo), np.array(hi))
    return boxes


def test_walker_particles_are_difftaichis_body_and_four_legs():
    x, actuator = walker_particles(128)
    dx = 1.0 / 128
    assert x.shape == (2976, 2) and actuator.shape == (2976,)
    assert np.bincount(actuator + 1).tolist() == [76 * 24, 288, 288, 288, 288]
    boxes = _boxes_of(x, actuator)
    (body_lo, body_hi) = boxes[-1]  # the passive body: 0.3 x 0.1 with its corner at (0.1, 0.13)
    np.testing.assert_allclose(body_hi - body_lo, (0.3, 0.1))
    np.testing.assert_allclose(body_lo, (0.1, 0.13))
    legs_x = []
    for k in range(4):  # four 0.05 x 0.1 legs standing at y = 0.03, right under the body
        lo, hi = boxes[k]
        np.testing.assert_allclose(hi - lo, (0.05, 0.1))
        np.testing.assert_allclose((lo[1], hi[1]), (0.03, body_lo[1]))
        assert body_lo[0] - 1e-12 <= lo[0] and hi[0] <= body_hi[0] + 1e-12
        legs_x.append(lo[0])
    np.testing.assert_allclose(legs_x, (0.1, 0.15, 0.3, 0.35))
    # 2 particles per cell per axis: 2 * int(size / dx) per axis, spacing about dx / 2
    for k, (lo, hi) in boxes.items():
        n = [len(np.unique(x[actuator == k][:, a].round(12))) for a in (0, 1)]
        assert n == [2 * math.floor((hi[a] - lo[a]) / dx + 1e-9) for a in (0, 1)]
        assert all(abs((hi[a] - lo[a]) / n[a] - dx / 2) < 0.1 * dx for a in (0, 1))


def test_walker_scene_in_softsense_units():
    ws = walker_scene(7)
    m = ws.model
    assert m.num_particles == 2976 and m.res == 128 and m.dx == pytest.approx(1 / 128)
    assert m.dt == pytest.approx(WALKER_DT) and m.num_groups == 4
    assert tuple(m.gravity) == (0.0, -3.8) and math.isinf(m.friction)
    E, nu = m.E.numpy(), m.nu.numpy()
    mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    # DiffTaichi's mu = lambda = 10 and act_strength 4 at density 1, times the density
    np.testing.assert_allclose(mu, 10 * WALKER_DENSITY, rtol=1e-6)
    np.testing.assert_allclose(lam, 10 * WALKER_DENSITY, rtol=1e-6)
    assert m.actuation_strength == pytest.approx(4 * WALKER_DENSITY)
    mass, vol = m.mass.numpy(), m.vol.numpy()
    assert np.ptp(mass) == 0 and np.ptp(vol) == 0  # every particle alike, as in DiffTaichi
    np.testing.assert_allclose(mass / vol, WALKER_DENSITY, rtol=1e-6)
    np.testing.assert_allclose(ws.state.x.numpy(), ws.x, atol=1e-7)
    act = ws.actuation()
    assert act.shape == (7, 4) and np.all(np.abs(act) < 1)


def test_walker_refuses_3d_and_a_partial_gradient(capsys):
    assert main(["bench", "sim", "--scene", "walker", "--dim", "3", "--no-peer"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softsense: error: the walker scene is 2D") and len(err.splitlines()) == 1
    with pytest.raises(ValueError, match="--backward-steps must equal --steps"):
        run_sim_benchmark(scene="walker", steps=4, backward_steps=2, peer=False)


def test_bench_sim_help_explains_the_scenes_and_the_pairs(capsys):
    assert main(["bench", "sim", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    for text in ("--scene {block,walker}", "--pairs PAIRS", "2,976 particles", "alternately"):
        assert text in out


def _check_paired_result(r: dict, scene: str, pairs: int) -> None:
    assert r["scene"] == scene and r["pairs"] == pairs
    assert r["particles"] == (6400 if scene == "block" else 2976) and r["grid"] == [128, 128]
    for kind in ("forward", "backward"):
        rows = r[f"{kind}_pairs"]
        assert len(rows) == pairs
        for row in rows:
            assert row["ratio"] == pytest.approx(row["ours_pps"] / row["peer_pps"])
        lo, hi = r[f"{kind}_ratio_range"]
        assert 0 < lo <= r[f"{kind}_ratio_vs_peer"] <= hi
        assert (lo, hi) == (min(x["ratio"] for x in rows), max(x["ratio"] for x in rows))
    assert r["threads"]["ours"] == 1 and r["threads"]["peer"] == r["peer_run"]["threads"] >= 1
    assert r["peer_run"]["arch"] == "cpu" and "process" in r["peer_run"]
    assert ("DiffTaichi" in r["peer_run"]["style"]) == (scene == "walker")


@needs_taichi
def test_bench_sim_json_reports_the_paired_ratios_of_the_block(capsys):
    args = ["bench", "sim", "--steps", "3", "--backward-steps", "2", "--repeats", "1"]
    assert main([*args, "--json", "--pairs", "2"]) == 0
    _check_paired_result(json.loads(capsys.readouterr().out), "block", 2)


@needs_taichi
def test_bench_sim_walker_reports_the_paired_ratios_and_announces_every_pair(capsys):
    r = run_sim_benchmark(scene="walker", steps=3, repeats=1, pairs=2, progress=True)
    _check_paired_result(r, "walker", 2)
    assert r["steps"] == r["backward_steps"] == 3 and r["peer_run"]["dt"] == 1e-3
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("bench sim walker:")]
    counters = [line.split(" ", 4)[3] for line in lines[:-1]]
    assert counters == [f"[{k}/10]" for k in range(1, 11)]  # 4 ours, peer, warm-up, 2 x 2 pairs
    assert "Taichi peer" in lines[4] and "warm-up" in lines[5]
    assert ["forward pair 1/2" in lines[6], "forward pair 2/2" in lines[7]] == [True, True]
    assert "forward+backward pair 1/2" in lines[8] and "forward+backward pair 2/2" in lines[9]
    assert lines[-1].startswith("bench sim walker: done")
