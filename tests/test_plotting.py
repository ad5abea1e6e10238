"""The one figure writer (shbmm._util.plotting): no pyplot, atomic PNG files, one DPI."""

import matplotlib
import numpy as np

from shbmm._util.io import read_png
from shbmm._util.plotting import DPI, figure_png, new_figure, save_figure


def test_figures_are_made_without_pyplot_and_keep_the_backend():
    before = matplotlib.get_backend()
    import matplotlib.pyplot as plt

    n_open = len(plt.get_fignums())
    _fig, axes = new_figure(2, 3, figsize=(3, 2))
    assert axes.shape == (2, 3)
    assert len(plt.get_fignums()) == n_open  # not registered with pyplot: nothing to close
    assert matplotlib.get_backend() == before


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
