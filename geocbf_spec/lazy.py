"""Public names of a package that load on first use (PEP 562), written once for the packages
that do it (``geocbf_spec``, ``geocbf_spec.verify``, ``geocbf_spec.testing``): importing one
must not pay for numba, scipy or cvxpy until a name that needs them is read."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, exports: Mapping[str, str], renamed: Mapping[str, str] | None = None
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for the package named ``package``.

    ``exports`` maps a public name to the submodule (relative to the package) that defines it;
    ``renamed`` maps a public name to its name in that submodule where they differ. A name is
    imported once, then kept in the package's namespace.
    """
    module = sys.modules[package]
    aliases = dict(renamed or {})

    def __getattr__(name: str) -> Any:
        mod = exports.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{mod}", package), aliases.get(name, name))
        setattr(module, name, value)
        return value

    def __dir__() -> list[str]:
        return sorted([*vars(module), *exports])

    return __getattr__, __dir__
