"""Lazy re-exports for subpackage ``__init__`` files (PEP 562), as scikit-image does.

A subpackage names its modules; their public API is each module's own ``__all__``, read from the
source (no module is imported until one of its names is used), so ``import shbmm.geometry``
stays cheap, the layers never import each other in a cycle, and no list of names is written
twice. A name equal to a submodule's is not re-exported: importing the submodule binds that name
on the package, so ``shbmm.scene.render`` is the module and the function is
``shbmm.scene.render.render``.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
from pathlib import Path

__all__ = ["lazy_exports", "module_all"]


def module_all(path: str | Path) -> list[str]:
    """The names in the ``__all__ = [...]`` of a module's source file (no import).

    Raises
    ------
    ValueError
        When the module has no literal ``__all__`` list of strings.
    """
    tree = ast.parse(Path(path).read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            try:
                names = ast.literal_eval(node.value)
            except ValueError:  # not a literal
                break
            if isinstance(names, list | tuple) and all(isinstance(n, str) for n in names):
                return list(names)
    raise ValueError(f"{path}: __all__: expected a literal list of names")


def lazy_exports(package: str, modules: list[str]):
    """``(__getattr__, __dir__, __all__)`` for a package re-exporting its modules' ``__all__``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    modules : list of str
        Its submodules (relative names, e.g. ``"fit"``) whose public names it re-exports.
    """
    folder = Path(importlib.util.find_spec(package).submodule_search_locations[0])
    where: dict[str, str] = {}
    for mod in modules:
        for name in module_all(folder / f"{mod}.py"):
            if name in where:
                raise ValueError(f"{package}: {name!r} is exported by {where[name]} and {mod}")
            if name not in modules:  # a submodule's own name would hide it (module docstring)
                where[name] = mod
    public = sorted(where)

    def __getattr__(name: str):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        importlib.import_module(package).__dict__[name] = value  # later look-ups skip this
        return value

    def __dir__():
        return public

    return __getattr__, __dir__, public
