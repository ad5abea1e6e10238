"""The one figure writer: matplotlib figures made without pyplot, written atomically as PNG,
and drawn as PNG and SVG in this process and, when asked, one other.

Figures are :class:`matplotlib.figure.Figure` objects created directly, so shbmm never selects
a backend, never touches pyplot's global state (a notebook's ``%matplotlib inline`` keeps
working) and needs no ``close``. PNGs are rendered by the Agg canvas that ``savefig`` picks for
that format on any backend.

:func:`shbmm._util.figworker.draw_figures` draws several figures, each as PNG and SVG bytes
(:func:`draw_figure` each). With ``workers >= 2`` (or by default when a second CPU is idle) the
*figure worker* of :mod:`shbmm._util.figworker` draws beside this process: a fresh interpreter,
started once and kept, warm after its first second (:func:`~shbmm._util.figworker.start_worker`
starts it ahead of need). This process takes the figures from the front of the list and the
worker from the back, one at a time and only once it is ready, so a worker that starts late does
less and never delays the rest. The bytes are the same as drawn here (the same code; matplotlib
settings changed in this process are sent with each figure); a worker that fails, dies or
exceeds the time limit is dropped with a warning on the ``shbmm`` log and its figure drawn here.
"""

from __future__ import annotations

import io
import logging
import os
from pathlib import Path

__all__ = [
    "DPI",
    "figure_png",
    "figure_svg",
    "freeze_ticks",
    "new_figure",
    "save_figure",
]

#: Resolution of every PNG figure shbmm writes.
DPI = 110

_LOG = logging.getLogger(__name__)


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float], **kwargs):
    """A figure and its grid of axes, as ``pyplot.subplots`` but without pyplot.

    Parameters
    ----------
    nrows, ncols : int
        Grid of axes; ``nrows = 0`` gives a figure with no axes (add them yourself).
    figsize : (float, float)
        Inches.
    **kwargs
        Passed to :meth:`matplotlib.figure.Figure.subplots` (``squeeze``, ``gridspec_kw`` ...).

    Returns
    -------
    fig : matplotlib.figure.Figure
    axes : Axes or ndarray of Axes, or None when ``nrows = 0``
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, (fig.subplots(nrows, ncols, **kwargs) if nrows else None)


def figure_png(fig, *, dpi: int = DPI) -> bytes:
    """The PNG bytes of a figure."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def figure_svg(fig) -> bytes:
    """The SVG bytes of a figure (text kept as text, no timestamp: the same figure gives the
    same bytes)."""
    from matplotlib import rc_context

    buf = io.BytesIO()
    # matplotlib's defaults draw glyphs as paths and salt the element ids at random
    with rc_context({"svg.fonttype": "none", "svg.hashsalt": "shbmm"}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    return buf.getvalue()


def save_figure(fig, path: str | os.PathLike, *, dpi: int = DPI) -> Path:
    """Write a figure atomically as a PNG file; returns the path."""
    from shbmm._util.io import atomic_write  # here: the figure worker needs no OpenCV

    return atomic_write(path, figure_png(fig, dpi=dpi))


def freeze_ticks(fig) -> None:
    """Fix every axis's ticks to those it would draw now: the same figure, cheaper to draw.

    Each axis's major and minor ticks become a ``FixedLocator`` of the locations its locator
    gives inside the current view and a ``FixedFormatter`` of the labels (and offset text) its
    formatter gives them, as ``Axis`` computes them at every draw. A draw then makes no tick
    objects for locations outside the view and calls no locator or formatter. Call it when
    limits and scales are final: the ticks no longer follow a change of the limits. Axes other
    than rectilinear ones are left as they are.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    """
    import numpy as np
    from matplotlib.ticker import FixedFormatter, FixedLocator

    done = set()
    for ax in fig.axes:
        if ax.name != "rectilinear":
            continue
        for axis in (ax.xaxis, ax.yaxis):
            if id(axis.major) in done:  # shared axes share their tickers
                continue
            done.add(id(axis.major))
            lo, hi = sorted(axis.get_view_interval())  # the view, autoscaled if it must be
            view = sorted(axis.get_transform().transform([lo, hi]))
            tol = 1e-10 * (view[1] - view[0])  # as Axis._update_ticks: a closed view, 1e-10
            fixed = []
            for locs, ticker in (
                (axis.get_majorticklocs(), axis.major),
                (axis.get_minorticklocs(), axis.minor),
            ):
                labels = ticker.formatter.format_ticks(locs)
                offset = ticker.formatter.get_offset()
                with np.errstate(invalid="ignore", divide="ignore"):
                    t = axis.get_transform().transform(np.asarray(locs, float))
                keep = np.flatnonzero((t >= view[0] - tol) & (t <= view[1] + tol))
                fixed.append(([locs[i] for i in keep], [labels[i] for i in keep], offset))
            for (locs, labels, offset), major in zip(fixed, (True, False), strict=True):
                formatter = FixedFormatter(labels)
                formatter.set_offset_string(offset)
                if major:
                    axis.set_major_locator(FixedLocator(locs))
                    axis.set_major_formatter(formatter)
                else:
                    axis.set_minor_locator(FixedLocator(locs))
                    axis.set_minor_formatter(formatter)


def draw_figure(task, rc: dict | None = None, freeze: bool = False) -> tuple[bytes, bytes]:
    """``(png, svg)`` of the figure ``maker(*args, **kwargs)`` of ``task``, under ``rc``, its
    ticks frozen first (:func:`freeze_ticks`) when ``freeze``."""
    maker, args, kwargs = task
    if rc:
        from matplotlib import rc_context

        with rc_context(rc):
            return draw_figure(task, None, freeze)
    fig = maker(*args, **kwargs)
    if freeze:
        freeze_ticks(fig)
    return figure_png(fig), figure_svg(fig)
