"""Issue 17's targets computed from planted archives whose answers are known: met, missed
and not measurable (with what is missing), the margins per robot, the tactile ratios, and the
mark on targets read from runs split by trajectory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softsense.experiments.archive import load_source, write_archive
from softsense.experiments.report import tables_markdown
from softsense.experiments.targets import format_targets, split_table, target_rows

from .test_archive import N, fake_run

#: Small seed-to-seed wiggles, so the paired t-tests have a finite p.
WIGGLE = (0.0, 0.011, -0.007)


def _grid(out: Path, robots: dict[str, dict[str, float]], taus=(4, 5), **kw) -> Path:
    """Runs of every method of ``robots[robot]`` (method -> planted error) at ``taus`` x 3
    seeds; ``full`` once per seed at tau N."""
    for robot, methods in robots.items():
        for method, value in methods.items():
            for seed, w in enumerate(WIGGLE):
                for tau in (N,) if method == "full" else taus:
                    fake_run(out, robot, method, tau, seed, value * (1 + w * (tau % 3 + 1)), **kw)
    return out


STRONG = {
    "qr": 0.8,
    "variance": 0.85,
    "farthest_point": 0.9,
    "ridge_greedy": 0.75,
    "greedy_only": 0.7,
}
#: Strong baselines of a robot where only greedy_only beats learned's 0.95.
ELEPHANT = {
    "qr": 1.2,
    "variance": 1.3,
    "farthest_point": 1.4,
    "ridge_greedy": 1.0,
    "greedy_only": 0.9,
}


def _rows(records) -> dict[str, object]:
    return {row.target: row for row in target_rows(records)}


def _find(rows, start: str):
    got = [row for target, row in rows.items() if target.startswith(start)]
    assert len(got) == 1, (start, list(rows))
    return got[0]


def test_targets_met_missed_and_not_measurable(tmp_path):
    """arm2d: learned 0.5 vs random 1.0 (+50 %), better than every strong baseline; elephant2d:
    learned 0.95 vs random 1.0 (+5 %, under its 10 % margin), worse than greedy_only (0.9) only;
    arm3d and
    hexapod3d have no runs; full 0.3 everywhere (each planted value wiggles < 5 % by seed)."""
    out = _grid(
        tmp_path / "exp",
        {
            "arm2d": {"learned": 0.5, "random": 1.0, "full": 0.3, **STRONG},
            "elephant2d": {"learned": 0.95, "random": 1.0, "full": 0.3, **ELEPHANT},
        },
    )
    rows = _rows(load_source(out).records)
    beats = _find(rows, "learned beats random on every robot, p < 0.05")
    assert beats.status == "met", beats
    assert "arm2d: +50.0 %" in beats.measured and "elephant2d: +5" in beats.measured
    assert beats.held_out == "held-out restarts"
    assert _find(rows, "learned beats random by >= 30 % on arm2d").status == "met"
    elephant = _find(rows, "learned beats random by >= 10 % on elephant2d")
    assert elephant.status == "missed (elephant2d)" and "+5" in elephant.measured
    for robot in ("arm3d", "hexapod3d"):
        row = _find(
            rows, f"learned beats random by >= {30 if robot == 'arm3d' else 10} % on {robot}"
        )
        assert row.status == "not measurable"
        assert row.missing == f"no learned/random pairs of {robot}"
    strong = _find(rows, "learned at least as good as the best of")
    assert strong.status == "missed (elephant2d)"
    arm2d, elephant2d = strong.measured.split("; ")
    assert arm2d.startswith("arm2d: learned 0.50") and "vs best greedy_only 0.70" in arm2d
    assert elephant2d.startswith("elephant2d: learned 0.95")
    assert elephant2d.endswith("(worse than greedy_only)") and strong.missing == ""
    # Gap closed: arm2d (1 - 0.5) / 0.7 = 0.714, elephant2d 0.05 / 0.7 = 0.071 -> mean 39.3 %.
    gap = _find(rows, "learned closes >= 60 % of the random -> full gap")
    assert gap.status == "missed"
    assert gap.measured.startswith("mean 39.") and "arm2d 71." in gap.measured
    # References (fake_run: 1-NN 1.2 x, ridge 1.1 x the network, mean 0.9-0.92): arm2d beats
    # all three, elephant2d (0.95) not the mean.
    refs = _find(rows, "learned beats the reference predictors")
    assert refs.status == "missed (elephant2d)"
    assert "mean (no sensors) 0.91" in refs.measured
    for problem in ("grasp-shape", "grasp-stiffness"):
        row = _find(rows, f"{problem}, tau = 5")
        assert row.status == "not measurable" and "no learned/random pairs" in row.missing
    assert split_table(load_source(out).records).splitlines()[2:] == [
        "| arm2d | restart (45 runs) | yes |",
        "| elephant2d | restart (45 runs) | yes |",
    ]


def test_every_target_met_on_a_planted_winner_and_missing_baselines_named(tmp_path):
    """Four robots where learned wins by 50 % and closes (1 - 0.5) / 0.7 = 71 % of the gap:
    every proprioception target is met; with variance gone on one robot, the strong-baseline
    target is not measurable and names it."""
    robots = {
        r: {"learned": 0.5, "random": 1.0, "full": 0.3, **STRONG}
        for r in ("arm2d", "arm3d", "elephant2d", "hexapod3d")
    }
    out = _grid(tmp_path / "exp", robots)
    rows = _rows(load_source(out).records)
    for row in list(rows.values())[:8]:  # the proprioception targets
        assert row.status == "met", row
    robots["hexapod3d"].pop("variance")
    rows = _rows(load_source(_grid(tmp_path / "less", robots)).records)
    strong = _find(rows, "learned at least as good as the best of")
    assert strong.status == "not measurable"
    assert strong.missing == "no variance runs paired with learned on hexapod3d"


def test_learned_not_significantly_better_misses_the_first_target(tmp_path):
    """learned 0.99 vs random 1.0 with seed noise larger than the difference: p > 0.05."""
    out = tmp_path / "exp"
    for seed, (lv, rv) in enumerate([(0.9, 1.1), (1.1, 0.9), (0.97, 1.0)]):
        fake_run(out, "arm2d", "learned", 4, seed, lv)
        fake_run(out, "arm2d", "random", 4, seed, rv)
    beats = _find(_rows(load_source(out).records), "learned beats random on every robot")
    assert beats.status == "missed (arm2d)"
    p = float(beats.measured.split("p = ")[1].split(" ")[0])
    assert p > 0.05


def test_tactile_ratios_of_the_paired_means(tmp_path):
    """grasp-shape: 0.04 / 0.2 = 0.2 <= 1/4 (met); grasp-stiffness: 0.1 / 0.18 = 0.556 > 1/2
    (missed); runs at tau 4 do not count."""
    out = tmp_path / "exp"
    planted = {"grasp-shape": (0.04, 0.2), "grasp-stiffness": (0.1, 0.18)}
    for problem, (lv, rv) in planted.items():
        for seed in range(3):
            kw = {"task": problem, "split_unit": "item"}
            fake_run(out, problem, "learned", 5, seed, lv, **kw)
            fake_run(out, problem, "random", 5, seed, rv, **kw)
            fake_run(out, problem, "learned", 4, seed, 100.0, **kw)
    rows = _rows(load_source(out).records)
    shape = _find(rows, "grasp-shape, tau = 5")
    assert shape.status == "met" and "= 0.2 (n = 3)" in shape.measured
    assert shape.held_out == "held-out items"
    stiff = _find(rows, "grasp-stiffness, tau = 5")
    assert stiff.status == "missed" and "= 0.556 (n = 3)" in stiff.measured
    # grasp problems are not robots: the proprioception targets have nothing to read.
    assert _find(rows, "learned beats random on every robot").missing == "no proprioception runs"
    assert split_table(load_source(out).records) == ""


def test_targets_on_trajectory_split_runs_say_so(tmp_path):
    robots = {"arm2d": {"learned": 0.5, "random": 1.0, "full": 0.3}}
    out = _grid(tmp_path / "exp", robots, split_unit="trajectory")
    rows = _rows(load_source(out).records)
    beats = _find(rows, "learned beats random on every robot")
    assert beats.status == "met, not on held-out restarts"
    assert beats.held_out == "not on held-out restarts (arm2d)"
    assert _find(rows, "learned closes").status == "met, not on held-out restarts"
    assert "| arm2d | trajectory (15 runs) | no |" in split_table(load_source(out).records)


def test_targets_table_is_in_the_report_and_the_same_from_the_archive(tmp_path):
    robots = {"arm2d": {"learned": 0.5, "random": 1.0, "full": 0.3}}
    out = _grid(tmp_path / "exp", robots)
    dest = write_archive(out, tmp_path / "arch")
    md = tables_markdown(load_source(out))
    assert md == tables_markdown(load_source(dest))
    targets = md.split("## Targets (issue 17)", 1)[1]
    assert format_targets(load_source(dest).records) in targets
    assert "| learned beats random by >= 30 % on arm2d | arm2d: +50.0 % (n = 6) | met |" in md
    assert "How each robot's runs were split:" in targets


@pytest.mark.parametrize("value", [0.5, 0.75])
def test_margin_is_the_ratio_of_the_paired_means(tmp_path, value):
    """The margin uses `stats.improvement` (ratio of the paired means): learned [v, 2v] vs
    random [1, 2] is 1 - v exactly, met at 50 % and missed at 25 % against 30 %."""
    out = tmp_path / "exp"
    for seed, scale in enumerate((1.0, 2.0)):
        fake_run(out, "arm2d", "learned", 4, seed, value * scale)
        fake_run(out, "arm2d", "random", 4, seed, scale)
    row = _find(_rows(load_source(out).records), "learned beats random by >= 30 % on arm2d")
    assert row.measured == f"arm2d: {100 * (1 - value):+.1f} % (n = 2)"
    assert row.status == ("met" if 1 - value >= 0.3 else "missed (arm2d)")
    assert np.isclose(1 - value, float(row.measured.split()[1]) / 100)
