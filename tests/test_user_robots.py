"""Your own robot (issue 18, item 1): `resolve_robot` and `robot_fingerprint`, motion data of
a spec robot (settings, body, resume rule, workers), the experiment grid on a user robot's
finished store, and the mesh flags of ``show`` and ``data generate``.

One smoke store of the starfish spec (examples/robots/starfish.toml) is shared by the module.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import trimesh  # a dependency of softsense: a missing one is a failure, not a skip
import zarr

from softsense.cli import main
from softsense.data import generate, open_dataset
from softsense.data.motion import PROFILES
from softsense.data.store import DatasetError
from softsense.experiments import GridConfig
from softsense.experiments.validation import validate_grid
from softsense.robots import (
    ROBOTS,
    Robot,
    is_library_robot,
    load_robot_spec,
    make_robot,
    resolve_robot,
    robot_fingerprint,
)
from softsense.viz import plots

from .store_helpers import assert_stores_identical

STARFISH = Path(__file__).resolve().parents[1] / "examples" / "robots" / "starfish.toml"
SMOKE = PROFILES["smoke"]
#: What a library robot's motion store records (no robot fingerprint, no body; sim_state since issue 19).
LIBRARY_SETTINGS = {"kind", "robot", "profile", "seed", "softsense", "generator", "sim_state"}
LIBRARY_META = {
    "robot",
    "candidates",
    "candidate_rest_positions",
    "channels",
    "controller",
    "profile",
}


def _one_line_error(excinfo) -> str:
    message = str(excinfo.value)
    assert message and "\n" not in message, message
    return message


def _box(path: Path, extents) -> Path:
    """A closed box mesh centred on the origin, written to ``path`` (.obj or .stl)."""
    trimesh.creation.box(extents=extents).export(path)
    return path


def _spec_copy(tmp_path: Path, old: str, new: str, name: str = "copy.toml") -> Path:
    """The starfish spec with ``old`` (which occurs once) replaced by ``new``."""
    text = STARFISH.read_text()
    assert text.count(old) == 1, old
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def _snapshot(folder: Path) -> dict:
    """Every file under ``folder``: its bytes and modification time."""
    return {
        str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def starfish_store(tmp_path_factory) -> Path:
    """The finished smoke motion store of the starfish spec, named as the grid reads it."""
    path = tmp_path_factory.mktemp("data") / "starfish-motion-smoke.zarr"
    generate("motion", str(path), profile="smoke", robot=STARFISH, workers=1, progress=False)
    return path


# ---------------------------------------------------------------------------------------------
# resolve_robot
# ---------------------------------------------------------------------------------------------


def test_resolve_library_spec_and_robot():
    arm = resolve_robot("arm2d")
    assert arm.name == "arm2d"
    assert robot_fingerprint(arm) == robot_fingerprint(make_robot("arm2d"))
    assert is_library_robot(arm)
    spec = resolve_robot(str(STARFISH))
    assert spec.name == "starfish" and spec.num_particles == 1371
    assert robot_fingerprint(spec) == robot_fingerprint(load_robot_spec(STARFISH))
    assert robot_fingerprint(resolve_robot(STARFISH)) == robot_fingerprint(spec)  # a Path
    assert not is_library_robot(spec)
    assert resolve_robot(spec) is spec
    with pytest.raises(ValueError) as e:
        resolve_robot(spec, spacing=0.01)
    assert "do not apply to a Robot" in _one_line_error(e)


def test_resolve_mesh_with_groups_clamp_scale_and_material(tmp_path):
    # A box in millimetres: 10 x 4 x 5 lattice points at 1 cm once scaled to metres.
    mesh = _box(tmp_path / "brick.obj", (100.0, 40.0, 50.0))
    h = 0.01
    robot = resolve_robot(mesh, spacing=h, scale=1e-3, youngs=1e5, groups=3, clamp="bottom")
    assert isinstance(robot, Robot) and robot.dim == 3 and robot.name == "brick"
    assert robot.num_particles == 10 * 4 * 5
    np.testing.assert_allclose(robot.extent, [0.1, 0.04, 0.05], atol=1e-9)
    # Clamped: exactly the lowest two lattice layers (within one spacing of the lowest point).
    layers = np.unique(robot.x[:, 1].round(9))
    assert len(layers) == 4
    np.testing.assert_array_equal(robot.clamped, np.isin(robot.x[:, 1].round(9), layers[:2]))
    assert np.all(robot.group[robot.clamped] == -1)  # clamped particles are passive
    # Three non-empty groups of equal count (within one particle) over the 100 free ones,
    # slabs along x (the longest horizontal axis), fibers along x.
    free = ~robot.clamped
    assert np.all(robot.group[free] >= 0)
    sizes = robot.group_sizes()
    assert robot.num_groups == 3 and sum(sizes) == int(free.sum()) == 100
    assert min(sizes) > 0 and max(sizes) - min(sizes) <= 1
    for j in range(2):
        assert robot.x[robot.group == j, 0].max() <= robot.x[robot.group == j + 1, 0].min()
    np.testing.assert_allclose(robot.fiber[robot.group >= 0], [[1.0, 0.0, 0.0]] * 100)
    assert np.all(robot.E == 1e5)  # youngs; the rest keep Material's defaults
    assert np.all(robot.nu == 0.3) and np.all(robot.density == 1000.0)
    free_body = resolve_robot(mesh, spacing=h, scale=1e-3)
    assert not free_body.clamped.any() and free_body.num_groups == 0
    assert np.all(free_body.E == 5e4)


def test_resolve_errors_are_one_line(tmp_path):
    mesh = _box(tmp_path / "brick.stl", (0.1, 0.04, 0.05))
    with pytest.raises(ValueError) as e:
        resolve_robot("octopus")
    message = _one_line_error(e)
    assert "unknown robot 'octopus'" in message
    assert all(name in message for name in ROBOTS)
    for missing in ("nothing.toml", "nothing.stl"):
        with pytest.raises(ValueError) as e:
            resolve_robot(tmp_path / missing)
        assert "does not exist" in _one_line_error(e)
    with pytest.raises(ValueError) as e:
        resolve_robot(mesh)
    assert "needs spacing (--spacing)" in _one_line_error(e)
    with pytest.raises(ValueError) as e:
        resolve_robot("arm2d", spacing=0.01)
    assert "library robot 'arm2d'" in _one_line_error(e)
    with pytest.raises(ValueError) as e:
        resolve_robot(STARFISH, groups=2)
    assert "spec file sets its own" in _one_line_error(e)
    with pytest.raises(ValueError) as e:
        resolve_robot(mesh, spacing=0.01, clamp="top")
    assert "bottom, none" in _one_line_error(e)
    with pytest.raises(ValueError) as e:
        resolve_robot(mesh, spacing=0.01, groups=0)
    assert "groups (--groups) must be an integer >= 1" in _one_line_error(e)
    # A mesh in mm read as metres at 1 cm: 1e4 x 4e3 x 5e3 lattice points, refused up front.
    big = _box(tmp_path / "mm.stl", (100.0, 40.0, 50.0))
    with pytest.raises(ValueError) as e:
        resolve_robot(big, spacing=0.01)
    message = _one_line_error(e)
    assert "lattice points" in message and "--scale 0.001" in message


# ---------------------------------------------------------------------------------------------
# robot_fingerprint
# ---------------------------------------------------------------------------------------------


def test_fingerprint_follows_the_simulation_not_the_name(tmp_path):
    robot = load_robot_spec(STARFISH)
    fp = robot_fingerprint(robot)
    assert fp.startswith("sha256:") and fp == robot_fingerprint(load_robot_spec(STARFISH))
    renamed = load_robot_spec(_spec_copy(tmp_path, 'name = "starfish"', 'name = "seastar"'))
    assert renamed.name == "seastar" and robot_fingerprint(renamed) == fp
    softer = load_robot_spec(_spec_copy(tmp_path, "E = 5.0e4", "E = 6.0e4"))
    assert robot_fingerprint(softer) != fp
    coarser = load_robot_spec(_spec_copy(tmp_path, "spacing = 0.00390625", "spacing = 0.004"))
    assert robot_fingerprint(coarser) != fp
    # One particle's material value or clamp, the rest unchanged.
    E = robot.E.copy()
    E[7] *= 1.01
    assert robot_fingerprint(replace(robot, E=E)) != fp
    clamped = robot.clamped.copy()
    clamped[7] = True
    assert robot_fingerprint(replace(robot, clamped=clamped)) != fp
    # The spacing alone (each particle's volume, so its mass), the particles where they were.
    assert robot_fingerprint(replace(robot, spacing=robot.spacing * 1.01)) != fp
    assert robot_fingerprint(replace(robot, name="other", meta={})) == fp


# ---------------------------------------------------------------------------------------------
# Motion data
# ---------------------------------------------------------------------------------------------


def test_spec_robot_store_records_its_robot_and_body(starfish_store):
    robot = load_robot_spec(STARFISH)
    store = open_dataset(starfish_store)
    assert store.done_mask().all() and store.items == SMOKE.restarts * SMOKE.iterations
    assert store.settings["robot"] == "starfish"
    assert store.settings["robot_fingerprint"] == robot_fingerprint(robot)
    assert set(store.settings) == LIBRARY_SETTINGS | {"robot_fingerprint"}
    body = np.asarray(store.meta["body_rest_positions"], np.float64)
    assert body.shape == (robot.num_particles, 2)  # 1371 <= the 5000 points a store keeps
    np.testing.assert_allclose(body, robot.x, atol=1e-6)
    assert store.meta["body_particles"] == robot.num_particles
    assert store.load("weights").shape[1] == robot.num_groups == 5
    np.testing.assert_array_equal(plots.body_positions("starfish", starfish_store), body)


def test_library_store_keeps_its_settings(tmp_path):
    by_name = tmp_path / "arm2d"
    generate("motion", str(by_name), profile="smoke", robot="arm2d", workers=1, progress=False)
    store = open_dataset(by_name)
    assert set(store.settings) == LIBRARY_SETTINGS and store.settings["robot"] == "arm2d"
    assert set(store.meta) == LIBRARY_META
    # The library robot as a Robot object is the same library robot.
    as_robot = tmp_path / "arm2d-robot"
    generate(
        "motion", str(as_robot), profile="smoke", robot=make_robot("arm2d"), workers=1,
        progress=False,
    )  # fmt: skip
    assert open_dataset(as_robot).settings == store.settings
    assert open_dataset(as_robot).meta == store.meta
    assert_stores_identical(by_name, as_robot)


def test_resume_refuses_another_robot_and_writes_nothing_for_the_same(starfish_store, tmp_path):
    path = tmp_path / "starfish.zarr"
    shutil.copytree(starfish_store, path)
    before = _snapshot(path)
    stiffer = _spec_copy(tmp_path, "E = 5.0e4", "E = 6.0e4", name="starfish.toml")
    with pytest.raises(DatasetError) as e:
        generate("motion", str(path), profile="smoke", robot=stiffer, workers=1, progress=False)
    message = _one_line_error(e)
    assert "fingerprint" in message and "was not changed" in message
    assert _snapshot(path) == before
    with pytest.raises(DatasetError) as e:  # the library robot of another name
        generate("motion", str(path), profile="smoke", robot="arm2d", workers=1, progress=False)
    assert "its name" in _one_line_error(e)
    assert _snapshot(path) == before
    store = generate("motion", str(path), profile="smoke", robot=STARFISH, workers=1)
    assert store.done_mask().all()
    assert _snapshot(path) == before


def test_two_workers_give_the_same_store(starfish_store, tmp_path):
    path = tmp_path / "two"
    generate("motion", str(path), profile="smoke", robot=STARFISH, workers=2, progress=False)
    assert_stores_identical(starfish_store, path)


def test_robot_without_actuator_groups_is_refused(tmp_path):
    mesh = _box(tmp_path / "brick.stl", (0.1, 0.04, 0.05))
    out = tmp_path / "passive"
    with pytest.raises(ValueError) as e:
        generate("motion", str(out), profile="smoke", robot=resolve_robot(mesh, spacing=0.01))
    message = _one_line_error(e)
    assert "'brick' has no actuator groups" in message and "--groups" in message
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# The experiment grid on a user robot's store
# ---------------------------------------------------------------------------------------------


def _grid(tmp_path: Path, data_dir: Path | None, **kw) -> GridConfig:
    settings = dict(
        robots=["starfish"], methods=["random"], budgets=[2], seeds=1, profile="smoke",
        out=str(tmp_path / "exp"), data_dir=None if data_dir is None else str(data_dir),
    )  # fmt: skip
    return GridConfig(**{**settings, **kw})


def test_validate_grid_reads_a_user_robot_store(starfish_store, tmp_path):
    validate_grid(_grid(tmp_path, starfish_store.parent))
    validate_grid(_grid(tmp_path, starfish_store.parent, robots=["starfish", "arm2d"]))
    assert not (tmp_path / "exp").exists()  # checked, nothing written

    def refused(grid: GridConfig) -> str:
        with pytest.raises(ValueError) as e:
            validate_grid(grid)
        return _one_line_error(e)

    fix = "softsense data generate motion --robot SPEC_OR_MESH --profile"
    empty = tmp_path / "empty"
    empty.mkdir()
    message = refused(_grid(tmp_path, empty))
    assert "unknown robot 'starfish'" in message and fix in message and "--data-dir" in message
    message = refused(_grid(tmp_path, None))  # default data_dir: OUT/data
    assert str(tmp_path / "exp" / "data" / "starfish-motion-smoke.zarr") in message

    unfinished = tmp_path / "unfinished"
    shutil.copytree(starfish_store, unfinished / "starfish-motion-smoke.zarr")
    zarr.open_group(str(unfinished / "starfish-motion-smoke.zarr"), mode="r+")["done"][1] = 0
    message = refused(_grid(tmp_path, unfinished))
    assert "unfinished (3 of 4 items)" in message and fix in message

    renamed = tmp_path / "renamed"
    shutil.copytree(starfish_store, renamed / "seastar-motion-smoke.zarr")
    message = refused(_grid(tmp_path, renamed, robots=["seastar"]))
    assert "it holds robot 'starfish', not 'seastar'" in message and fix in message

    other_profile = tmp_path / "other-profile"
    shutil.copytree(starfish_store, other_profile / "starfish-motion-quick.zarr")
    message = refused(_grid(tmp_path, other_profile, profile="quick"))
    assert "its profile is 'smoke', not 'quick'" in message and fix + " quick" in message


def test_experiment_on_a_user_robot_draws_its_body(starfish_store, tmp_path, monkeypatch, capsys):
    drawn = []
    draw = plots._draw_body

    def spy(ax, x, *args, **kwargs):
        drawn.append(x)
        return draw(ax, x, *args, **kwargs)

    monkeypatch.setattr(plots, "_draw_body", spy)
    out = tmp_path / "exp"
    args = [
        "experiment", "--robots", "starfish", "--methods", "random", "--budgets", "2",
        "--seeds", "1", "--profile", "smoke", "--data-dir", str(starfish_store.parent),
        "--out", str(out), "--epochs", "1", "--max-sparsify-epochs", "1",
        "--warmup-epochs", "0", "--workers", "1",
    ]  # fmt: skip
    before = _snapshot(starfish_store)
    assert main(args) == 0
    assert "| starfish | 2 |" in capsys.readouterr().out
    assert _snapshot(starfish_store) == before  # read, never regenerated
    picture = out / "report_files" / "starfish_random_tau2_seed0_placement.png"
    assert picture.name in (out / "report.md").read_text()
    assert iio.imread(picture).std() > 1.0
    body = np.asarray(open_dataset(starfish_store).meta["body_rest_positions"])
    assert len(drawn) == 1
    np.testing.assert_array_equal(drawn[0], body)


# ---------------------------------------------------------------------------------------------
# The command line
# ---------------------------------------------------------------------------------------------


def test_show_a_mesh(tmp_path, capsys):
    mesh = _box(tmp_path / "brick.obj", (0.1, 0.04, 0.05))
    out = tmp_path / "brick.png"
    # 20 x 8 x 10 particles: more than the 400 candidates show marks by default.
    args = ["show", str(mesh), "--spacing", "0.005", "--groups", "2", "--size", "128"]
    assert main([*args, "--out", str(out)]) == 0
    image = iio.imread(out)
    assert image.shape[:2] == (128, 128) and image.std() > 1.0
    capsys.readouterr()
    assert main(["show", str(mesh), "--out", str(tmp_path / "no.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softsense: error:") and "spacing" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "no.png").exists()


def test_show_a_small_mesh_marks_every_free_particle(tmp_path, capsys):
    """Fewer free particles than the default 400 candidates: all of them are marked (the
    default is capped), where a fixed 400 refused the robot."""
    mesh = _box(tmp_path / "cube.obj", (0.04, 0.04, 0.04))  # 4 x 4 x 4 = 64 particles
    out = tmp_path / "cube.png"
    args = ["show", str(mesh), "--spacing", "0.01", "--clamp", "bottom", "--size", "64"]
    assert main([*args, "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "64 particles" in said and "32 candidate" in said  # the 2 lowest layers clamped
    assert main([*args, "--out", str(out), "--candidates", "400"]) == 2  # asked: refused
    assert capsys.readouterr().err.startswith("softsense: error:")


def test_data_generate_a_spec_robot_and_mesh_flags(starfish_store, tmp_path, capsys):
    out = tmp_path / "cli.zarr"
    args = ["data", "generate", "motion", "--robot", str(STARFISH), "--profile", "smoke"]
    assert main([*args, "--out", str(out), "--workers", "1"]) == 0
    assert open_dataset(out).settings == open_dataset(starfish_store).settings
    assert_stores_identical(starfish_store, out)
    capsys.readouterr()
    grasp = tmp_path / "grasp"
    assert main(["data", "generate", "grasp-shape", "--spacing", "0.01", "--out", str(grasp)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("softsense: error:")
    assert "--spacing fill a mesh --robot of a motion dataset" in err
    assert len(err.splitlines()) == 1 and not grasp.exists()


def test_a_robot_with_fewer_free_particles_than_candidates_gets_them_all(tmp_path):
    """A 2D block of 12 x 12 = 144 particles, its two lowest rows clamped, under a profile
    asking for 400 candidates: the store's candidates are the 120 unclamped particles (a
    fixed 400 refused the robot), readings (T, 120, 4)."""
    spec = tmp_path / "block.toml"
    spec.write_text(
        'name = "block"\ndim = 2\nspacing = 0.005\n\n'
        '[[regions]]\nshape = { type = "box", lo = [0.1, 0.0], hi = [0.16, 0.06] }\ngroup = 0\n'
        "fiber = [1, 0]\n\n"
        '[[regions]]\nshape = { type = "box", lo = [0.1, 0.0], hi = [0.16, 0.01] }\n'
        "clamped = true\n",
        encoding="utf-8",
    )
    robot = resolve_robot(spec)
    free = robot.num_particles - int(robot.clamped.sum())
    assert free < 400 < robot.num_particles + 400
    profile = replace(PROFILES["smoke"], candidates=400)
    store = generate("motion", str(tmp_path / "b.zarr"), profile=profile, robot=spec, workers=1)
    cand = np.asarray(store.meta["candidates"])
    assert len(cand) == free and not robot.clamped[cand].any()
    assert store.read_item(0)["readings"].shape == (profile.frames, free, 4)
    assert store.done_mask().all()
