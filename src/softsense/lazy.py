"""Packages whose public names are imported on first use (PEP 562).

Why: ``softsense.placement`` and ``softsense.control`` gather names from submodules of which
some need torch; importing the package for a torch-free name (the method registry, the open-
loop controller of the motion datasets) must not import torch. Like `softsense.parallel`, this
module imports nothing of softsense, so any layer may use it.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping


def lazy_exports(
    package: str, exports: Mapping[str, str]
) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` whose public names live in its submodules.

    Args:
        package: the package's ``__name__``.
        exports: public name -> the submodule (relative to ``package``) that defines it.

    Use: ``__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)`` at the end of the
    package's ``__init__``. A name is imported when first asked for and then cached in the
    package, so later lookups are plain attribute reads.
    """

    def __getattr__(name: str) -> object:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{exports[name]}", package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
