"""constraints.txt: the exact versions `make` installs and the suite is tested with.

Checks the file's form (``name==version`` lines, sorted, no duplicates), that it pins every
dependency pyproject.toml names for the test environment (``dependencies`` and the ``test``
extra, where their markers apply), that the Makefile installs with it, and that the running
environment holds exactly the pinned versions -- so a suite run on other versions fails and
names each package that differs.
"""

from __future__ import annotations

import importlib.metadata
import re
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
CONSTRAINTS = ROOT / "constraints.txt"
PIN = re.compile(r"^(?P<name>[A-Za-z0-9](?:[A-Za-z0-9._-]*[A-Za-z0-9])?)==(?P<version>\S+)$")


def normalise(name: str) -> str:
    """A distribution name in PEP 503 form (``Foo_bar.baz`` -> ``foo-bar-baz``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_pins(text: str) -> dict[str, str]:
    """The pins of a constraints file's text: normalised name -> exact version string.

    Blank lines and ``#`` comments are skipped; any other line must be ``name==version``.
    Raises ValueError naming the first bad or repeated line.
    """
    pins: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        match = PIN.match(line)
        if match is None:
            raise ValueError(f"constraints.txt line {number} is not name==version: {raw!r}")
        Version(match["version"])  # raises InvalidVersion on a malformed version
        name = normalise(match["name"])
        if name in pins:
            raise ValueError(f"constraints.txt line {number} pins {name} a second time")
        pins[name] = match["version"]
    return pins


def version_matches(installed: str, pinned: str) -> bool:
    """Whether an installed version is the pinned one, as pip's ``==`` reads it.

    A pin without a local label accepts the same release with one (``2.13.0`` accepts
    ``2.13.0+cpu``, the CPU build of PyTorch); otherwise the versions must be equal.
    """
    have, want = Version(installed), Version(pinned)
    if want.local is None:
        return have.public == want.public
    return have == want


def mismatches(pins: dict[str, str]) -> list[str]:
    """One line per pinned package whose installed version differs or that is not installed."""
    problems = []
    for name, pinned in sorted(pins.items()):
        try:
            installed = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            problems.append(f"{name}: pinned {pinned}, not installed")
            continue
        if not version_matches(installed, pinned):
            problems.append(f"{name}: pinned {pinned}, installed {installed}")
    return problems


def test_helpers_detect_a_changed_or_missing_pin() -> None:
    # The helpers the checks below rely on: they must see a changed or missing pin.
    pytest_version = importlib.metadata.version("pytest")
    assert mismatches({"pytest": pytest_version}) == []
    assert mismatches({"pytest": "0.0.1"}) == [f"pytest: pinned 0.0.1, installed {pytest_version}"]
    missing = "softsense-no-such-package"
    assert mismatches({missing: "1.0"}) == [f"{missing}: pinned 1.0, not installed"]
    assert version_matches("2.13.0+cpu", "2.13.0")
    assert not version_matches("2.13.0", "2.13.0+cpu")
    assert not version_matches("2.13.1+cpu", "2.13.0")
    with pytest.raises(ValueError, match="line 2 is not name==version"):
        read_pins("a==1\nb>=2\n")
    with pytest.raises(ValueError, match="pins foo-bar a second time"):
        read_pins("foo_bar==1\nFoo-Bar==2\n")


def test_every_line_is_an_exact_sorted_pin() -> None:
    text = CONSTRAINTS.read_text(encoding="utf-8")
    pins = read_pins(text)  # every non-comment line is name==version, no name twice
    assert len(pins) > 10
    names = [PIN.match(line.strip())["name"] for line in text.splitlines() if PIN.match(line)]
    assert names == sorted(names, key=str.lower), "constraints.txt is not sorted by name"
    assert "softsense" not in pins, "the package itself must not be pinned"


def test_every_test_dependency_of_pyproject_is_pinned() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    pins = read_pins(CONSTRAINTS.read_text(encoding="utf-8"))
    declared = [*project["dependencies"], *project["optional-dependencies"]["test"]]
    unpinned, outside = [], []
    for spec in declared:
        requirement = Requirement(spec)
        if requirement.marker is not None and not requirement.marker.evaluate({"extra": "test"}):
            continue  # not for this Python (e.g. tomli below 3.11)
        pinned = pins.get(normalise(requirement.name))
        if pinned is None:
            unpinned.append(requirement.name)
        elif not requirement.specifier.contains(pinned, prereleases=True):
            outside.append(f"{requirement.name}=={pinned} (pyproject: {requirement.specifier})")
    assert unpinned == [], f"not pinned in constraints.txt: {', '.join(unpinned)}"
    assert outside == [], f"pins outside pyproject.toml's ranges: {'; '.join(outside)}"


def test_makefile_installs_with_the_constraints() -> None:
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    for target in ("$(VENV)/.installed:", "$(VENV)/.installed-test:"):
        rule = makefile.split(target, 1)[1].split("\n\n", 1)[0]
        prerequisites, recipe = rule.split("\n", 1)
        assert "$(CONSTRAINTS)" in prerequisites.split(), f"{target} does not depend on it"
        assert "-c $(CONSTRAINTS)" in recipe, f"{target} installs without the constraints"
    assert re.search(r"^CONSTRAINTS := constraints\.txt$", makefile, re.MULTILINE)


def test_running_environment_is_the_pinned_one() -> None:
    pins = read_pins(CONSTRAINTS.read_text(encoding="utf-8"))
    problems = mismatches(pins)
    assert problems == [], (
        "this environment is not the pinned one (reinstall with `make`, or `make lock` to move "
        "the pins):\n" + "\n".join(problems)
    )
