"""The one figure writer (shbmm._util.plotting): no pyplot, atomic PNG files, one DPI."""

import subprocess
import sys

import numpy as np

from shbmm._util.io import read_png
from shbmm._util.plotting import DPI, figure_png, new_figure, save_figure


def test_figures_are_made_without_pyplot():
    import matplotlib.pyplot as plt

    n_open = len(plt.get_fignums())
    _fig, axes = new_figure(2, 3, figsize=(3, 2))
    assert axes.shape == (2, 3)
    assert len(plt.get_fignums()) == n_open  # not registered with pyplot: nothing to close


def test_writing_figures_keeps_the_callers_backend(tmp_path):
    # in a fresh interpreter whose user chose the svg backend, write a report figure and a file
    code = f"""
import matplotlib
matplotlib.use("svg")
import pandas as pd
from shbmm._util.plotting import new_figure, save_figure
from shbmm._util.plotting import figure_png, figure_svg
from shbmm.evaluation.report_figures import cmc_figure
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
    from shbmm._util.plotting import figure_svg, new_figure

    fig, ax = new_figure(figsize=(3, 2))
    ax.set_title("frontal → side")
    svg = figure_svg(fig)
    assert b"frontal \xe2\x86\x92 side</text>" in svg  # a <text> element, not glyph paths
    assert figure_svg(fig) == svg  # no timestamp: the same figure, the same bytes
