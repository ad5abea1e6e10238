"""Lazy re-exports for subpackage ``__init__`` files (PEP 562), as scikit-image does.

A subpackage names its public API once; a name's module is imported on first use, so
``import shbmm.geometry`` stays cheap and the layers never import each other in a cycle.
"""

from __future__ import annotations

import importlib

__all__ = ["lazy_exports"]


def lazy_exports(package: str, modules: dict[str, list[str]]):
    """``(__getattr__, __dir__, __all__)`` for a package re-exporting names of its modules.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    modules : dict of str to list of str
        Submodule name (relative, e.g. ``"fit"``) -> the public names it defines.
    """
    where = {name: mod for mod, names in modules.items() for name in names}
    clash = sorted(set(where) & set(modules))
    if clash:  # importing the submodule binds its name on the package first, hiding the export
        raise ValueError(f"{package}: exported names equal to a submodule's name: {clash}")
    public = sorted(where)

    def __getattr__(name: str):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        globals_ = importlib.import_module(package).__dict__
        globals_[name] = value  # later look-ups skip __getattr__
        return value

    def __dir__():
        return public

    return __getattr__, __dir__, public
