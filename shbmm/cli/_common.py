"""What the command's parts share: typed arguments, the model argument, a progress line."""

from __future__ import annotations

import sys
import time

from shbmm._util.validation import arg_type, check_float, check_int

__all__ = ["Progress", "count", "load_model_arg", "noise", "positive", "share"]


def count(low: int):
    """argparse type of an integer >= ``low`` ("argument --subjects: expected an integer >= 1")."""
    return arg_type(int, check_int, low=low)


positive = arg_type(float, check_float, low=0, low_open=True)
noise = arg_type(float, check_float, low=0)
share = arg_type(float, check_float, low=0, high=1, low_open=True, high_open=True)


def load_model_arg(args):
    """The model of ``--model FILE``, else the cached default model."""
    from shbmm.model import cached_model, load_model

    return load_model(args.model) if args.model else cached_model()


class Progress:
    """A one-line progress counter on stderr, silent when stderr is not a terminal."""

    def __init__(self, total: int, label: str):
        self.total, self.label, self.t0 = total, label, time.perf_counter()
        self.on = sys.stderr.isatty()

    def __call__(self, done: int) -> None:
        if self.on:
            el = time.perf_counter() - self.t0
            eta = el / max(done, 1) * (self.total - done)
            sys.stderr.write(f"\r{self.label}: {done}/{self.total}  {el:5.0f}s  eta {eta:4.0f}s")
            sys.stderr.flush()
            if done >= self.total:
                sys.stderr.write("\n")
