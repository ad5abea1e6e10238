"""Validation of arguments, dataclass fields and configuration files: one error form.

Every check raises :class:`ConfigError`, a ``ValueError`` whose message is one line::

    <source>: <dotted.key>: <problem>; allowed: <values>

``<source>`` is the file a value was read from (a TOML file's path); a function argument or a
dataclass field has none, and the line is ``<name>: <problem>``, e.g.
``n_components: expected an integer from 1 to 99, got 0``. The ``; allowed: ...`` part is there
only where a set of allowed values or keys exists. :meth:`ConfigError.within` re-raises an
argument's error as the error of the file and table it came from (``<file>: fit.<field>: ...``).

Checks return the value normalised (``numpy`` integers to ``int``, integers to ``float`` where a
number is expected), so a frozen dataclass can store what its ``__post_init__`` checked
(:func:`check_fields`). Booleans are never numbers here: ``workers = true`` fails. No number is
unbounded, whatever bounds a check gives: integers are at most :data:`MAX_INT` and numbers
:data:`MAX_FLOAT` in magnitude, never infinite or NaN, so a value read from a file cannot
overflow later; a count that allocates memory has a tighter ``high`` of its own.
"""

from __future__ import annotations

import argparse
import math
import numbers
import re
import tomllib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

__all__ = [
    "MAX_FLOAT",
    "MAX_INT",
    "MAX_NAME",
    "ConfigError",
    "arg_type",
    "check_bool",
    "check_choice",
    "check_fields",
    "check_float",
    "check_int",
    "check_list",
    "check_name",
    "check_str",
    "check_table",
    "fail",
    "got",
    "load_toml",
]

#: Names that become file names: letters, digits, ``_``, ``-`` and ``.``.
NAME_PATTERN = r"[A-Za-z0-9_.-]+"


#: Largest magnitude of an integer checked without its own ``high`` (``low``): every value fits
#: a C ``int`` and int64 sums of them, so no count or seed overflows or allocates without end.
MAX_INT = 2**31 - 1

#: Largest magnitude of a number checked without its own ``high`` (``low``): squares and
#: products of a few of them stay far from float64's (and float32's) overflow.
MAX_FLOAT = 1e9


def _allowed_text(allowed) -> str | None:
    """``allowed`` as text: a string as it is, values joined (strings quoted)."""
    if allowed is None or isinstance(allowed, str):
        return allowed
    text = ", ".join(repr(v) if isinstance(v, str) else str(v) for v in allowed)
    return text or "(none)"


class ConfigError(ValueError):
    """A value that failed a check; ``str()`` is the one-line message (module docstring).

    Parameters
    ----------
    source : str or None
        File the value came from; None for a function argument or dataclass field.
    key : str
        Dotted key (``"gallery.illumination"``, ``"recognizers[1]"``) or argument name.
    problem : str
        What is wrong, e.g. ``"expected an integer >= 1, got 0"``.
    allowed : str or iterable, optional
        The allowed values or keys (iterables are joined, strings quoted).
    """

    def __init__(self, source: str | None, key: str, problem: str, allowed=None):
        self.source = None if source is None else str(source)
        self.key, self.problem, self.allowed = key, problem, _allowed_text(allowed)
        msg = f"{key}: {problem}" if self.source is None else f"{self.source}: {key}: {problem}"
        if self.allowed is not None:
            msg += f"; allowed: {self.allowed}"
        super().__init__(msg.replace("\n", " "))

    def __reduce__(self):  # picklable, so that an error in a joblib worker arrives as raised
        return type(self), (self.source, self.key, self.problem, self.allowed)

    def within(self, source: str | Path, table: str = "", *, rename=None) -> ConfigError:
        """The same error as found in file ``source`` under ``[table]``.

        Parameters
        ----------
        source : str or Path
        table : str
            Dotted prefix of the key (``"fit"`` gives ``fit.<key>``).
        rename : mapping, optional
            Argument name -> key in the file, where they differ.
        """
        key = (rename or {}).get(self.key, self.key)
        return ConfigError(
            str(source), f"{table}.{key}" if table else key, self.problem, self.allowed
        )


def fail(source: str | Path | None, key: str, problem: str, allowed=None) -> NoReturn:
    """Raise :class:`ConfigError` (parameters as there)."""
    raise ConfigError(None if source is None else str(source), key, problem, allowed)


def got(value) -> str:
    """``"got <repr> (<type>)"``, for a value of the wrong type."""
    return f"got {value!r} ({type(value).__name__})"


def _is_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _bounds(low, high, low_open=False, high_open=False) -> str:
    if low is not None and high is not None:
        if not (low_open or high_open):
            return f" from {low} to {high}"
        return f" in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f" {'>' if low_open else '>='} {low}"
    if high is not None:
        return f" {'<' if high_open else '<='} {high}"
    return ""


def check_int(source, key: str, value, *, low=None, high=None, none: bool = False):
    """An integer (not a bool) in ``[low, high]``, and at most :data:`MAX_INT` in magnitude.

    The magnitude bound holds for every integer, so a count or seed that a check left
    unbounded can still not overflow or allocate without end.

    Parameters
    ----------
    source, key
        As :class:`ConfigError`.
    value : object
    low, high : int, optional
        Inclusive bounds.
    none : bool
        Also accept None (returned as is).

    Returns
    -------
    int or None
    """
    if value is None and none:
        return None
    what = "an integer" + _bounds(low, high) + (" or None" if none else "")
    if not _is_int(value):
        fail(source, key, f"expected {what}, {got(value)}")
    if (low is not None and value < low) or (high is not None and value > high):
        fail(source, key, f"expected {what}, got {value!r}")
    if abs(value) > MAX_INT:  # no bound of its own: the one of every integer
        lo, hi = -MAX_INT if low is None else low, MAX_INT if high is None else high
        fail(source, key, f"expected an integer from {lo} to {hi}, got {value!r}")
    return int(value)


def check_float(
    source,
    key: str,
    value,
    *,
    low=None,
    high=None,
    low_open: bool = False,
    high_open: bool = False,
    none: bool = False,
):
    """A finite real number (not a bool) within bounds, at most :data:`MAX_FLOAT` in magnitude.

    Infinity and NaN are always refused (TOML writes them ``inf`` and ``nan``), and so is a
    magnitude beyond :data:`MAX_FLOAT`, so no setting overflows where it is squared.

    Parameters
    ----------
    source, key
        As :class:`ConfigError`.
    value : object
    low, high : float, optional
        Bounds, inclusive unless ``low_open`` / ``high_open``.
    none : bool
        Also accept None (returned as is).

    Returns
    -------
    float or None
    """
    if value is None and none:
        return None
    bounds = _bounds(low, high, low_open, high_open)
    what = ("a number" + bounds if bounds else "a finite number") + (" or None" if none else "")
    if not _is_number(value):
        fail(source, key, f"expected {what}, {got(value)}")
    v = float(value)
    bad = not math.isfinite(v)
    if low is not None:
        bad |= v <= low if low_open else v < low
    if high is not None:
        bad |= v >= high if high_open else v > high
    if bad:
        fail(source, key, f"expected {what}, got {value!r}")
    if abs(v) > MAX_FLOAT:  # no bound of its own: the one of every number
        lo, hi = -MAX_FLOAT if low is None else low, MAX_FLOAT if high is None else high
        fail(source, key, f"expected a number from {lo:g} to {hi:g}, got {value!r}")
    return v


def check_bool(source, key: str, value) -> bool:
    """``True`` or ``False`` (also ``numpy.bool_``; not 0 / 1)."""
    if not isinstance(value, bool | np.bool_):
        fail(source, key, f"expected true or false, {got(value)}")
    return bool(value)


def check_str(
    source, key: str, value, *, pattern: str | None = None, what: str = "a string"
) -> str:
    """A string, matching ``pattern`` in full if given (``what`` describes it)."""
    if not isinstance(value, str) or (pattern is not None and not re.fullmatch(pattern, value)):
        fail(source, key, f"expected {what}, {got(value)}")
    return value


#: Longest name (it becomes file names with suffixes: a file system allows 255 bytes).
MAX_NAME = 100


def check_name(source, key: str, value) -> str:
    """A name that may become a file name: letters, digits, ``_``, ``-`` and ``.`` only, at
    most :data:`MAX_NAME` of them."""
    check_str(
        source, key, value, pattern=NAME_PATTERN, what="a name of letters, digits, '_', '-' or '.'"
    )
    if value in (".", ".."):
        fail(source, key, f"expected a name, not {value!r}")
    if len(value) > MAX_NAME:
        fail(source, key, f"expected a name of at most {MAX_NAME} characters, got {len(value)}")
    return value


def check_choice(source, key: str, value, allowed: Iterable):
    """One of ``allowed`` (a bool only if ``allowed`` holds bools)."""
    allowed = list(allowed)
    ok = not (isinstance(value, bool) and not any(isinstance(a, bool) for a in allowed))
    ok = ok and not isinstance(value, list | dict | np.ndarray) and value in allowed
    if not ok:
        fail(source, key, f"unknown value {value!r}", allowed)
    return value


def check_list(
    source,
    key: str,
    value,
    *,
    item: Callable | None = None,
    min_len: int = 0,
    max_len: int | None = None,
    unique: bool = False,
) -> list:
    """A list; each item checked by ``item(source, f"{key}[{i}]", v)``.

    Returns
    -------
    list
        The checked items.
    """
    what = "a non-empty list" if min_len == 1 else f"a list of at least {min_len} items"
    what = "a list" if min_len == 0 else what
    if max_len is not None:
        what += f" ({max_len} items at most)"
    short = isinstance(value, list) and len(value) < min_len
    if not isinstance(value, list) or short or (max_len is not None and len(value) > max_len):
        fail(source, key, f"expected {what}, {got(value)}")
    out = [item(source, f"{key}[{i}]", v) if item else v for i, v in enumerate(value)]
    if unique:
        for i, v in enumerate(out):
            if v in out[:i]:
                fail(source, f"{key}[{i}]", f"duplicate of {key}[{out.index(v)}], {v!r}")
    return out


def check_table(
    source, key: str, value, allowed: Iterable[str], *, required: Iterable[str] = ()
) -> dict:
    """A table (dict) with only ``allowed`` keys and every ``required`` one.

    ``key`` is the table's dotted key, ``""`` for the top level of a file. An unknown key is
    named in full (``key.unknown``) with the allowed keys; a missing one too.
    """
    allowed = list(allowed)
    if not isinstance(value, dict):
        fail(source, key or "<top level>", f"expected a table, {got(value)}")
    for k in value:
        if k not in allowed:
            fail(source, f"{key}.{k}" if key else str(k), "unknown key", allowed)
    for k in required:
        if k not in value:
            fail(source, f"{key}.{k}" if key else k, "missing required key")
    return value


def check_fields(obj, checks: Mapping[str, Callable]) -> None:
    """Check the fields of a (frozen) dataclass in ``__post_init__`` and store them normalised.

    Parameters
    ----------
    obj : dataclass instance
    checks : mapping
        Field name -> check called as ``check(None, name, value)`` (e.g. a
        ``functools.partial`` of :func:`check_float`), returning the value to store.
    """
    for name, check in checks.items():
        object.__setattr__(obj, name, check(None, name, getattr(obj, name)))


def load_toml(path: str | Path) -> tuple[dict[str, Any], bytes]:
    """Read a TOML file: ``(data, raw bytes)``; a file that cannot be read is a ConfigError.

    The key of a file-level error is ``<file>``: ``p.toml: <file>: not valid TOML: ...``.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        fail(path, "<file>", "file not found")
    except OSError as exc:
        fail(path, "<file>", f"cannot be read ({exc.strerror or exc})")
    try:
        return tomllib.loads(raw.decode("utf-8")), raw
    except UnicodeDecodeError as exc:
        fail(path, "<file>", f"not UTF-8 text ({exc.reason} at byte {exc.start})")
    except tomllib.TOMLDecodeError as exc:
        fail(path, "<file>", f"not valid TOML: {exc}")


def arg_type(kind: type, check: Callable, **bounds) -> Callable[[str], Any]:
    """An argparse ``type=``: parse the text as ``kind`` and apply ``check`` with ``bounds``.

    argparse prints the problem as ``argument --subjects: expected an integer >= 1, got 0``
    and exits with status 2.

    Examples
    --------
    >>> arg_type(int, check_int, low=1)("3")
    3
    """

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            value = text  # fails the check: "expected an integer >= 1, got 'x'"
        try:
            return check(None, "", value, **bounds)
        except ConfigError as exc:
            problem = exc.problem.removesuffix(" (str)") if value is text else exc.problem
            raise argparse.ArgumentTypeError(problem) from None

    parse.__name__ = kind.__name__  # argparse names the type in some messages
    return parse
