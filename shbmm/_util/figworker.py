"""Figures drawn here and in the figure worker: :func:`draw_figures`, and the one other process
that draws figures beside this one.

It is a fresh interpreter (never a fork of a large parent; not multiprocessing's spawn either,
which runs the caller's script again when it has no ``if __name__ == "__main__"`` guard) with
this process's import path, connected by a socket pair. It imports the modules it is given and
draws a throw-away figure (fonts, the mathtext parser, both canvases), says it is ready, then
draws one figure at a time until its socket closes. It is started once (:func:`start_worker`,
also ahead of need) and kept for later figures until :func:`stop_worker` or exit; a fork of
this process starts its own and never stops its parent's. :func:`idle_cpus` says whether a CPU
is free for it.
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable

from shbmm._util.plotting import draw_figure

__all__ = [
    "TaskError",
    "draw_figures",
    "drop",
    "idle_cpus",
    "running",
    "start_worker",
    "stop_worker",
]

_LOG = logging.getLogger("shbmm._util.plotting")  # the figures' logger: one place to look


def idle_cpus(seconds: float = 0.15) -> float | None:
    """How many of the CPUs this process may use were idle over the next ``seconds``
    (``/proc/stat``); None where that cannot be read (not Linux).

    Examples
    --------
    >>> n = idle_cpus(0.05)
    >>> n is None or 0.0 <= n <= len(os.sched_getaffinity(0))
    True
    """
    try:
        cpus = {f"cpu{i}" for i in os.sched_getaffinity(0)}

        def ticks() -> dict[str, tuple[int, int]]:  # cpu -> (idle + iowait, all but guest)
            with open("/proc/stat") as fh:
                rows = [line.split() for line in fh if line.startswith("cpu")]
            return {
                r[0]: (int(r[4]) + int(r[5]), sum(map(int, r[1:9]))) for r in rows if r[0] in cpus
            }

        before = ticks()
        time.sleep(seconds)
        after = ticks()
        spans = [(after[c][0] - before[c][0], after[c][1] - before[c][1]) for c in after]
        return sum(idle / total for idle, total in spans if total > 0) if spans else None
    except (OSError, ValueError, AttributeError, KeyError, IndexError):
        return None


def _serve(fd: int, modules: tuple[str, ...]) -> None:  # pragma: no cover - the worker's
    """The worker's loop on the socket ``fd``: warm up, say ``ready``, then draw each task
    received until EOF."""
    import importlib
    import pickle
    import traceback
    from multiprocessing.connection import Connection

    from shbmm._util.plotting import draw_figure, figure_png, figure_svg, new_figure

    conn = Connection(fd)
    try:
        for name in modules:
            importlib.import_module(name)
        fig, ax = new_figure(figsize=(1.0, 1.0))  # fonts, the mathtext parser, both canvases
        ax.set_xscale("log")
        ax.plot([1e-3, 1.0], [0.0, 1.0])
        ax.set_title("warm-up")
        figure_png(fig)
        figure_svg(fig)
        conn.send(("ready", None))
        while raw := conn.recv_bytes():
            try:  # unpickled here: a task naming what this process cannot import is an error
                if (msg := pickle.loads(raw)) is None:
                    break
                conn.send(("ok", draw_figure(*msg)))
            except Exception:
                conn.send(("error", traceback.format_exc(limit=6)))
    except (EOFError, OSError, KeyboardInterrupt):
        pass


#: The worker's command: this interpreter, this process's import path, then :func:`_serve`
#: (a fresh interpreter, not multiprocessing's spawn, which would run the caller's script
#: again in it when that script has no ``if __name__ == "__main__"`` guard).
_COMMAND = (
    "import json, sys; a = json.loads(sys.argv[1]); sys.path[:] = a['path']; "
    "from shbmm._util.figworker import _serve; _serve(a['fd'], tuple(a['modules']))"
)


class _Worker:
    """One figure process and the socket to it (one figure at a time: ``lock``), of the
    process ``pid`` that started it (a fork of that process starts its own)."""

    def __init__(self, modules: tuple[str, ...]):
        import json
        import socket
        import subprocess
        from multiprocessing.connection import Connection

        from shbmm._util.io import children_ignore_ctrl_c  # here: the worker needs no cv2

        ours, theirs = socket.socketpair()
        with ours, theirs, children_ignore_ctrl_c(loky=False):  # this process stops it (atexit)
            args = json.dumps({"path": sys.path, "fd": theirs.fileno(), "modules": modules})
            self.proc = subprocess.Popen(
                [sys.executable, "-c", _COMMAND, args],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
            )
            self.conn = Connection(ours.detach())
        self.is_ready, self.pid, self.lock = False, os.getpid(), threading.Lock()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def ready(self, timeout: float) -> bool:
        """Whether the worker has warmed up (waits up to ``timeout`` s); raises EOFError when
        it died first."""
        with self.lock:
            if not self.is_ready and self.conn.poll(timeout):
                kind, _ = self.conn.recv()
                self.is_ready = kind == "ready"
            return self.is_ready

    def draw(self, msg: tuple, timeout: float) -> tuple[bytes, bytes]:
        """``draw_figure(*msg)`` in the worker."""
        with self.lock:
            self.conn.send(msg)  # pickled first: an unpicklable task raises, nothing sent
            if not self.conn.poll(timeout):
                raise TimeoutError(f"no figure after {timeout:g} s")
            kind, value = self.conn.recv()
        if kind != "ok":
            raise TaskError(value)
        return value

    def close(self, *, kill: bool = False) -> None:
        if not kill:
            try:
                self.conn.send(None)
                self.proc.wait(timeout=5.0)
            except Exception:
                pass
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.conn.close()


class TaskError(Exception):
    """The worker's maker raised (the worker itself is fine)."""


_WORKER: _Worker | None = None
_WORKER_LOCK = threading.Lock()
atexit.register(lambda: stop_worker())  # before the interpreter goes: no process left behind


def start_worker(modules=()) -> None:
    """Start the figure worker unless one is running; return at once.

    Parameters
    ----------
    modules : sequence of str
        Modules the worker imports while warming up (the figure makers' modules).
    """
    global _WORKER
    with _WORKER_LOCK:
        if _WORKER is not None and _WORKER.pid != os.getpid():  # a fork: the parent's worker
            _WORKER = None
        if _WORKER is None or not _WORKER.alive():
            if _WORKER is not None:
                _WORKER.close(kill=True)
            _WORKER = _Worker(tuple(modules))


def stop_worker() -> None:
    """Stop the figure worker, if one is running (a later :func:`start_worker` starts another)."""
    global _WORKER
    with _WORKER_LOCK:
        worker, _WORKER = _WORKER, None
    if worker is not None and worker.pid == os.getpid():  # never a parent's, from a fork
        worker.close()


def running(modules=()) -> _Worker:
    """This process's figure worker, started now if none is running (:func:`start_worker`)."""
    start_worker(modules)
    return _WORKER


def drop(worker: _Worker, why: BaseException) -> None:
    """Stop a worker that failed (it is killed; the next :func:`start_worker` starts another),
    with a warning naming why."""
    global _WORKER
    last = (str(why).strip().splitlines() or [""])[-1]
    _LOG.warning(
        "figure worker dropped (%s: %s); its figures are drawn here", type(why).__name__, last
    )
    with _WORKER_LOCK:
        if _WORKER is worker:
            _WORKER = None
    worker.close(kill=True)


#: matplotlib settings that are the process's, not the drawing's (never sent to the worker).
_PROCESS_RC = frozenset({"backend", "backend_fallback", "interactive", "webagg.port"})


def _rc_changes() -> dict:
    """The matplotlib settings this process changed since it loaded them (none when it has
    not imported matplotlib), without the process-wide ones (:data:`_PROCESS_RC`)."""
    mpl = sys.modules.get("matplotlib")
    if mpl is None or not hasattr(mpl, "rcParamsOrig"):
        return {}
    orig = mpl.rcParamsOrig
    # dict's own items: RcParams' getter would resolve the backend (and import pyplot)
    return {
        k: v
        for k, v in dict.items(mpl.rcParams)
        if k not in _PROCESS_RC and not (k in orig and dict.__getitem__(orig, k) == v)
    }


def draw_figures(
    figures: dict[str, tuple[Callable, tuple, dict]],
    *,
    workers: int | None = 1,
    freeze: bool = False,
    modules=(),
    timeout: float = 120.0,
) -> dict[str, tuple[bytes, bytes]]:
    """PNG and SVG bytes of figures, drawn here and, when there is a CPU for it, in the figure
    worker.

    Parameters
    ----------
    figures : dict
        name -> ``(maker, args, kwargs)``; ``maker(*args, **kwargs)`` returns the Figure. For
        the worker, makers are module-level functions and their arguments picklable (a task
        that is not is drawn here). This process draws from the front, the worker from the
        back: put the figures whose arguments are cheapest to send last.
    workers : int or None
        Processes that draw: 1 only this one; 2 or more this one and the worker (one); None
        the worker too when this process may use two CPUs (on POSIX) and, measured over
        0.15 s while this one draws its first figure, at least half of another is idle
        (:func:`~shbmm._util.idle_cpus`; a machine busy with other work draws
        faster in one process).
    freeze : bool
        Freeze each figure's ticks before drawing it (:func:`freeze_ticks`; the same bytes
        for figures whose limits are final when made).
    modules : sequence of str
        Imported by a worker started here (:func:`~shbmm._util.start_worker`).
    timeout : float
        Seconds a figure may take in the worker before the worker is dropped.

    Returns
    -------
    dict
        name -> ``(png, svg)``, in the order of ``figures``.
    """
    keys = list(figures)
    auto = workers is None
    if auto:  # the worker gets its socket by descriptor: POSIX only
        cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        workers = min(2, cpus if isinstance(cpus, int) else len(cpus)) if os.name == "posix" else 1
    if workers < 2 or len(keys) < 2:
        return {k: draw_figure(figures[k], None, freeze) for k in keys}
    out: dict[str, tuple[bytes, bytes]] = {}
    todo, lock, left = deque(keys), threading.Lock(), []
    rc, t0 = _rc_changes(), time.perf_counter()

    def feed() -> None:  # in a thread: hands the worker the last figure left, one at a time
        if auto and (idle := idle_cpus()) is not None and idle < 0.5:
            return _LOG.debug("%.2f CPUs idle: every figure drawn here", idle)
        try:
            worker = running(modules)
        except Exception as exc:  # no process can be started here: all drawn here
            return _LOG.warning("no figure worker (%s); drawing serially", exc)
        while True:
            try:
                if not worker.ready(0.02):
                    with lock:
                        if not todo:
                            return
                    continue
            except (EOFError, OSError) as exc:
                return drop(worker, exc)
            with lock:
                if not todo:
                    return
                key = todo.pop()
            try:
                t = time.perf_counter()
                out[key] = worker.draw((figures[key], rc, freeze), timeout)
                _LOG.debug(
                    "figure %s: %.3f-%.3f s, in the worker", key, t - t0, time.perf_counter() - t0
                )
            except TaskError as exc:
                _LOG.debug("figure %s failed in the worker: %s", key, exc)
                left.append(key)
            except (TimeoutError, EOFError, OSError) as exc:
                left.append(key)
                return drop(worker, exc)
            except Exception:  # could not be sent (pickling): drawn here
                left.append(key)

    feeder = threading.Thread(target=feed, name="shbmm-figure-feeder", daemon=True)
    feeder.start()
    try:
        while True:
            with lock:
                if not todo:
                    break
                key = todo.popleft()
            t = time.perf_counter()
            out[key] = draw_figure(figures[key], None, freeze)
            _LOG.debug("figure %s: %.3f-%.3f s, here", key, t - t0, time.perf_counter() - t0)
    finally:
        with lock:
            todo.clear()
        feeder.join()
    for key in left:
        out[key] = draw_figure(figures[key], None, freeze)
    return {k: out[k] for k in keys}
