"""What the command's parts share: typed arguments, the model argument, the checks made before
any work (output paths, worker counts), a progress line."""

from __future__ import annotations

import logging
import os
import sys

from shbmm._util.progress import Progress
from shbmm._util.validation import arg_type, check_float, check_int, fail

__all__ = [
    "Progress",
    "check_workers",
    "configure_logging",
    "cores",
    "count",
    "load_model_arg",
    "noise",
    "positive",
    "share",
]


def count(low: int):
    """argparse type of an integer >= ``low`` ("argument --subjects: expected an integer >= 1")."""
    return arg_type(int, check_int, low=low)


positive = arg_type(float, check_float, low=0, low_open=True)
noise = arg_type(float, check_float, low=0)
share = arg_type(float, check_float, low=0, high=1, low_open=True, high_open=True)


def cores() -> int:
    """Cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def check_workers(requested: int | None, from_file: int, *, force: bool, source: str) -> None:
    """Refuse ``--workers`` beyond the cores unless ``--force``; warn for the file's value.

    Every worker is a process that loads the model and fits on its own (its own copy of the
    model in memory); more workers than cores add memory and no speed. A number given on the
    command line is the user's own and is refused (exit 2) unless ``--force``; the experiment
    file's ``[run] workers`` is shared between machines, so beyond this machine's cores it only
    draws a one-line warning on stderr. Results do not depend on the number of
    workers (every draw is seeded from names).
    """
    n = cores()
    if requested is not None and requested > n and not force:
        problem = (
            f"{requested} is more than the {n} cores this process may use (each worker is a "
            "process holding the model); pass --force to run them anyway"
        )
        fail(None, "--workers", problem)
    if requested is None and from_file > n:
        print(
            f"shbmm run: warning: {source}: run.workers = {from_file} is more than the {n} "
            f"cores here; running {from_file} processes (--workers N overrides)",
            file=sys.stderr,
        )


def load_model_arg(args):
    """The model of ``--model FILE``, else the cached default model."""
    from shbmm.model import cached_model, load_model

    return load_model(args.model) if args.model else cached_model()


class _Stderr(logging.StreamHandler):
    """A handler writing to whatever ``sys.stderr`` is now (pytest swaps it per test)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ assigns it
        pass


_HANDLER = _Stderr()
_HANDLER.setFormatter(logging.Formatter("%(message)s"))


def configure_logging(*, quiet: bool = False, verbose: bool = False) -> None:
    """Messages of the ``shbmm`` loggers on stderr, one line each: warnings always, progress
    (``shbmm.progress``, INFO) unless ``quiet``, debugging too when ``verbose``."""
    log = logging.getLogger("shbmm")
    if _HANDLER not in log.handlers:
        log.addHandler(_HANDLER)
    log.setLevel(logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO)
    log.propagate = True  # pytest's caplog and the caller's handlers still see everything
