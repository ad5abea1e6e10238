"""The ``shbmm`` command: argument parsing and printing only; the work is the library's.

Bad input ends with one line on stderr naming the file, row or key and what was expected, and
exit status 2; Ctrl-C with ``shbmm: interrupted`` and exit status 130, the worker processes
killed; finished files are never lost (every file is written atomically). The
sub-commands live by topic: :mod:`shbmm.cli._scene` (synth, model, figure, stats, bench),
:mod:`shbmm.cli._images` (fit, relight and the truth reports), :mod:`shbmm.cli._landmarks`
(landmarks: found by a detector), :mod:`shbmm.cli._runs` (run,
check), :mod:`shbmm.cli._world` (world-size), :mod:`shbmm.cli._stability` (stability),
:mod:`shbmm.cli._order` (model-order), :mod:`shbmm.cli._budget` (error-budget) and
:mod:`shbmm.cli._reports` (reports: the committed reports regenerated and checked).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading

from shbmm import __version__
from shbmm._util.io import no_hugepage_advice
from shbmm.cli import (
    _budget,
    _images,
    _landmarks,
    _order,
    _reports,
    _runs,
    _scene,
    _stability,
    _world,
)
from shbmm.cli._common import configure_logging

__all__ = ["build_parser", "main"]

DESCRIPTION = (
    "Face recognition under unknown lighting and pose with a Spherical Harmonic Basis Morphable "
    "Model: synthetic scenes, fitting, de-/re-lighting, experiments and their regression gate."
)


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (``shbmm synth: error: argument --subjects:
    ...``) and exit status 2; ``--help`` still prints the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Help(argparse.HelpFormatter):
    """Help that shows each option's default, unless it is None or a switch's False (those
    say in their own words what happens without them) or the help already names it."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if (
            default in (None, False, argparse.SUPPRESS)
            or "default" in text
            or not (action.option_strings or action.nargs == "?")
        ):
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    """The parser of every sub-command: each has a description (its one-line help, unless it
    gives a longer one) and shows every flag's default in ``--help``."""
    fmt = _Help
    p = _Parser(prog="shbmm", description=DESCRIPTION, formatter_class=fmt)
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    talk = p.add_mutually_exclusive_group()
    talk.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="print only warnings and errors on stderr (no progress)",
    )
    talk.add_argument("-v", "--verbose", action="store_true", help="print debugging messages too")
    sub = p.add_subparsers(
        dest="command",
        required=True,
        metavar="COMMAND",
        help="one of the commands below; `shbmm COMMAND --help` for its own",
    )
    for part in (_scene, _images, _landmarks, _runs, _world, _stability, _order, _budget, _reports):
        part.add_commands(sub)
    comp = sub.add_parser(
        "completion",
        help='print a shell completion script: eval "$(shbmm completion bash)"',
    )
    comp.add_argument(
        "shell", choices=["bash"], help="the shell (bash; zsh reads it too via bashcompinit)"
    )
    comp.set_defaults(func=_cmd_completion)
    helps = {a.dest: a.help for a in sub._choices_actions}
    for name, cmd in sub.choices.items():
        cmd.formatter_class = fmt
        talk = cmd.add_mutually_exclusive_group()  # also after the command: `shbmm run -q ...`
        talk.add_argument(
            "-q",
            "--quiet",
            action="store_true",
            default=argparse.SUPPRESS,
            help="print only warnings and errors on stderr (no progress)",
        )
        talk.add_argument(
            "-v",
            "--verbose",
            action="store_true",
            default=argparse.SUPPRESS,
            help="print debugging messages too",
        )
        if not cmd.description:
            cmd.description = (helps.get(name) or name)[:1].upper() + (helps.get(name) or "")[1:]
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``shbmm`` command; returns the exit status (2: bad input, one line;
    130: interrupted by Ctrl-C, one line, no worker process left)."""
    args = build_parser().parse_args(argv)
    configure_logging(quiet=args.quiet, verbose=args.verbose)
    no_hugepage_advice()
    interrupted, previous = _catch_interrupt()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return _interrupted()
    except (ValueError, OSError, KeyError) as exc:  # OSError: a file or folder we cannot use
        if interrupted:  # a worker's error of the same Ctrl-C (it reached the process group)
            return _interrupted()
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"shbmm {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except Exception:
        if interrupted:
            return _interrupted()
        raise
    finally:
        if previous is not None:  # main() called in a process of its own, e.g. a test's
            signal.signal(signal.SIGINT, previous)


def _cmd_completion(args) -> int:
    from shbmm.cli._completion import bash_script
    from shbmm.experiment.shipped import shipped_experiments

    print(bash_script(build_parser(), [e.name for e in shipped_experiments()]), end="")
    return 0


def _catch_interrupt() -> tuple[list, object]:
    """Note each SIGINT in the list returned (then raise KeyboardInterrupt, as Python does), so
    that an error it caused in a worker counts as the interrupt; in the main thread only.
    Returns the list and the handler replaced (None: none replaced)."""
    seen: list = []
    if threading.current_thread() is not threading.main_thread():
        return seen, None

    def on_sigint(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    try:
        return seen, signal.signal(signal.SIGINT, on_sigint)
    except (ValueError, OSError):
        return seen, None


def _interrupted() -> int:
    """Ctrl-C: the workers killed (none left behind), one line, exit status 130 (128 + SIGINT).
    Finished files are whole: every file is written atomically."""
    with contextlib.suppress(ValueError):  # a second Ctrl-C does not cut the cleanup short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    from shbmm.pipeline.cluster import stop_workers

    stop_workers()
    print("shbmm: interrupted", file=sys.stderr)
    return 130
