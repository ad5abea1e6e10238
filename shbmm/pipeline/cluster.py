"""Fits on a Dask cluster (the optional extra ``shbmm[dask]``): ``shbmm run --scheduler``.

``--scheduler ADDRESS`` connects to a running ``dask.distributed`` scheduler
(``tcp://host:8786``, or ``host:8786``); ``--scheduler local:N`` starts a local cluster of N
worker processes (one thread each) for the run and closes it after. The runner sends each
(subject, pose) work item that the cache does not already hold to the cluster as one task
(:func:`map_items`); the task renders or reads its images, fits them and writes its entries to
the fit cache itself, so the workers share the cache (it must be a folder every worker sees
at the same path: a shared file system for a cluster of machines; the cache's per-item locks
and atomic writes make concurrent writers safe). Images travel as recipes or file paths,
never as pixels: a worker reads only its own item's files, one item at a time, and the
results come back as they finish. Every image's noise is seeded from its names, so the numbers
equal a local run's (``tests/pipeline/test_cluster.py``).

Dask is imported only here and only when a scheduler is given; without it installed,
``--scheduler`` fails with one line saying how to install it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import re
import signal
import threading
from collections.abc import Callable, Iterable, Iterator

from shbmm._util.io import children_ignore_ctrl_c
from shbmm._util.validation import fail

__all__ = [
    "check_scheduler",
    "dask_client",
    "map_items",
    "parse_scheduler",
    "run_items",
    "stop_workers",
]

_LOCAL = re.compile(r"local:(\d+)")
_ADDRESS = re.compile(r"(?:(tcp|tls|inproc|ucx|ws|wss)://)?[A-Za-z0-9_.\-\[\]:]+:\d+(/\S*)?")


def parse_scheduler(value: str, *, key: str = "--scheduler") -> tuple[str, int | str]:
    """``('local', N)`` for ``local:N`` (N >= 1), ``('address', value)`` for a scheduler
    address (``[tcp://]host:port``); anything else is one line ``<key>: expected ...``."""
    text = str(value).strip()
    m = _LOCAL.fullmatch(text)
    if m:
        if int(m[1]) < 1:
            fail(None, key, f"expected local:N with N >= 1, got {value!r}")
        return "local", int(m[1])
    if _ADDRESS.fullmatch(text):
        return "address", text if "://" in text else f"tcp://{text}"
    fail(None, key, f"expected local:N or a scheduler address [tcp://]host:port, got {value!r}")


def _distributed():
    try:
        import distributed
    except ImportError:
        fail(None, "--scheduler", "needs dask.distributed: python -m pip install 'shbmm[dask]'")
    return distributed


@contextlib.contextmanager
def dask_client(
    scheduler: str, *, processes: bool = True, timeout: str = "30s"
) -> Iterator[object]:
    """A ``distributed.Client`` for ``scheduler`` (:func:`parse_scheduler`): a local cluster
    started here (``processes`` False: worker threads in this process, for tests) and closed on
    exit, or a connection to a running scheduler (closed on exit; the cluster stays up)."""
    kind, value = parse_scheduler(scheduler)
    distributed = _distributed()
    with contextlib.ExitStack() as stack:
        if kind == "local":
            cluster = stack.enter_context(
                distributed.LocalCluster(
                    n_workers=value,
                    threads_per_worker=1,
                    processes=processes,
                    dashboard_address=":0",
                    silence_logs=40,
                )
            )
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(distributed.Client(value, timeout=timeout))
            except (OSError, TimeoutError) as exc:
                fail(None, "--scheduler", f"cannot reach the scheduler at {value} ({exc})")
        yield client


def map_items(
    func: Callable, items: Iterable[tuple], scheduler: str | object, *, processes: bool = True
) -> Iterator:
    """``func(*item)`` of every item on the cluster, yielded as each finishes.

    Parameters
    ----------
    func : callable
        A module-level function (workers import it by name).
    items : iterable of tuple
        Each task's arguments (small: recipes and paths, not pixels).
    scheduler : str or distributed.Client
        ``local:N``, an address, or a client to use as it is.
    """
    own = isinstance(scheduler, str)
    with (
        dask_client(scheduler, processes=processes)
        if own
        else contextlib.nullcontext(scheduler) as client
    ):
        distributed = _distributed()
        futures = [client.submit(func, *item, pure=False) for item in items]
        for fut in distributed.as_completed(futures):
            result = fut.result()
            fut.release()
            yield result


def check_scheduler(scheduler) -> None:
    """Check a ``scheduler`` argument before any work: None, a client, or a string that
    :func:`parse_scheduler` takes."""
    if isinstance(scheduler, str):
        parse_scheduler(scheduler)


def run_items(
    func: Callable, items: list[tuple], *, workers: int = 1, scheduler: str | object | None = None
) -> Iterator:
    """``func(*item)`` of every item: in this process (``workers`` 1 or one item), on joblib
    processes (in order), or on a Dask cluster (:func:`map_items`, as they finish)."""
    if scheduler is not None and items:
        return map_items(func, items, scheduler)
    if min(workers, len(items)) < 2:  # no process to start for one item or none
        return (func(*item) for item in items)
    from joblib import Parallel, delayed

    with children_ignore_ctrl_c():  # the first tasks are sent, so the workers started, here
        return Parallel(n_jobs=workers, return_as="generator")(delayed(func)(*it) for it in items)


def stop_workers(timeout: float = 10.0) -> None:
    """Kill joblib's worker processes now, waiting until they are gone: an interrupted run
    (Ctrl-C) leaves none behind, not even idle ones kept for reuse (:func:`run_items` and
    :func:`shbmm.model.exemplar_vectors` share loky's one reusable executor). Waits at most
    ``timeout`` seconds for the executor, then kills the processes left itself."""
    import sys

    module = sys.modules.get("joblib.externals.loky.reusable_executor")
    executor = getattr(module, "_executor", None)  # loky keeps its one executor here
    if executor is not None:

        def shutdown():
            with contextlib.suppress(Exception):  # already broken or shut down: nothing to kill
                executor.shutdown(wait=True, kill_workers=True)

        stopper = threading.Thread(target=shutdown, daemon=True)
        stopper.start()
        stopper.join(timeout)  # bounded: an executor stuck mid-Ctrl-C must not hang the exit
    for child in multiprocessing.active_children():  # whatever is left (loky's workers too)
        with contextlib.suppress(OSError):  # gone already (loky's processes have no kill())
            os.kill(child.pid, signal.SIGKILL)
        child.join(timeout)
