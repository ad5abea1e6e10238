"""Where a run's time goes: wall time, work counts and peak memory per pipeline stage.

A :class:`StageClock` is handed through :func:`shbmm.pipeline.runner.run_experiment`. Stages
that run in this process are timed around their code (:meth:`StageClock.stage`); the stages of
the work items (render, fit, de-light, store), which run in joblib workers, are timed there and
added up (:meth:`StageClock.add`), and their share of the parallel section's wall time is their
share of the workers' time. ``shbmm bench run EXPERIMENT`` prints the table
(:func:`stage_table`); every run keeps it in results.json (``provenance.stages``).
"""

from __future__ import annotations

import contextlib
import logging
import resource
import sys
import threading
import time

__all__ = ["ANNOUNCE_S", "PARALLEL", "STAGES", "StageClock", "peak_rss_mb", "stage_table", "tick"]

_LOG = logging.getLogger("shbmm")

#: A stage still running after this many seconds says so (and its seconds when it ends).
ANNOUNCE_S = 5.0

#: Stages in pipeline order, with what their count counts.
STAGES = {
    "model": "models",
    "cache reads": "entries",
    "render": "images",
    "fit": "images",
    "de-light": "images",
    "store": "entries",
    "features": "images",
    "distances": "recognizers",
    "metrics": "cells",
    "report": "files",
}
#: The stages timed in the workers, inside the parallel section ``images and fits``.
PARALLEL = ("render", "fit", "de-light", "store")


def peak_rss_mb(who: int = resource.RUSAGE_SELF) -> float:
    """Peak resident memory of this process (or its reaped children), MB."""
    peak = resource.getrusage(who).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10  # bytes on macOS


def tick(clock: dict, stage: str, start: float, count: int) -> None:
    """Add the seconds since ``start`` (``time.perf_counter``) and ``count`` to a worker's
    clock ``{"seconds": {}, "counts": {}}`` (what :meth:`StageClock.merge` adds up)."""
    clock["seconds"][stage] = clock["seconds"].get(stage, 0.0) + time.perf_counter() - start
    clock["counts"][stage] = clock["counts"].get(stage, 0) + count


class StageClock:
    """Seconds, counts and memory high-water marks of a run's stages.

    Attributes
    ----------
    seconds, counts : dict of str
        Per stage: wall seconds (worker seconds for :data:`PARALLEL` stages) and work done.
    peak_mb : dict of str to float
        This process's peak resident memory when each stage ended (a high-water mark: the stage
        where it rises is the one that needed the memory).
    worker_peak_mb : float
        Largest peak resident memory any worker reported.
    parallel_wall : float
        Wall seconds of the section that renders and fits (the workers' stages).
    """

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.peak_mb: dict[str, float] = {}
        self.worker_peak_mb = 0.0
        self.parallel_wall = 0.0

    @contextlib.contextmanager
    def stage(self, name: str, count: int = 0):
        """Time the block as stage ``name`` (added to earlier blocks of that stage). A block
        still running after :data:`ANNOUNCE_S` seconds says so on the ``shbmm`` logger, and
        says its seconds when it ends: no stage of a run is silent for long."""
        t = time.perf_counter()
        timer = threading.Timer(ANNOUNCE_S, _LOG.info, ("%s: running ...", name))
        timer.daemon = True
        timer.start()
        try:
            yield
        finally:
            timer.cancel()
            seconds = time.perf_counter() - t
            self.add(name, seconds, count)
            self.peak_mb[name] = peak_rss_mb()
            if seconds >= ANNOUNCE_S:
                _LOG.info("%s: done in %.0f s", name, seconds)

    def add(self, name: str, seconds: float, count: int = 0) -> None:
        """Add ``seconds`` and ``count`` to stage ``name`` (one of :data:`STAGES`)."""
        if name not in STAGES:
            raise ValueError(f"stage: expected one of {list(STAGES)}, got {name!r}")
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)
        self.counts[name] = self.counts.get(name, 0) + int(count)

    def merge(self, worker: dict) -> None:
        """Add a worker's ``{"seconds": {...}, "counts": {...}, "peak_mb": float}``."""
        for name, s in worker["seconds"].items():
            self.add(name, s, worker["counts"].get(name, 0))
        self.worker_peak_mb = max(self.worker_peak_mb, float(worker["peak_mb"]))

    def wall(self) -> dict[str, float]:
        """Stage -> wall seconds: a parallel stage gets its share of the workers' time of
        :attr:`parallel_wall`; the others are timed in this process."""
        busy = sum(self.seconds.get(k, 0.0) for k in PARALLEL)
        out = {}
        for name in STAGES:
            if name not in self.seconds:
                continue
            s = self.seconds[name]
            out[name] = s * self.parallel_wall / busy if name in PARALLEL and busy > 0 else s
        return out

    def document(self) -> dict:
        """The ``provenance.stages`` of results.json."""
        wall = self.wall()
        return {
            "wall_s": wall,
            "worker_s": {k: self.seconds[k] for k in PARALLEL if k in self.seconds},
            "counts": {k: self.counts.get(k, 0) for k in wall},
            "peak_rss_mb": dict(self.peak_mb),
            "worker_peak_rss_mb": self.worker_peak_mb,
            "parallel_wall_s": self.parallel_wall,
        }


def stage_table(doc: dict, total: float) -> list[list[str]]:
    """Rows of the stage table (stage, seconds, share, per second, peak MB) from
    :meth:`StageClock.document` and the run's total wall seconds."""
    rows = []
    for name, s in doc["wall_s"].items():
        n = doc["counts"].get(name, 0)
        rate = f"{n / s:.3g} {STAGES[name]}/s" if n and s > 0 else ""
        peak = doc["peak_rss_mb"].get(name)
        peak = f"{peak:.0f}" if peak is not None else f"{doc['worker_peak_rss_mb']:.0f} (worker)"
        share = f"{100 * s / total:.1f} %" if total > 0 else ""
        rows.append([name, f"{s:.2f}", share, rate, peak])
    timed = sum(doc["wall_s"].values())
    rows.append(
        [
            "(other)",
            f"{max(total - timed, 0):.2f}",
            f"{100 * max(total - timed, 0) / total:.1f} %" if total > 0 else "",
            "",
            "",
        ]
    )
    rows.append(["total", f"{total:.2f}", "100 %", "", ""])
    return rows
