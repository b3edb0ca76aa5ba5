"""Package names that load on first use (PEP 562), so importing a package pulls in no heavy dependency."""

from __future__ import annotations

import importlib


def lazy_getattr(package: str, table: dict[str, str]):
    """A module ``__getattr__`` that imports ``table[name]`` (a module path) when ``name`` is first asked for.

    Examples:
        >>> __getattr__ = lazy_getattr(__name__, {"RunBuffer": "fabrivla_rl.data.run_buffer"})
    """

    def __getattr__(name: str):
        if name in table:
            return getattr(importlib.import_module(table[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
