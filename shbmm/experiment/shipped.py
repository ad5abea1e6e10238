"""The experiments and protocols that ship with shbmm, runnable by name: ``shbmm run quick``.

The repository's ``eval/`` and ``protocols/`` folders are their source. A wheel carries a copy
of both under ``shbmm/shipped/`` (``setup.py`` copies them at build time); a checkout or an
editable install reads the repository's own folders. Experiment files name their protocol
relative to themselves (``../protocols/quick.toml``), so both layouts resolve the same way.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from shbmm._util.validation import fail

__all__ = ["Shipped", "resolve_experiment", "shipped_experiments", "shipped_root"]


def shipped_root() -> Path | None:
    """The folder that holds ``eval/`` and ``protocols/``: the wheel's copy, else the checkout's
    (None when neither is there)."""
    package = Path(__file__).resolve().parents[1]
    for root in (package / "shipped", package.parent):
        if (root / "eval").is_dir() and (root / "protocols").is_dir():
            return root
    return None


@dataclass(frozen=True)
class Shipped:
    """One shipped file: ``name`` (its path in ``eval/`` without ``.toml``: what ``shbmm run
    NAME`` takes), ``kind`` (``experiment``, or ``sweep`` for a file with a ``[sweep]`` table),
    its ``description`` and ``path``."""

    name: str
    kind: str
    description: str
    path: Path


def shipped_experiments() -> list[Shipped]:
    """Every experiment file of the shipped ``eval/`` folder (sweep files of its sub-folders
    are named ``folder/name``), sorted by name."""
    root = shipped_root()
    if root is None:
        return []
    out = []
    for path in sorted((root / "eval").rglob("*.toml")):
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue  # not ours to judge here: running it says what is wrong
        name = path.relative_to(root / "eval").with_suffix("").as_posix()
        kind = "sweep" if "sweep" in doc else "experiment"
        out.append(Shipped(name, kind, str(doc.get("description", "")), path))
    return out


def resolve_experiment(value: str | os.PathLike) -> Path:
    """The experiment file ``value`` names: a path that exists, else a shipped experiment's
    name (a bare name such as ``table1``, without ``.toml``).

    Raises
    ------
    ValueError
        ``<value>: no such file, and no shipped experiment of that name; shipped: ...`` for a
        bare name that is neither (a path is left for the reader to report).
    """
    path, text = Path(value), os.fspath(value)
    if path.exists():
        return path
    found = {s.name: s.path for s in shipped_experiments()}
    if text in found:
        return found[text]
    if text.endswith(".toml") or "/" in text or os.sep in text:
        return path  # a path: its reader says it is missing
    fail(text, "experiment", "no such file, and no shipped experiment of that name", sorted(found))
