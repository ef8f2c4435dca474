"""Names of a package loaded on first use (PEP 562): a command that needs one name does
not import every module of the package (`zendyn router` starts without numba)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["first_use"]


def first_use(package: str, where: Mapping[str, Sequence[str]]) -> Callable[[str], Any]:
    """`package`'s module `__getattr__`: the submodule of `where` (relative name -> the
    names it defines) that defines a name is imported the first time the name is asked
    for, and the value kept in the package."""
    module_of = {name: module for module, names in where.items() for name in names}

    def attribute(name: str) -> Any:
        module = module_of.get(name)
        if module is None:
            msg = f"module {package!r} has no attribute {name!r}"
            raise AttributeError(msg)
        value = getattr(importlib.import_module(f".{module}", package), name)
        setattr(sys.modules[package], name, value)
        return value

    return attribute
