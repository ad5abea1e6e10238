"""Provenance: which machine, which code and which cache folder a result comes from.

:func:`code_version` names a version of a code path by the SHA-256 of its code: the modules
named and every ``shbmm`` module they import, at any depth, found by reading the files (nothing is
imported), so a cache key that includes it changes whenever any of that code does, and not when
only its comments, docstrings or layout do.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import platform
import subprocess
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = [
    "cache_root",
    "code_version",
    "git_revision",
    "json_sha256",
    "machine",
    "package_version",
    "source_files",
]

#: The folder of the ``shbmm`` package.
PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    """One line naming this machine: CPU, cores, Python, numpy and its BLAS."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        from threadpoolctl import threadpool_info

        blas = ",".join(sorted({f"{i['internal_api']} {i['version']}" for i in threadpool_info()}))
    except Exception:  # pragma: no cover - threadpoolctl comes with scikit-learn
        blas = "unknown BLAS"
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__} ({blas})"
    )


def git_revision() -> str:
    """Short commit hash of the checkout the package runs from, or ``"unknown"``."""
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cache_root(cache: str | os.PathLike | None = None) -> Path:
    """The cache folder of models and fits: ``cache``, else ``$SHBMM_CACHE``, else
    ``$XDG_CACHE_HOME/shbmm``, else ``~/.cache/shbmm``.

    The XDG base-directory rule, so a user (or a cluster) that moves every cache moves ours
    too; an empty or relative ``$XDG_CACHE_HOME`` is ignored, as the specification says. No
    platformdirs: on Linux this is all it would do.
    """
    if cache:
        return Path(cache)
    if env := os.environ.get("SHBMM_CACHE"):
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "shbmm"


def _module_file(name: str, root: Path) -> Path | None:
    """File of the dotted ``shbmm`` module ``name`` (a package's ``__init__.py``), or None."""
    p = root.joinpath(*name.split(".")[1:])
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    return p / "__init__.py" if (p / "__init__.py").is_file() else None


@lru_cache(maxsize=512)
def _parsed(path: Path, stamp: tuple[int, int]) -> ast.Module:
    """The syntax tree of a file, once per process and ``stamp`` (its mtime and size)."""
    return ast.parse(path.read_text(encoding="utf-8"))


def _tree(path: Path) -> ast.Module:
    st = path.stat()
    return _parsed(path, (st.st_mtime_ns, st.st_size))


def _statements(tree: ast.Module):
    """Every statement of a tree at any depth (imports are statements: no expression is
    visited, which is most of a tree's nodes)."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        yield node
        for name in ("body", "orelse", "finalbody", "handlers", "cases"):
            todo.extend(getattr(node, name, None) or ())


def _imports(path: Path, root: Path) -> set[Path]:
    """Files of the ``shbmm`` modules ``path`` imports anywhere (lazy imports too). A name taken
    from a package that is not one of its modules (a re-export) stands for the whole package."""
    out: set[Path] = set()
    for node in _statements(_tree(path)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.split(".")[0] == "shbmm"]
        elif (
            isinstance(node, ast.ImportFrom)
            and node.level == 0
            and node.module
            and (node.module.split(".")[0] == "shbmm")
        ):
            names = [node.module]
            base = _module_file(node.module, root)
            for a in node.names:
                if _module_file(f"{node.module}.{a.name}", root) is not None:
                    names.append(f"{node.module}.{a.name}")
                elif base is not None and base.name == "__init__.py" and node.module != "shbmm":
                    out.update(base.parent.glob("*.py"))  # a re-exported name: all of it
        else:
            continue
        out.update(f for f in (_module_file(n, root) for n in names) if f is not None)
    return out


def source_files(*modules: str, root: str | os.PathLike | None = None) -> list[Path]:
    """The source files of ``modules`` and of every ``shbmm`` module they import, at any depth.

    Parameters
    ----------
    *modules : str
        Dotted names (``"shbmm.fitting.fit"``); ``"module:function"`` names one top-level
        function of a module, whose file is listed but whose imports are not followed (the
        function's own version is its source text, :func:`code_version`).
    root : path-like, optional
        Folder of the ``shbmm`` package to read (default: this one).

    Returns
    -------
    list of Path
        Sorted.
    """
    root = Path(root) if root is not None else PACKAGE_ROOT
    todo, seen = [], set()
    for spec in modules:
        name, _, func = spec.partition(":")
        path = _module_file(name, root)
        if path is None:
            raise ValueError(f"modules: no module {name!r} under {root}")
        if func:
            seen.add(path)
        else:
            todo.append(path)
    while todo:
        path = todo.pop()
        if path not in seen:
            seen.add(path)
            todo.extend(_imports(path, root) - seen)
    return sorted(seen)


def _code_text(source: str) -> str:
    """What source code does, as text: the dump of its syntax tree without docstrings, so that
    comments, docstrings and layout do not count (a new Python version may dump it anew)."""
    tree = ast.parse(source)
    for node in (tree, *_statements(tree)):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and (
            body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


@lru_cache(maxsize=256)
def _file_code(path: Path, stamp: tuple) -> str:
    """:func:`_code_text` of a file (``stamp``: its mtime and size, so an edit is read anew)."""
    return _code_text(path.read_text(encoding="utf-8"))


def _function_source(path: Path, func: str) -> str:
    """Source text of the top-level function ``func`` of the file ``path``."""
    text = path.read_text(encoding="utf-8")
    for node in _tree(path).body:
        if isinstance(node, ast.FunctionDef) and node.name == func:
            return ast.get_source_segment(text, node) or ""
    raise ValueError(f"modules: no function {func!r} in {path}")


@lru_cache(maxsize=64)
def code_version(*modules: str, root: str | os.PathLike | None = None, imports: bool = True) -> str:
    """SHA-256 of the source of a code path (computed once per process and arguments).

    Parameters
    ----------
    *modules, root
        As :func:`source_files`: whole modules with every ``shbmm`` module they import, and
        ``"module:function"`` for one function's source text alone.
    imports : bool
        False: the named modules alone, not what they import (an identity that must not change
        with helper code it does not depend on for its result).

    Returns
    -------
    str
        64 hex digits over each file's path relative to ``root`` and its code (and each named
        function's), as :func:`_code_text` gives it: editing a comment, a docstring or the
        layout leaves the version, and so the fit cache's keys, as they were.
    """
    base = Path(root) if root is not None else PACKAGE_ROOT
    h = hashlib.sha256()
    whole = [m for m in modules if ":" not in m]
    files = source_files(*whole, root=base) if imports else [_module_file(m, base) for m in whole]
    for path in files if whole else []:
        h.update(f"{path.relative_to(base).as_posix()}\0".encode())
        st = path.stat()
        h.update(_file_code(path, (st.st_mtime_ns, st.st_size)).encode())
    for spec in sorted(m for m in modules if ":" in m):
        name, _, func = spec.partition(":")
        code = _code_text(_function_source(_module_file(name, base), func))
        h.update(f"{spec}\0{code}\0".encode())
    return h.hexdigest()


def package_version(root: str | os.PathLike | None = None) -> str:
    """SHA-256 of the code of every module of the package (as :func:`code_version` reads each:
    comments, docstrings and layout left out): what a committed report was made with."""
    base = Path(root) if root is not None else PACKAGE_ROOT
    h = hashlib.sha256()
    for path in sorted(base.rglob("*.py")):
        st = path.stat()
        h.update(f"{path.relative_to(base).as_posix()}\0".encode())
        h.update(_file_code(path, (st.st_mtime_ns, st.st_size)).encode())
    return h.hexdigest()


def json_sha256(doc, *blobs: bytes) -> str:
    """SHA-256 of a JSON-able document (keys sorted) followed by ``blobs``; 64 hex digits."""
    h = hashlib.sha256(json.dumps(doc, sort_keys=True).encode())
    for b in blobs:
        h.update(b)
    return h.hexdigest()
