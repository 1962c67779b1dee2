"""Statistics and the report over a synthetic experiment folder with planted numbers."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from PIL import Image
from scipy import stats as sps

from softsense.experiments.layout import read_json, run_dir, write_json
from softsense.experiments.report import format_table, markdown_to_html, write_report
from softsense.experiments.stats import aggregate, compare, gap_closed, load_runs
from softsense.robots import make_robot
from softsense.sensing import choose_candidates

N = 40  # candidates per robot (small: the pictures stay quick)
TAU = 4
SEEDS = (0, 1, 2)
# Planted headline errors per robot, method and seed: learned clearly beats the baselines.
VALUES = {
    "arm2d": {
        "learned": [0.50, 0.52, 0.49],
        "random": [1.00, 1.10, 0.95],
        "qr": [0.80, 0.85, 0.78],
        "full": [0.30, 0.31, 0.29],
    },
    "biped2d": {
        "learned": [0.60, 0.62, 0.59],
        "random": [0.90, 0.97, 0.92],
        "qr": [0.70, 0.73, 0.69],
        "full": [0.40, 0.41, 0.42],
    },
}


def write_run(
    out,
    robot: str,
    method: str,
    tau: int,
    seed: int,
    value: float,
    *,
    theta: bool = False,
    traversal: bool = False,
    done: bool = True,
):
    """One run folder exactly as `softsense.experiments.layout` describes it."""
    path = run_dir(out, robot, method, tau, seed)
    path.mkdir(parents=True)
    x = make_robot(robot).x
    cand = choose_candidates(len(x), N, seed=0)
    rng = np.random.default_rng(seed)
    indices = sorted(rng.choice(N, tau, replace=False).tolist()) if tau < N else list(range(N))
    epochs = 12 if method == "learned" else 10
    write_json(
        path / "config.json",
        {"robot": robot, "method": method, "budget": tau, "seed": seed, "epochs": epochs},
    )
    write_json(
        path / "placement.json",
        {
            "indices": indices,
            "budget": tau,
            "strategy": method,
            "robot": robot,
            "rest_positions": x[cand[indices]].round(6).tolist(),
            "settings": {},
        },
    )
    # Validation error decays towards the planted value; the curve is what the plot averages.
    val = (value * (1 + 2 * np.exp(-np.arange(epochs) / 3))).tolist()
    write_json(
        path / "curves.json",
        {
            "train_loss": val,
            "train_error": val,
            "val_error": val,
            "test_error": val,
            "phase": [0] * 2 + [1] * 4 + [2] * (epochs - 6)
            if method == "learned"
            else [2] * epochs,
        },
    )
    write_json(
        path / "metrics.json",
        {
            "min_test_error": value - 0.01,
            "test_error_at_best_val": value,
            "best_val_error": value,
            "best_epoch": epochs - 1,
            "train_error": value / 2,
            "final_test_error": value,
            "test_position_rmse_mm": 10 * value,
            "contributions": [value + 0.1 * (k + 1) for k in range(tau)],
            "epochs": epochs,
            "wall_s": 1.0,
        },
    )
    if theta:
        th = np.full((epochs, N), 0.5, np.float32)
        th[:, indices] = np.linspace(0.5, 1.0, epochs)[:, None]
        th[:, np.setdiff1d(np.arange(N), indices)] = np.linspace(0.5, 0.0, epochs)[:, None]
        np.save(path / "theta.npy", th)
    if traversal:
        rest = x[cand] - x[cand].mean(axis=0)
        values = np.linspace(-1.0, 1.0, 3)
        shift = np.zeros((2, 3, 1, 2))
        shift[0, :, 0, 0] = 0.02 * values
        shift[1, :, 0, 1] = 0.02 * values
        np.savez(
            path / "latent_traversal.npz",
            positions=(rest[None, None] + shift).astype(np.float32),
            values=values,
            rest=rest,
        )
    if done:
        (path / "done").write_text("")
    return path


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """2 robots x {learned, random, qr, full} x 3 seeds, plus two unfinished runs.

    Only arm2d's learned runs have theta and arm2d seed 0 a latent traversal, so biped2d
    exercises the missing-file paths.
    """
    out = tmp_path_factory.mktemp("exp")
    for robot, by_method in VALUES.items():
        for method, values in by_method.items():
            tau = N if method == "full" else TAU
            for seed, v in zip(SEEDS, values):
                learned_arm = robot == "arm2d" and method == "learned"
                write_run(
                    out,
                    robot,
                    method,
                    tau,
                    seed,
                    v,
                    theta=learned_arm,
                    traversal=learned_arm and seed == 0,
                )
    # Unfinished: no ``done``; their absurd numbers must not reach any statistic.
    write_run(out, "arm2d", "learned", TAU, 3, 100.0, done=False)
    write_run(out, "biped2d", "random", TAU, 7, 100.0, done=False)
    return out


def _row(rows, robot, tau, method):
    (row,) = [r for r in rows if (r.robot, r.tau, r.method) == (robot, tau, method)]
    return row


def test_load_runs_ignores_unfinished(grid):
    records = load_runs(grid)
    assert len(records) == 2 * 4 * 3
    assert all(r.metric("test_error_at_best_val") < 100 for r in records)
    learned = [r for r in records if r.robot == "arm2d" and r.method == "learned"]
    assert sorted(r.seed for r in learned) == list(SEEDS)
    assert all(r.theta is not None and r.theta.shape == (12, N) for r in learned)
    assert [r.traversal_path is not None for r in sorted(learned, key=lambda r: r.seed)] == [
        True,
        False,
        False,
    ]
    assert all(r.rest_positions.shape == (TAU, 2) for r in learned)
    assert len(learned[0].curves["val_error"]) == 12


def test_damaged_finished_run_is_skipped_with_a_warning(tmp_path):
    write_run(tmp_path, "arm2d", "random", TAU, 0, 1.0)
    bad = write_run(tmp_path, "arm2d", "random", TAU, 1, 1.0)
    (bad / "metrics.json").write_text("{not json")
    with pytest.warns(RuntimeWarning, match="seed1"):
        records = load_runs(tmp_path)
    assert [r.seed for r in records] == [0]


@pytest.mark.parametrize("metric", ["test_error_at_best_val", "min_test_error"])
def test_aggregate_matches_numpy(grid, metric):
    rows = aggregate(load_runs(grid), metric)
    assert len(rows) == 2 * 4
    offset = 0.01 if metric == "min_test_error" else 0.0
    for robot, by_method in VALUES.items():
        for method, values in by_method.items():
            v = np.asarray(values) - offset
            row = _row(rows, robot, N if method == "full" else TAU, method)
            assert row.n == 3
            assert row.seeds == SEEDS
            np.testing.assert_allclose(row.values, v)
            assert row.mean == pytest.approx(np.mean(v), rel=1e-12)
            assert row.std == pytest.approx(np.std(v, ddof=1), rel=1e-12)


def test_single_seed_has_zero_std(tmp_path):
    write_run(tmp_path, "arm2d", "random", TAU, 0, 0.7)
    (row,) = aggregate(load_runs(tmp_path))
    assert (row.n, row.mean, row.std) == (1, 0.7, 0.0)


def test_compare_is_scipys_paired_t_test(grid):
    comps = compare(load_runs(grid))
    # Baselines per robot: random and qr (full never shares learned's tau).
    assert {(c.robot, c.baseline) for c in comps} == {
        (r, b) for r in VALUES for b in ("random", "qr")
    }
    for c in comps:
        ref = np.asarray(VALUES[c.robot]["learned"])
        base = np.asarray(VALUES[c.robot][c.baseline])
        expected = sps.ttest_rel(ref, base)
        assert c.n == 3 and c.tau == TAU
        assert c.p == pytest.approx(expected.pvalue, rel=1e-10)
        assert c.t == pytest.approx(expected.statistic, rel=1e-10)
        assert c.p < 0.05  # the planted difference is significant
        assert c.better
        # Issue 17: one definition of improvement, the ratio of the paired means.
        assert c.improvement == pytest.approx((base.mean() - ref.mean()) / base.mean(), rel=1e-12)
        assert c.improvement != pytest.approx(np.mean((base - ref) / base), rel=1e-6)


def test_compare_pairs_only_shared_seeds(tmp_path):
    # learned has seeds 0, 1, 2; random only 1 and 2 -> two pairs.
    for seed, v in zip(SEEDS, [0.5, 0.6, 0.55]):
        write_run(tmp_path, "arm2d", "learned", TAU, seed, v)
    for seed, v in [(1, 0.9), (2, 1.0)]:
        write_run(tmp_path, "arm2d", "random", TAU, seed, v)
    write_run(tmp_path, "arm2d", "qr", TAU, 2, 0.8)  # one pair: no test
    comps = {c.baseline: c for c in compare(load_runs(tmp_path))}
    assert comps["random"].n == 2
    assert comps["random"].pairs == ((TAU, 1), (TAU, 2))
    assert comps["random"].p == pytest.approx(sps.ttest_rel([0.6, 0.55], [0.9, 1.0]).pvalue)
    assert comps["qr"].n == 1 and math.isnan(comps["qr"].p)
    assert comps["qr"].improvement == pytest.approx((0.8 - 0.55) / 0.8)


def test_compare_pooled_pairs_by_tau_and_seed(grid):
    records = load_runs(grid)
    pooled = {(c.robot, c.baseline): c for c in compare(records, pooled=True)}
    c = pooled[("arm2d", "random")]
    assert c.tau is None and c.n == 3
    assert c.p == pytest.approx(
        sps.ttest_rel(VALUES["arm2d"]["learned"], VALUES["arm2d"]["random"]).pvalue
    )


def test_gap_closed_hand_computed(grid):
    gaps = {(g.robot, g.tau, g.method): g for g in gap_closed(load_runs(grid))}
    assert all(g.method != "full" for g in gaps.values())
    # arm2d: random 1.01667, qr 0.81, full 0.30 -> (1.01667 - 0.81) / (1.01667 - 0.30)
    rnd, qr, full = np.mean([1.0, 1.1, 0.95]), np.mean([0.8, 0.85, 0.78]), 0.30
    assert gaps[("arm2d", TAU, "qr")].value == pytest.approx((rnd - qr) / (rnd - full))
    learned = np.mean(VALUES["biped2d"]["learned"])
    rnd_b, full_b = np.mean(VALUES["biped2d"]["random"]), 0.41
    assert gaps[("biped2d", TAU, "learned")].value == pytest.approx(
        (rnd_b - learned) / (rnd_b - full_b)
    )
    assert gaps[("arm2d", TAU, "random")].value == 0.0


def test_gap_closed_is_nan_without_full_or_random(tmp_path):
    write_run(tmp_path, "arm2d", "learned", TAU, 0, 0.5)
    write_run(tmp_path, "arm2d", "random", TAU, 0, 1.0)
    write_run(tmp_path, "biped2d", "learned", TAU, 0, 0.5)
    write_run(tmp_path, "biped2d", "full", N, 0, 0.3)
    gaps = {(g.robot, g.method): g.value for g in gap_closed(load_runs(tmp_path))}
    assert math.isnan(gaps[("arm2d", "learned")])  # no full
    assert math.isnan(gaps[("biped2d", "learned")])  # no random


def _cell(values) -> str:
    return f"{np.mean(values):.3g} ± {np.std(values, ddof=1):.3g}"


def test_format_table_bolds_the_best_placement(grid):
    table = format_table(load_runs(grid))
    lines = table.splitlines()
    assert lines[0] == "| robot | tau | learned | random | qr | full (all candidates) |"
    arm = next(line for line in lines if line.startswith("| arm2d | 4 |"))
    v = VALUES["arm2d"]
    assert arm == (
        f"| arm2d | 4 | **{_cell(v['learned'])}** | {_cell(v['random'])} | {_cell(v['qr'])} "
        f"| {_cell(v['full'])} |"
    )
    assert len(lines) == 2 + 2  # header, separator, one row per robot at tau 4


def test_write_report(grid):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        md_path = write_report(grid)
    failed = [str(w.message) for w in caught if "failed" in str(w.message)]
    assert not failed, failed
    assert md_path == grid / "report.md"
    md = md_path.read_text()
    html = (grid / "report.html").read_text()
    for robot, v in VALUES.items():
        assert f"**{_cell(v['learned'])}**" in md
        assert f"<strong>{_cell(v['learned'])}</strong>" in html
        assert _cell(v["random"]) in md and _cell(v["random"]) in html
        # The paper-metric table too.
        assert _cell(np.asarray(v["learned"]) - 0.01) in md
        assert f"## {robot}" in md
    p = sps.ttest_rel(VALUES["arm2d"]["learned"], VALUES["arm2d"]["random"]).pvalue
    assert f"{p:.2e}" in md or f"{p:.3f}" in md
    assert "2 unfinished (ignored)" in md
    # Issue 17: one definition of improvement, written above the tables that use it.
    assert "improvement = (mean baseline - mean learned) / mean baseline" in md
    assert "## Gap closed, all budgets pooled per robot" in md
    # biped2d has neither theta nor a traversal: one-line notes instead of figures.
    assert "_No learned run of biped2d saved theta._" in md
    assert "_No learned run of biped2d wrote a latent traversal._" in md
    assert "Could not" not in md

    pngs = sorted((grid / "report_files").glob("*.png"))
    names = {p.name for p in pngs}
    assert "arm2d_tau4_convergence.png" in names
    assert "arm2d_tau4_seed0_theta.png" in names
    assert "arm2d_tau4_seed0_traversal.png" in names
    assert "arm2d_tau4_seed0_contributions.png" in names
    assert {f"{r}_{m}_tau4_seed0_placement.png" for r in VALUES for m in ("learned", "qr")} <= names
    for png in pngs:
        assert f"report_files/{png.name}" in md and f'src="report_files/{png.name}"' in html
        with Image.open(png) as im:
            im.load()  # decodes the whole image
            assert im.size[0] > 50 and im.size[1] > 50
    assert html.startswith("<!DOCTYPE html>") and "<table>" in html


def test_report_without_optional_files_or_runs(tmp_path):
    # Nothing at all: a report that says so.
    md = write_report(tmp_path / "empty").read_text()
    assert "No finished runs" in md
    # A learned run without theta, traversal, contributions or rest positions.
    path = write_run(tmp_path / "bare", "arm2d", "learned", TAU, 0, 0.5)
    placement = read_json(path / "placement.json")
    placement["rest_positions"] = None  # a hand-written placement may lack them
    write_json(path / "placement.json", placement)
    metrics = read_json(path / "metrics.json")
    del metrics["contributions"]
    write_json(path / "metrics.json", metrics)
    write_run(tmp_path / "bare", "arm2d", "random", TAU, 0, 1.0)
    md = write_report(tmp_path / "bare").read_text()
    assert "no rest positions" in md
    assert "_No learned run of arm2d recorded contributions._" in md
    assert "_No learned run of arm2d wrote a latent traversal._" in md
    assert (tmp_path / "bare" / "report.html").exists()


def test_markdown_to_html_basics():
    html = markdown_to_html("# T\n\n| a | b |\n|---|---|\n| **1** | ![x](f.png) |\n\n- one\n")
    assert "<h1>T</h1>" in html
    assert "<th>a</th>" in html and "<td><strong>1</strong></td>" in html
    assert '<img src="f.png" alt="x"' in html
    assert "<ul><li>one</li></ul>" in html


def test_markdown_to_html_escapes_raw_html_and_nests_inline_markup():
    # Run names and error texts reach the report verbatim: markup in them stays text.
    html = markdown_to_html(
        "_Could not draw x: <script>alert(1)</script> & <b>more</b>_\n\n"
        "| a | b |\n|:---|---:|\n| `x` | **bold _it_** |\n"
    )
    body = html.split("<body>", 1)[1]
    assert "<script>" not in body and "<b>" not in body
    assert "&lt;script&gt;alert(1)&lt;/script&gt; &amp; &lt;b&gt;more&lt;/b&gt;" in body
    assert "<strong>bold <em>it</em></strong>" in body
    assert '<td style="text-align:left"><code>x</code></td>' in body


def test_report_html_tags_are_balanced(grid):
    from html.parser import HTMLParser

    write_report(grid)
    void = {"meta", "img", "br", "hr", "input", "link"}

    class Balance(HTMLParser):
        def __init__(self):
            super().__init__()
            self.stack, self.errors, self.images = [], [], 0

        def handle_starttag(self, tag, attrs):
            if tag == "img":
                self.images += 1
            if tag not in void:
                self.stack.append(tag)

        def handle_endtag(self, tag):
            if not self.stack or self.stack.pop() != tag:
                self.errors.append(tag)

    parser = Balance()
    parser.feed((grid / "report.html").read_text())
    assert parser.errors == [] and parser.stack == []
    md = (grid / "report.md").read_text()
    assert parser.images == md.count("![") > 0


# ----------------------------------------------------------------------------- issue 17 tables


def _curve_grids(tmp_path):
    """Three grids of a learning curve (train_restarts 2, 4 and 0 = all 12 restarts), each its
    own folder as `softsense experiment --train-restarts K --out DIR_K` writes them: elephant2d
    learned and random at tau 5, seeds 0 and 1; the error falls as the data grows."""
    from .test_archive import fake_run

    dirs = []
    for k, size, learned in ((2, 2, 0.8), (4, 4, 0.6), (0, 12, 0.4)):
        out = tmp_path / f"curve_k{k}"
        for seed in (0, 1):
            for method, value in (("learned", learned), ("random", learned + 0.3)):
                fake_run(out, "elephant2d", method, 5, seed, value + 0.01 * seed,
                         train_restarts=k, split_train_size=size)  # fmt: skip
        dirs.append(out)
    return dirs


def test_learning_curve_table_from_several_folders_and_their_archive(tmp_path):
    from softsense.experiments.archive import load_sources, write_archive
    from softsense.experiments.report import tables_markdown

    dirs = _curve_grids(tmp_path)
    md = tables_markdown(dirs)
    curve = md.split("## Learning curve", 1)[1].split("\n## ", 1)[0]
    table = curve.split("### elephant2d, learned, tau = 5", 1)[1].split("###", 1)[0]
    header = "| training restarts | train_restarts | n | network | mean, no sensors | "
    header += "ridge, own sensors | 1-NN, all candidates |"
    assert header in table
    # fake_run's references: mean 0.9 + 0.01 seed, ridge 1.1 x the network, 1-NN(all) 0.7.
    assert "| 2 | 2 | 2 | 0.805 ± 0.00707 | 0.905 ± 0.00707 | 0.886 ± 0.00778 | 0.7 ± 0 |" in table
    assert "| 4 | 4 | 2 | 0.605 ± 0.00707 |" in table
    assert "| 12 | 0 (all) | 2 | 0.405 ± 0.00707 |" in table
    assert table.index("| 2 | 2 |") < table.index("| 4 | 4 |") < table.index("| 12 | 0 (all) |")
    assert "### elephant2d, random, tau = 5" in curve
    # Every other table reads the main data size only (train_restarts 0: all restarts).
    table1 = md.split("## Table I:", 1)[1].split("\n## ", 1)[0]
    assert "| elephant2d | 5 | **0.405 ± 0.00707** | 0.705 ± 0.00707 |" in table1
    assert "- train_restarts: 0 (all), 2, 4; the learning curve sets them side by side" in md
    # One archive of the three folders gives the same Markdown, byte for byte.
    dest = write_archive(dirs, tmp_path / "results" / "curve")
    assert tables_markdown(dest) == md
    assert tables_markdown(load_sources([dest])) == md
    header_row = (dest / "runs.csv").read_text().splitlines()[0].split(",")
    assert "config.train_restarts" in header_row
    meta = read_json(dest / "grid.json")
    assert meta["runs"] == 12 and isinstance(meta["grid"], list) and len(meta["grid"]) == 3
    # The folders in another order: the same text.
    assert tables_markdown(dirs[::-1]) == md


def test_one_grid_always_archives_train_restarts_and_has_no_curve(tmp_path):
    from softsense.experiments.archive import write_archive
    from softsense.experiments.report import tables_markdown

    dirs = _curve_grids(tmp_path)
    dest = write_archive(dirs[0], tmp_path / "arch")
    rows = (dest / "runs.csv").read_text().splitlines()
    column = rows[0].split(",").index("config.train_restarts")
    assert {r.split(",")[column] for r in rows[1:]} == {"2"}  # shared, still a column
    md = tables_markdown(dest)
    assert "## Learning curve" not in md and "train_restarts:" not in md


def test_two_folders_holding_the_same_run_are_refused(tmp_path):
    from softsense.experiments.archive import load_sources

    from .test_archive import fake_run

    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        fake_run(out, "arm2d", "learned", 4, 0, 0.5)
    with pytest.raises(ValueError, match="is in both") as err:
        load_sources([a, b])
    assert "\n" not in str(err.value) and "--train-restarts" in str(err.value)
    with pytest.raises(ValueError, match="no folder given"):
        load_sources([])


def test_learning_curve_figure_in_the_folder_report(tmp_path):
    dirs = _curve_grids(tmp_path)
    md = write_report(dirs, path=tmp_path / "curve_report" / "report.md").read_text()
    assert "## Learning curves" in md
    png = tmp_path / "curve_report" / "report_files" / "elephant2d_tau5_learning_curve.png"
    assert "](report_files/elephant2d_tau5_learning_curve.png)" in md
    assert Image.open(png).size[0] > 100


ROBUST = ("noise_1", "noise_5", "noise_10", "dropout_mean", "dropout_worst", "bias_10")


def test_table_iv_rows_per_problem_and_tau(tmp_path):
    from softsense.experiments.report import tables_markdown

    from .test_archive import fake_run

    out = tmp_path / "exp"
    for seed in (0, 1):
        for method, base in (("learned", 0.5), ("random", 1.0)):
            rob = {k: base + 0.1 * (i + 1) + 0.02 * seed for i, k in enumerate(ROBUST)}
            fake_run(out, "arm2d", method, 5, seed, base, robustness=rob)
        fake_run(out, "arm2d", "qr", 5, seed, 0.8)  # no robustness: no row
        fake_run(out, "arm2d", "learned", 4, seed, 0.6)  # tau 4 has none: no table
    md = tables_markdown(out)
    table4 = md.split("## Table IV: robustness", 1)[1].split("\n## ", 1)[0]
    assert "### arm2d, tau = 5" in table4 and "tau = 4" not in table4
    header = "| method | clean | noise 1 % | noise 5 % | noise 10 % | dropout (mean) | "
    header += "dropout (worst) | bias 10 % |"
    assert header in table4
    row = "| learned | 0.5 ± 0 | 0.61 ± 0.0141 | 0.71 ± 0.0141 | 0.81 ± 0.0141 | 0.91 ± 0.0141 "
    row += "| 1.01 ± 0.0141 | 1.11 ± 0.0141 |"
    assert row in table4
    assert "| random | 1 ± 0 | 1.11 ± 0.0141 |" in table4 and "| qr |" not in table4
    plain = tmp_path / "plain"
    fake_run(plain, "arm2d", "learned", 5, 0, 0.5)
    assert "Table IV" not in tables_markdown(plain)


def test_ablations_are_labelled_and_have_their_own_table(tmp_path):
    from softsense.experiments.report import tables_markdown

    from .test_archive import fake_run

    out = tmp_path / "exp"
    for seed, w in enumerate((0.0, 0.01, -0.02)):
        fake_run(out, "arm2d", "learned", 5, seed, 0.5 + w, phase1_rounded=2 + seed)
        fake_run(out, "arm2d", "greedy_only", 5, seed, 0.7 + 2 * w, phase1_rounded=0)
        fake_run(out, "arm2d", "learned_theta", 5, seed, 0.4 + w, phase1_rounded=5)
        fake_run(out, "arm2d", "random", 5, seed, 1.0 + w)
    md = tables_markdown(out)
    table3 = md.split("## Table III: all budgets pooled", 1)[1].split("\n## ", 1)[0]
    assert "| arm2d | learned_theta (ablation) | 3 | 0.497 | 0.397 | -25.2 % |" in table3
    assert "| arm2d | greedy_only (ablation) | 3 | 0.497 | 0.693 | +28.4 % |" in table3
    assert "| arm2d | random | 3 |" in table3  # not an ablation: no label
    ablations = md.split("## Ablations: learned vs its ablations", 1)[1].split("\n## ", 1)[0]
    assert "random" not in ablations.split("|---|", 1)[1]
    assert "| arm2d | learned_theta (ablation) | 3 |" in ablations
    phase1 = md.split("## Phase 1's share of the placement", 1)[1].split("\n## ", 1)[0]
    assert "| arm2d | learned | 3 | 3 ± 1 | 5 |" in phase1
    assert "| arm2d | greedy_only | 3 | 0 ± 0 | 5 |" in phase1
    plain = tmp_path / "plain"
    fake_run(plain, "arm2d", "learned", 5, 0, 0.5)
    fake_run(plain, "arm2d", "random", 5, 0, 1.0)
    md = tables_markdown(plain)
    assert "## Ablations" not in md and "Phase 1's share" not in md


def test_the_report_command_takes_several_folders(tmp_path, capsys):
    """``softsense report DIR_2 DIR_4 DIR_0 --format markdown`` prints the tables of the
    folders as one (the learning curve), the same as `tables_markdown` of the list; and
    ``--archive`` of several folders writes one archive."""
    from softsense.cli import main
    from softsense.experiments.report import tables_markdown

    dirs = _curve_grids(tmp_path)
    assert main(["report", *map(str, dirs), "--format", "markdown"]) == 0
    out = capsys.readouterr().out
    assert out == tables_markdown(dirs) and "## Learning curve" in out
    dest = tmp_path / "results" / "curve"
    assert main(["report", *map(str, dirs), "--archive", str(dest), "--format", "markdown"]) == 0
    assert capsys.readouterr().out == out
    assert main(["report", str(dest), str(dirs[0]), "--archive", str(tmp_path / "x")]) == 2
    assert "is an archive already" in capsys.readouterr().err


def test_section_prints_only_the_named_tables(tmp_path, capsys):
    """``--section HEADING`` keeps the ``## `` sections whose heading starts with HEADING, in
    the report's order; a heading that matches nothing is a one-line error naming the
    sections there are."""
    from softsense.cli import main
    from softsense.experiments.report import select_sections, tables_markdown

    dirs = _curve_grids(tmp_path)
    md = tables_markdown(dirs)
    args = ["report", *map(str, dirs), "--format", "markdown"]
    assert main([*args, "--section", "Learning curve", "--section", "Table I:"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("## Table I:") and "## Learning curve" in out
    assert out.index("## Table I:") < out.index("## Learning curve")
    assert "## Table III" not in out and "# softsense experiment report" not in out
    assert out == select_sections(md, ["Table I:", "Learning curve"])
    table1 = md.split("## Table I:", 1)[1].split("\n## ", 1)[0].rstrip()
    assert select_sections(md, ["Table I:"]) == "## Table I:" + table1 + "\n"
    assert main([*args, "--section", "Table IX"]) == 2
    err = capsys.readouterr().err
    assert "no report section starts with 'Table IX'" in err and len(err.splitlines()) == 1
    assert main(["report", str(dirs[0]), "--section", "Table I:"]) == 2
    assert "add --format markdown" in capsys.readouterr().err
