"""Grasp datasets: determinism across workers, resume after kill -9, verification."""

from __future__ import annotations

import hashlib
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import zarr

from softsense.cli import main
from softsense.data import DatasetError, generate, open_dataset, verify
from softsense.data.grasp import PROFILES, SHAPE_CLASSES

from .store_helpers import assert_stores_identical, kill_after_first_item

SMOKE_SHAPE = ["data", "generate", "grasp-shape", "--profile", "smoke"]
FIELDS = ("readings", "label", "object_size", "object_offset", "object_E", "checksum", "done")


def _arrays(path) -> dict[str, np.ndarray]:
    store = open_dataset(path)
    return {name: store.load(name) for name in FIELDS}


def _tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(path)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The grasp-shape smoke dataset generated in this process, one worker."""
    path = tmp_path_factory.mktemp("data") / "ref"
    generate("grasp-shape", str(path), profile="smoke", workers=1, progress=False)
    return path


def test_smoke_grasp_shape_content(reference):
    a = _arrays(reference)
    prof = PROFILES["smoke"]
    n = prof.per_class * len(SHAPE_CLASSES)
    assert a["readings"].shape == (n, prof.frames, prof.candidates, 4)
    assert np.all(a["done"] == 1) and np.all(np.isfinite(a["readings"]))
    assert np.bincount(a["label"].astype(int)).tolist() == [prof.per_class] * 4
    none = a["label"] == SHAPE_CLASSES.index("none")
    assert np.all(a["object_size"][none] == 0)
    lo, hi = prof.size_range
    assert np.all((a["object_size"][~none] >= lo) & (a["object_size"][~none] <= hi))
    # The gripper closes: its strain readings grow from the first frame to the last.
    strain = np.abs(a["readings"][..., :2]).mean(axis=(2, 3))
    assert np.all(strain[:, -1] > 5 * strain[:, 0])
    assert verify(str(reference))["verified"]


def test_identical_for_any_number_of_workers(reference, tmp_path):
    path = tmp_path / "two"
    generate("grasp-shape", str(path), profile="smoke", workers=2, progress=False)
    assert_stores_identical(reference, path)


def test_resume_after_kill_9_gives_the_uninterrupted_dataset(reference, tmp_path):
    path = tmp_path / "killed"
    args = [*SMOKE_SHAPE, "--out", str(path), "--workers", "1"]
    n = PROFILES["smoke"].per_class * len(SHAPE_CLASSES)
    assert kill_after_first_item(args, path) < n
    # Simulate the worst moment too: an item half written (data present, no done flag).
    store = open_dataset(path)
    todo = int(np.nonzero(~store.done_mask())[0][0])
    zarr.open_group(str(path), mode="r+")["readings"][todo] = 123.0
    with pytest.raises(DatasetError, match="not generated yet"):
        verify(str(path))
    assert main(args) == 0
    assert_stores_identical(reference, path)


def test_other_settings_never_overwrite(reference, tmp_path):
    before = _tree_digest(reference)
    with pytest.raises(DatasetError, match=r"different settings \(seed: stored 0, asked 1\).*not"):
        generate("grasp-shape", str(reference), profile="smoke", seed=1, workers=1, progress=False)
    with pytest.raises(DatasetError, match="different kind"):
        generate("grasp-stiffness", str(reference), profile="smoke", workers=1, progress=False)
    assert _tree_digest(reference) == before
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        generate("grasp-shape", str(tmp_path / "junk"), profile="smoke", progress=False)


def test_a_kinds_settings_hold_only_what_shapes_its_data(monkeypatch, reference):
    """Changing the stiffness range leaves shape datasets valid, but not stiffness ones."""
    from dataclasses import replace

    from softsense.data import grasp

    prof = grasp.PROFILES["smoke"]
    other = replace(prof, log10_E_range=(0.0, 1.0))
    assert grasp.profile_settings("grasp-shape", other) == grasp.profile_settings(
        "grasp-shape", prof
    )
    assert grasp.profile_settings("grasp-stiffness", other) != grasp.profile_settings(
        "grasp-stiffness", prof
    )
    # The reference shape store reopens under the changed profile (nothing left to do).
    monkeypatch.setitem(grasp.PROFILES, "smoke", other)
    store = generate("grasp-shape", str(reference), profile="smoke", workers=1, progress=False)
    assert store.done_mask().all()


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_verify_detects_corruption_without_writing(reference, tmp_path):
    bad = _copy(reference, tmp_path / "corrupt")
    chunk = next(
        p for p in sorted((bad / "readings").rglob("*")) if p.is_file() and p.name != "zarr.json"
    )
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    before = _tree_digest(bad)
    with pytest.raises(DatasetError, match="unreadable|checksum mismatch"):
        verify(str(bad))
    assert _tree_digest(bad) == before  # verify writes nothing
    assert main(["data", "verify", str(bad)]) == 1


def test_verify_reports_missing_arrays_and_truncated_stores(reference, tmp_path):
    import shutil

    missing = _copy(reference, tmp_path / "missing")
    shutil.rmtree(missing / "label")
    with pytest.raises(DatasetError, match="array 'label' is missing"):
        verify(str(missing))
    truncated = _copy(reference, tmp_path / "truncated")
    (truncated / "zarr.json").unlink()
    with pytest.raises(DatasetError, match="not a readable Zarr store|not a softsense dataset"):
        verify(str(truncated))
    with pytest.raises(DatasetError, match="no such dataset"):
        verify(str(tmp_path / "nothing"))


def test_cli_inspect_and_stiffness_generation(tmp_path, capsys):
    path = tmp_path / "stiff"
    assert (
        main(
            [
                "data",
                "generate",
                "grasp-stiffness",
                "--profile",
                "smoke",
                "--out",
                str(path),
                "--workers",
                "1",
            ]
        )
        == 0
    )
    labels = open_dataset(path).load("label")
    lo, hi = PROFILES["smoke"].log10_E_range
    assert np.all((labels >= lo) & (labels <= hi)) and np.ptp(labels) > 0.5
    E = open_dataset(path).load("object_E")
    np.testing.assert_allclose(np.log10(E), labels, rtol=1e-5)
    capsys.readouterr()
    png = tmp_path / "stiff.png"
    assert main(["data", "inspect", str(path), "--picture", str(png)]) == 0
    assert '"kind": "grasp-stiffness"' in capsys.readouterr().out
    assert iio.imread(png).std() > 1.0
    assert main(["data", "generate", "motion", "--out", str(tmp_path / "m")]) == 2


def test_generation_and_experiment_runs_on_a_real_local_ray_instance(reference, tmp_path):
    """Ray tasks give the same store as the local pool (item seeds, not worker order), and
    experiment runs on Ray give the metrics of local runs (one Ray instance for both, to keep
    the suite short)."""
    import ray

    from softsense.experiments import GridConfig, run_grid
    from softsense.experiments.layout import finished_runs, read_json

    def grid(out, ray_address=None):
        g = GridConfig(
            robots=[], budgets=[3], methods=["random", "qr"], seeds=1, profile="smoke",
            out=str(out), data_dir=str(tmp_path / "data"), tasks=["grasp-shape"],
            run={"epochs": 1, "warmup_epochs": 0, "max_sparsify_epochs": 1},
        )  # fmt: skip
        run_grid(g, workers=1, ray=ray_address, progress=False)
        return {p.relative_to(out): read_json(p / "metrics.json") for p in finished_runs(out)}

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        path = tmp_path / "ray"
        generate("grasp-shape", str(path), profile="smoke", ray="auto", progress=False)
        assert ray.is_initialized()
        on_ray = grid(tmp_path / "exp-ray", "auto")
    finally:
        ray.shutdown()
    assert_stores_identical(reference, path)
    local = grid(tmp_path / "exp-local")
    assert len(on_ray) == 2 and on_ray.keys() == local.keys()
    for key, metrics in local.items():
        for name, value in metrics.items():
            if name != "wall_s":
                assert on_ray[key][name] == value, (key, name)


def _ball_readings(log10_e: float, size: float) -> np.ndarray:
    """Readings of one noise-free quick-profile grasp of a centred ball (T, N, 4)."""
    from dataclasses import replace

    from softsense.data.grasp import simulate_item

    prof = replace(PROFILES["quick"], actuator_noise=0.0)
    params = {"shape": "ball", "label": log10_e, "size": size, "offset": 0.0}
    return simulate_item("grasp-stiffness", prof, params | {"E": 10.0**log10_e, "noise_seed": 0})[
        "readings"
    ]


def test_stiffness_range_is_one_the_gripper_can_feel():
    """A quarter decade changes the readings at both ends of the stiffness range, for the
    smallest and largest ball -- unlike below ~10^2.6 Pa, where the ball slumps under its own
    weight below the fingertips and (for a small ball) every grasp records the same readings."""
    lo, hi = PROFILES["paper"].log10_E_range
    small, large = PROFILES["paper"].size_range

    def change(a: float, b: float, size: float) -> float:
        return float(np.sqrt(((_ball_readings(a, size) - _ball_readings(b, size)) ** 2).mean()))

    for size in (small, large):
        assert change(lo, lo + 0.25, size) > 1e-2
    assert change(hi - 0.25, hi, (small + large) / 2) > 1e-2
    # The paper's soft end (in SI units, with this gripper) is indistinguishable.
    assert change(1.0, 2.0, small) < 1e-3
