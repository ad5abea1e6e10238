"""The progress line of a long job: the CLI's and ``shbmm.run(progress=True)``'s without tqdm."""

from __future__ import annotations

import logging
import sys
import time

__all__ = ["Progress"]


class Progress:
    """Progress of ``total`` items on stderr: a counter rewritten in place when stderr is a
    terminal, else a log line (``shbmm.progress``, INFO) each time another ``interval`` seconds
    have passed, and a last one at the end when there were others (a job shorter than
    ``interval`` prints nothing), so CI logs, nohup and batch schedulers show a long run's
    progress. Silent when the ``shbmm`` logger is above INFO (``--quiet``)."""

    #: Seconds between two log lines (when stderr is not a terminal).
    INTERVAL = 10.0

    def __init__(self, total: int, label: str, *, interval: float | None = None):
        self.total, self.label, self.t0 = total, label, time.perf_counter()
        self.interval = self.INTERVAL if interval is None else interval
        self.tty, self.last, self.lines = sys.stderr.isatty(), 0.0, 0
        self.log = logging.getLogger("shbmm.progress")

    def __call__(self, done: int) -> None:
        if not self.log.isEnabledFor(logging.INFO):
            return
        el = time.perf_counter() - self.t0
        eta = el / max(done, 1) * (self.total - done)
        text = f"{self.label}: {done}/{self.total}  {el:5.0f}s  eta {eta:4.0f}s"
        if self.tty:
            sys.stderr.write(f"\r{text}" + ("\n" if done >= self.total else ""))
            sys.stderr.flush()
        elif el - self.last >= self.interval or (done >= self.total and self.lines):
            self.last, self.lines = el, self.lines + 1
            self.log.info("%s", " ".join(text.split()))
