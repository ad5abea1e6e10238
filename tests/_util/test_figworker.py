"""The figure worker (shbmm._util.figworker): started once and kept, warm when ready, one per
process (a fork starts its own), dropped when it fails; how many CPUs are idle. Drawing with it
is tested with the figure writer (tests/_util/test_plotting.py)."""

import os

import pytest

from shbmm._util import figworker
from shbmm._util.figworker import TaskError, idle_cpus


@pytest.mark.slow
def test_a_worker_is_started_once_warms_up_and_is_used_again():
    first = figworker.running()
    assert first.ready(60.0) and figworker.running() is first  # kept, not started again
    task = (int, ("x",), {})  # a maker that raises there: the worker sends its traceback
    with pytest.raises(TaskError, match=r"ValueError: invalid literal for int\(\)"):
        first.draw((task, None, False), 30.0)
    assert first.alive() and figworker.running() is first  # a task's error leaves it running


@pytest.mark.slow
def test_a_dropped_worker_is_killed_and_replaced(caplog):
    worker = figworker.running()
    figworker.drop(worker, RuntimeError("first line\nlast line"))
    assert not worker.alive() and figworker._WORKER is None
    assert "figure worker dropped (RuntimeError: last line)" in caplog.text
    assert figworker.running() is not worker


def test_idle_cpus_counts_at_most_the_cpus_this_process_may_use():
    n = idle_cpus(0.05)
    assert n is None or 0.0 <= n <= len(os.sched_getaffinity(0)) + 1e-9


def test_a_forked_process_starts_its_own_worker_and_leaves_the_parents_alone(monkeypatch):
    class Fake:  # a worker without a process
        def __init__(self, modules=()):
            self.pid, self.closed = os.getpid(), False

        def alive(self):
            return not self.closed

        def close(self, kill=False):
            self.closed = True

    monkeypatch.setattr(figworker, "_Worker", Fake)
    parents = Fake()
    parents.pid = -1  # as a fork sees the worker of the process it was forked from
    monkeypatch.setattr(figworker, "_WORKER", parents)
    figworker.start_worker()
    mine = figworker._WORKER
    assert mine is not parents and mine.pid == os.getpid() and not parents.closed
    monkeypatch.setattr(figworker, "_WORKER", parents)
    figworker.stop_worker()  # not ours: forgotten, not stopped
    assert figworker._WORKER is None and not parents.closed
    figworker._WORKER = mine
    figworker.stop_worker()
    assert mine.closed and figworker._WORKER is None
