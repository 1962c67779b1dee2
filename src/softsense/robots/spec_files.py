"""Reading robot spec files: TOML or YAML text into a plain dict, with limits on size,
encoding, nesting and number of values, checked before anything is built.

`read_robot_spec` parses without validating; `softsense.robots.spec` validates and builds.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .errors import RobotSpecError

__all__ = ["MAX_SPEC_BYTES", "MAX_SPEC_DEPTH", "MAX_SPEC_VALUES", "read_robot_spec"]

#: Largest spec file read (bytes). A hand-written spec is a few kB, and a polygon of 10^4
#: vertices about 300 kB; the cap keeps a stray multi-megabyte file from tying up the parser
#: (PyYAML needs minutes for 50 MB). Meshes live in their own files and do not count.
MAX_SPEC_BYTES = 1 << 20
#: Largest number of values (numbers, strings, lists, tables) a parsed spec may hold, counting
#: each use of a YAML alias again: the robot is built by walking them, so a few lines of
#: nested aliases (a "billion laughs") must not expand to 10^9.
MAX_SPEC_VALUES = 1_000_000
#: Deepest nesting of lists and tables a spec may have (a polygon vertex sits at depth 6):
#: deeper structures would break `repr` and `json` on `Robot.meta` long after loading.
MAX_SPEC_DEPTH = 32

# PyYAML follows YAML 1.1, where `5e4` and `1e-3` are strings; accept them as floats as YAML 1.2
# (and TOML) do.
_YAML_FLOAT = re.compile(
    r"""^(?:[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
        |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
    re.VERBOSE,
)


def _yaml_loader():
    try:
        import yaml
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("YAML robot specs need the 'pyyaml' package: pip install pyyaml") from e

    class SpecLoader(yaml.SafeLoader):
        pass

    float_tag = "tag:yaml.org,2002:float"
    SpecLoader.yaml_implicit_resolvers = {
        ch: [r for r in rs if r[0] != float_tag]
        for ch, rs in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }
    SpecLoader.add_implicit_resolver(float_tag, _YAML_FLOAT, list("-+0123456789."))
    return yaml, SpecLoader


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _read_text(path: Path) -> str:
    """The file's text: at most `MAX_SPEC_BYTES`, UTF-8 (a leading BOM is dropped)."""
    size = path.stat().st_size
    if size > MAX_SPEC_BYTES:
        raise RobotSpecError(
            "",
            f"{path}: the spec file is {size:,} bytes, above the {MAX_SPEC_BYTES:,}-byte "
            "(1 MiB) limit for spec files: is it the right file? (put meshes in their own "
            "files)",
        )
    with open(path, "rb") as fh:
        raw = fh.read(MAX_SPEC_BYTES + 1)
    if len(raw) > MAX_SPEC_BYTES:  # grew since stat
        raise RobotSpecError("", f"{path}: the spec file is above the 1 MiB limit")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise RobotSpecError(
            "",
            f"{path}: not UTF-8 text: byte 0x{raw[e.start]:02x} at byte offset {e.start} "
            f"(line {line}) cannot be decoded ({e.reason}); save the spec as UTF-8",
        ) from None


def _count_values(data: Any, path: Path) -> None:
    """Refuse a parsed spec with more than `MAX_SPEC_VALUES` values (aliases counted per
    use) or nested deeper than `MAX_SPEC_DEPTH`, walking it without recursion."""
    todo, seen = [(data, 0)], 0
    while todo:
        v, depth = todo.pop()
        seen += 1
        if seen > MAX_SPEC_VALUES:
            raise RobotSpecError(
                "",
                f"{path}: the spec holds more than {MAX_SPEC_VALUES:,} values (counting each "
                "use of a YAML alias): refusing to expand it",
            )
        if isinstance(v, (Mapping, list)):
            if depth >= MAX_SPEC_DEPTH:
                raise RobotSpecError(
                    "", f"{path}: lists and tables are nested deeper than {MAX_SPEC_DEPTH} levels"
                )
            items = v.values() if isinstance(v, Mapping) else v
            todo.extend((x, depth + 1) for x in items)


def read_robot_spec(path: str | Path) -> dict:
    """Parse a spec file into a dict (by extension: ``.toml``, ``.yaml`` or ``.yml``), without
    validating it.

    Raises:
        RobotSpecError: an unknown extension, a file above `MAX_SPEC_BYTES`, text that is not
            UTF-8 (the message gives the byte offset), a syntax error, nesting deeper than
            `MAX_SPEC_DEPTH`, more than `MAX_SPEC_VALUES` values, or a top level that is not
            a table.
        FileNotFoundError: the file does not exist.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".toml", ".yaml", ".yml"):
        raise RobotSpecError(
            "", f"{path}: unknown spec file type {ext!r} (expected .toml, .yaml or .yml)"
        )
    text = _read_text(path)
    try:
        if ext == ".toml":
            if sys.version_info >= (3, 11):
                import tomllib
            else:  # pragma: no cover - Python 3.10
                import tomli as tomllib
            try:
                data = tomllib.loads(text)
            except tomllib.TOMLDecodeError as e:
                raise RobotSpecError("", f"{path}: invalid TOML: {_one_line(e)}") from e
        else:
            yaml, loader = _yaml_loader()
            try:
                data = yaml.load(text, Loader=loader)  # noqa: S506 - a SafeLoader subclass
            except yaml.YAMLError as e:
                raise RobotSpecError("", f"{path}: invalid YAML: {_one_line(e)}") from e
    except RecursionError:
        raise RobotSpecError(
            "", f"{path}: the spec is nested too deeply for the {ext[1:].upper()} parser"
        ) from None
    if not isinstance(data, Mapping):
        raise RobotSpecError(
            "", f"{path}: the top level must be a table/mapping, got {type(data).__name__}"
        )
    _count_values(data, path)
    return dict(data)
