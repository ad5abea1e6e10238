"""The one figure writer (shbmm._util.plotting): no pyplot, atomic PNG files, one DPI; frozen
ticks; figures drawn in the figure worker, the same bytes, and every way the worker can fail."""

import logging
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from shbmm._util import figworker
from shbmm._util.figworker import draw_figures
from shbmm._util.io import read_png
from shbmm._util.plotting import (
    DPI,
    figure_png,
    figure_svg,
    freeze_ticks,
    new_figure,
    save_figure,
)


@pytest.mark.slow
def test_figures_are_made_without_pyplot():
    import matplotlib.pyplot as plt

    n_open = len(plt.get_fignums())
    _fig, axes = new_figure(2, 3, figsize=(3, 2))
    assert axes.shape == (2, 3)
    assert len(plt.get_fignums()) == n_open  # not registered with pyplot: nothing to close


@pytest.mark.slow
def test_writing_figures_keeps_the_callers_backend(tmp_path):
    # in a fresh interpreter whose user chose the svg backend, write a report figure and a file
    code = f"""
import matplotlib
matplotlib.use("svg")
import pandas as pd
from shbmm._util.plotting import new_figure, save_figure
from shbmm._util.plotting import figure_png, figure_svg
from shbmm.reporting.figures import cmc_figure
pp = pd.DataFrame({{"recognizer": ["a", "a"], "rank": [1, 3], "subject": ["s0", "s1"]}})
cell = {{"gallery": {{}}, "probe": {{}}}}
res = {{"experiment": "x", "recognizers": {{"a": {{"cells": [cell]}}}}}}
fig = cmc_figure(res, pp)
assert figure_png(fig)[:4] == b"\\x89PNG" and b"<svg" in figure_svg(fig)
fig, ax = new_figure(figsize=(1, 1))
save_figure(fig, {str(tmp_path / "f.png")!r})
print(matplotlib.get_backend())
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "svg" and (tmp_path / "f.png").is_file()


def test_png_size_follows_figsize_and_dpi(tmp_path):
    fig, ax = new_figure(figsize=(2.0, 1.0))
    ax.imshow(np.eye(4))
    path = save_figure(fig, tmp_path / "sub" / "f.png")
    img = read_png(path)
    assert img.shape == (round(1.0 * DPI), round(2.0 * DPI))
    assert figure_png(fig, dpi=50)[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in path.parent.iterdir() if p.name != "f.png"]  # no temporary left


def test_a_figure_without_axes():
    fig, axes = new_figure(0, figsize=(1, 1))
    assert axes is None and fig.axes == []


def test_svg_keeps_text_as_text_and_is_reproducible():
    fig, ax = new_figure(figsize=(3, 2))
    ax.set_title("frontal → side")
    svg = figure_svg(fig)
    assert b"frontal \xe2\x86\x92 side</text>" in svg  # a <text> element, not glyph paths
    assert figure_svg(fig) == svg  # no timestamp: the same figure, the same bytes


# --- drawing in two processes (draw_figures, the figure worker) --------------------------------


def _lines(k: int, *, log: bool = False, offset: bool = False):
    """Two panels sharing x: a linear (or log) x axis, y with an offset text when ``offset``."""
    fig, axes = new_figure(1, 2, figsize=(4, 2), sharex=True)
    x = np.geomspace(1e-3, 1, 20) if log else np.linspace(0, 7 + k, 20)
    for i, ax in enumerate(axes):
        ax.plot(x, (1e6 if offset else 0) + np.sin(x + i + k), marker="o", ms=2, label=f"c{i}")
        ax.set_title(f"panel {i} → {k}", fontsize=8)
        ax.grid(alpha=0.3, which="both")
    if log:
        axes[0].set_xscale("log")
    return fig


def _worker_only(action: str, parent: int):
    """A figure; in a process other than ``parent`` (the worker) it exits, sleeps or raises."""
    if os.getpid() != parent:
        if action == "exit":
            os._exit(3)
        if action == "sleep":
            time.sleep(30)
        if action == "raise":
            raise RuntimeError("only in the worker")
    return _lines(9)


def _ticks(fig) -> int:
    return sum(
        len(a.majorTicks) + len(a.minorTicks) for ax in fig.axes for a in (ax.xaxis, ax.yaxis)
    )


def _warm_worker():
    figworker.start_worker()
    assert figworker._WORKER.ready(60.0)
    return figworker._WORKER


def _figures(n: int = 4) -> dict:
    return {f"f{k}": (_lines, (k,), {"log": k % 2 == 1, "offset": k == 2}) for k in range(n)}


@pytest.mark.slow
@pytest.mark.parametrize(("log", "offset"), [(False, False), (True, False), (False, True)])
def test_frozen_ticks_draw_the_same_bytes_with_fewer_tick_objects(log, offset):
    free, frozen = _lines(0, log=log, offset=offset), _lines(0, log=log, offset=offset)
    freeze_ticks(frozen)
    assert figure_png(frozen) == figure_png(free) and figure_svg(frozen) == figure_svg(free)
    assert _ticks(frozen) < _ticks(free)  # the locators' locations outside the view: not made
    if offset:  # the offset text is kept: '1e6' drawn at the y axis
        assert frozen.axes[0].yaxis.get_major_formatter().get_offset() != ""


@pytest.mark.slow
def test_the_worker_draws_the_bytes_drawn_here(caplog):
    _warm_worker()
    figures = _figures()
    here = draw_figures(figures, workers=1, freeze=True)
    with caplog.at_level(logging.DEBUG, logger="shbmm._util.plotting"):
        both = draw_figures(figures, workers=2, freeze=True)
    assert list(both) == list(figures) and both == here
    where = [r.getMessage().rsplit(" ", 1)[-1] for r in caplog.records]
    assert "worker" in where and "here" in where, where  # each process drew some


@pytest.mark.slow
def test_matplotlib_settings_changed_here_reach_the_worker():
    from matplotlib import rc_context

    _warm_worker()
    figures = _figures(3)
    with rc_context({"lines.linewidth": 4.0, "axes.facecolor": "#dddddd"}):
        here = draw_figures(figures, workers=1)
        both = draw_figures(figures, workers=2)
    assert both == here
    assert here != draw_figures(figures, workers=1)  # the settings changed the figures


@pytest.mark.slow
@pytest.mark.parametrize("action", ["exit", "sleep"])
def test_a_worker_that_dies_or_hangs_is_dropped_and_its_figure_drawn_here(action, caplog):
    worker = _warm_worker()
    figures = _figures(3) | {"odd": (_worker_only, (action, os.getpid()), {})}  # the worker's
    with caplog.at_level(logging.WARNING, logger="shbmm._util.plotting"):
        both = draw_figures(figures, workers=2, timeout=1.0)
    assert both == draw_figures(figures, workers=1)
    assert "figure worker dropped" in caplog.text
    assert worker.proc.poll() is not None and figworker._WORKER is not worker  # gone
    assert draw_figures(_figures(2), workers=2) == draw_figures(_figures(2), workers=1)


@pytest.mark.slow
def test_a_figure_that_fails_in_the_worker_is_drawn_here_and_the_worker_kept(caplog):
    worker = _warm_worker()
    figures = _figures(3) | {"odd": (_worker_only, ("raise", os.getpid()), {})}
    with caplog.at_level(logging.WARNING, logger="shbmm._util.plotting"):
        assert draw_figures(figures, workers=2) == draw_figures(figures, workers=1)
    assert not caplog.records and figworker._WORKER is worker and worker.alive()


@pytest.mark.slow
def test_figures_the_worker_cannot_get_are_drawn_here(caplog):
    _warm_worker()
    figures = {"a": (_lines, (1,), {}), "b": (lambda: _lines(2), (), {})}  # a lambda: no pickle
    with caplog.at_level(logging.WARNING, logger="shbmm._util.plotting"):
        assert draw_figures(figures, workers=2) == draw_figures(figures, workers=1)
    assert not caplog.records


@pytest.mark.slow
def test_no_worker_is_started_for_one_process_or_a_busy_machine(monkeypatch):
    def refuse(*_a, **_k):
        raise AssertionError("a worker was started")

    monkeypatch.setattr(figworker, "start_worker", refuse)
    assert list(draw_figures(_figures(2), workers=1)) == ["f0", "f1"]
    monkeypatch.setattr(figworker, "idle_cpus", lambda *a: 0.2)  # another job on the other CPU
    assert list(draw_figures(_figures(2), workers=None)) == ["f0", "f1"]


@pytest.mark.slow
def test_a_worker_that_cannot_start_leaves_every_figure_to_this_process(monkeypatch, caplog):
    figworker.stop_worker()

    def cannot(*_a, **_k):
        raise OSError("no more processes")

    monkeypatch.setattr(figworker, "_Worker", cannot)
    with caplog.at_level(logging.WARNING, logger="shbmm._util.plotting"):
        assert draw_figures(_figures(2), workers=2) == draw_figures(_figures(2), workers=1)
    assert "no figure worker (no more processes); drawing serially" in caplog.text
