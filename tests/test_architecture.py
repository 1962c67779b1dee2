"""The import rule of docs/architecture.md: a package imports only packages below it.

Every module under ``src/softsense`` is parsed with `ast` (nothing is imported), and every
import statement in it -- at module level, inside functions, under ``TYPE_CHECKING``, relative
or absolute -- that names a softsense module is checked against `LAYERS`.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "src" / "softsense"

#: Layer of every top-level package (or module) of softsense; higher imports lower. Packages
#: on the same layer do not import each other. docs/architecture.md draws the same picture.
LAYERS = {
    "cli": 10,
    "experiments": 9,  # the applications: grids, reports, closed-loop runs, export
    "bench": 9,
    "envs": 8,  # Gymnasium environments: below the applications, which may run them
    "viz": 7,
    "data": 6,
    "control": 5,
    "placement": 5,  # above models: the learned strategy builds a ProprioceptionVAE
    "models": 4,
    "sensing": 3,
    "robots": 2,
    "sim": 1,
}
#: Importable from any layer: the process-pool, lazy-export and one-line-message helpers (modules
#: importing nothing of softsense).
UTILITIES = {"parallel", "lazy", "text"}
#: The package root: ``softsense`` itself and ``from .. import __version__``.
ROOT_NAMES = {"", "__version__"}


def _module_name(path: Path) -> tuple[str, bool]:
    """(dotted module name, whether it is a package's ``__init__``)."""
    parts = ("softsense", *path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        return ".".join(parts[:-1]), True
    return ".".join(parts), False


def imported_modules(path: Path) -> set[str]:
    """Dotted softsense modules (or names in them) that ``path`` imports, anywhere in it."""
    module, is_package = _module_name(path)
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "softsense")
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: level 1 is the module's own package
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "softsense":
                continue
            if node.module is None:  # from . import a, b: a and b may be modules
                found.update(f"{target}.{a.name}" for a in node.names)
            else:
                found.add(target)
    return found


def _top(dotted: str) -> str:
    """The top-level package of a dotted softsense name ("" for the root itself)."""
    parts = dotted.split(".")
    return parts[1] if len(parts) > 1 else ""


def _modules() -> list[Path]:
    return sorted(ROOT.rglob("*.py"))


def violations() -> set[tuple[str, str]]:
    """(module, imported top-level package) pairs that break the rule."""
    bad = set()
    for path in _modules():
        module, _ = _module_name(path)
        mine = _top(module)
        for target in imported_modules(path):
            theirs = _top(target)
            if theirs == mine or theirs in ROOT_NAMES | UTILITIES:
                continue
            if mine in ROOT_NAMES | UTILITIES or LAYERS.get(theirs, 99) >= LAYERS[mine]:
                bad.add((module, theirs))
    return bad


def test_every_module_lies_in_a_known_layer():
    tops = {_top(_module_name(p)[0]) for p in _modules()}
    assert tops - set(LAYERS) - UTILITIES - ROOT_NAMES == set()


def test_the_parser_sees_relative_absolute_and_function_level_imports():
    plots = imported_modules(ROOT / "viz" / "plots.py")
    assert "softsense.viz.frames" in plots  # from .frames import project
    assert "softsense.robots" in plots  # absolute, inside a function
    assert "softsense.placement.methods" in plots  # absolute, inside a function
    assert "softsense.data.grasp" in plots  # nested in an if inside a function
    generate = imported_modules(ROOT / "data" / "generate.py")
    assert {"softsense.__version__", "softsense.data.grasp", "softsense.parallel"} <= generate


def test_a_package_imports_only_packages_below_it():
    assert violations() == set(), "imports that run up the layers (docs/architecture.md)"


def test_viz_and_control_import_nothing_above_them():
    """The two imports issue 16 found running back up: viz -> experiments (plots) and
    control -> data (the open-loop controller) / experiments (softsense control's run)."""
    for path in _modules():
        module, _ = _module_name(path)
        ups = {_top(t) for t in imported_modules(path)}
        if _top(module) == "viz":
            assert "experiments" not in ups and "cli" not in ups, module
        if _top(module) == "control":
            assert not ups & {"data", "viz", "experiments", "bench", "cli"}, module
        if _top(module) == "envs":  # the latent observer runs the ONNX file, not experiments
            assert not ups & {"experiments", "bench", "cli"}, module


def test_one_registry_of_method_names():
    from softsense.experiments import stats
    from softsense.experiments.config import METHODS as CONFIG_METHODS
    from softsense.placement.baselines import STRATEGIES
    from softsense.placement.methods import (
        ABLATIONS,
        FULL,
        LEARNED,
        METHODS,
        make_method,
        method_sort_key,
    )

    assert CONFIG_METHODS is METHODS
    assert set(METHODS) == {LEARNED, *ABLATIONS, *STRATEGIES} and len(set(METHODS)) == len(METHODS)
    assert stats.FULL is FULL and stats.method_sort_key is method_sort_key
    for name in METHODS:
        method = make_method(name, manual="mine.json")
        assert method.name == name
        assert method.budget(3, 10) == (10 if name == FULL else 3)
    with pytest.raises(ValueError, match="unknown method 'qr2'"):
        make_method("qr2")


@pytest.mark.parametrize(
    "module", ["softsense.data.motion", "softsense.experiments.config", "softsense.placement"]
)
def test_data_generation_and_the_method_registry_need_no_torch(module):
    """The lazy package namespaces of control/ and placement/ keep torch out of data
    generation workers and of the CLI's settings."""
    code = f"import sys, {module}; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


#: The most lines a module under src/softsense may have (issue 16: small modules, one job each).
MAX_MODULE_LINES = 500


def test_no_module_is_over_500_lines():
    """A module that grows past `MAX_MODULE_LINES` is split by job (docs/architecture.md)."""
    long = {
        path.relative_to(ROOT).as_posix(): n
        for path in _modules()
        if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    assert long == {}, f"modules over {MAX_MODULE_LINES} lines (split them by job): {long}"
