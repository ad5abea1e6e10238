"""The one figure writer: matplotlib figures made without pyplot, written atomically as PNG.

Figures are :class:`matplotlib.figure.Figure` objects created directly, so shbmm never selects
a backend, never touches pyplot's global state (a notebook's ``%matplotlib inline`` keeps
working) and needs no ``close``. PNGs are rendered by the Agg canvas that ``savefig`` picks for
that format on any backend.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

from shbmm._util.io import atomic_write

__all__ = ["DPI", "figure_png", "figure_svg", "new_figure", "save_figure"]

#: Resolution of every PNG figure shbmm writes.
DPI = 110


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
    return atomic_write(path, figure_png(fig, dpi=dpi))
