"""The model-order table and figures from a made-up sweep table: the files hold the table's
numbers, each recognizer's choice is :func:`choose`'s, the figures plot the table."""

from __future__ import annotations

import tempfile

import numpy as np
import pandas as pd
import pytest

from shbmm.studies.modelorder import choose
from shbmm.studies.modelorder_report import (
    auto_note,
    model_order_figures,
    model_order_points,
    speed_accuracy,
    write_model_order,
)

#: (axis, value, default, setting, parameters, fit ms) x accuracy of two recognizers
_SETTINGS = [
    ("order", 0, False, "order 0, beta 9, alpha 9, mesh 41", 1000, 5.0, 0.40, 0.60),
    ("order", 2, True, "order 2, beta 9, alpha 9, mesh 41", 9000, 9.0, 0.90, 0.95),
    ("n_beta", 3, False, "order 2, beta 3, alpha 9, mesh 41", 4000, 7.0, 0.895, 0.90),
    ("n_beta", 9, True, "order 2, beta 9, alpha 9, mesh 41", 9000, 9.0, 0.90, 0.95),
]


def _table() -> pd.DataFrame:
    rows = []
    for axis, value, default, setting, params, ms, *accs in _SETTINGS:
        for name, acc in zip(("beta-nn/cosine", "delit-nn/correlation"), accs, strict=True):
            rows.append(
                {
                    "axis": axis,
                    "value": value,
                    "default": default,
                    "setting": setting,
                    "parameters": params,
                    "megabytes": 4e-6 * params,
                    "recognizer": name,
                    "accuracy": acc,
                    "ci_low": acc - 0.05,
                    "ci_high": min(acc + 0.05, 1),
                    "n_probes": 30,
                    "fit_ms_per_image": ms,
                    "ms_per_probe": 0.1,
                    "converged": 1.0,
                }
            )
    return pd.DataFrame(rows)


@pytest.mark.slow
def test_write_model_order_holds_the_table_and_the_choices(tmp_path):
    table = _table()
    paths = write_model_order(table, tmp_path, command="shbmm model-order s.toml --out x")
    back = pd.read_csv(paths["csv"])
    pd.testing.assert_frame_equal(back, table, check_dtype=False)
    md = paths["md"].read_text()
    # beta: best 0.90, beta 3 (0.895) is within 1 point and smaller; delit: beta 3 loses 5
    assert choose(table, recognizer="beta-nn/cosine", tolerance=0.01)["value"] == 3
    assert choose(table, recognizer="delit-nn/correlation", tolerance=0.01)["value"] == 2
    assert "| beta-nn/cosine | order 2, beta 3, alpha 9, mesh 41 | 4,000 | 89.50 |" in md
    assert "| delit-nn/correlation | order 2, beta 9, alpha 9, mesh 41 | 9,000 | 95.00 |" in md
    assert "| order | 2 (default) |" in md and "Regenerate with `shbmm model-order" in md
    for key in ("accuracy", "time", "accuracy_svg", "time_svg"):
        assert paths[key].stat().st_size > 1000
    assert paths["accuracy"].read_bytes()[:4] == b"\x89PNG"


def test_the_figures_plot_the_table():
    table = _table()
    acc, time = model_order_figures(table)
    assert len(acc.axes) == 2 and len(time.axes) == 2  # one panel per axis
    order = acc.axes[0]
    bars = next(c for c in order.containers if c.get_label() == "beta-nn/cosine")
    x, y = bars.lines[0].get_data()
    assert np.allclose(x, [0.001, 0.009]) and np.allclose(y, [40.0, 90.0])
    fit = next(ln for ln in time.axes[1].get_lines() if ln.get_label() == "fit: ms per image")
    assert np.allclose(fit.get_xdata(), [0.004, 0.009]) and list(fit.get_ydata()) == [7.0, 9.0]
    assert [t.get_text() for t in order.texts] == ["0", "2"]  # each setting's value


def test_auto_note_states_the_choice_and_its_margin():
    choice = {
        **choose(_table(), recognizer="beta-nn/cosine", tolerance=0.01),
        "sweep": "eval/model_order.toml",
        "held_out_subjects": [100, 101, 111],
    }
    text = auto_note(choice)
    assert "order 2, beta 3" in text and "4,000 parameters" in text and "89.50 %" in text
    assert "0.50 points below the best" in text and "100–111" in text
    assert "the default model: 9,000 parameters, 90.00 %" in text


def test_write_model_order_refuses_a_file_as_folder(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(ValueError, match="out"):
        write_model_order(_table(), tmp_path / "f")


def test_the_mesh_axis_is_reported_but_never_chosen():
    """A coarser mesh renders coarser synthetic faces too: its accuracy is another scene's, so
    even the smallest and best mesh setting is not auto's choice (it stays in the table)."""
    table = _table()
    mesh = table[table["setting"].str.startswith("order 0")].assign(
        axis="resolution",
        value=21,
        setting="order 2, beta 9, alpha 9, mesh 21",
        parameters=10,
        accuracy=0.99,
    )
    both = pd.concat([table, mesh], ignore_index=True)
    c = choose(both, recognizer="beta-nn/cosine", tolerance=0.01)
    assert c["setting"] == "order 2, beta 3, alpha 9, mesh 41" and c["best"]["accuracy"] == 0.90
    everything = choose(
        both, recognizer="beta-nn/cosine", tolerance=0.01, axes=("order", "n_beta", "resolution")
    )
    assert everything["setting"].endswith("mesh 21")
    with pytest.raises(ValueError, match=r"axes: the sweep has no setting of \['n_alpha'\]"):
        choose(both, recognizer="beta-nn/cosine", tolerance=0.01, axes=("n_alpha",))


def test_the_speed_accuracy_points_are_one_per_recognizer_and_setting():
    """Time per probe is the fit's per image plus the matching's per probe; the base, listed on
    every axis, is one point."""
    points = model_order_points(_table()).sort_values("recognizer", kind="stable")
    assert list(points["label"]) == ["order 0", "default", "β 3"] * 2
    assert list(points["recognizer"]) == ["beta-nn/cosine"] * 3 + ["delit-nn/correlation"] * 3
    np.testing.assert_allclose(points["ms_per_probe"], [5.1, 9.1, 7.1] * 2)
    np.testing.assert_allclose(points["accuracy"], [0.40, 0.90, 0.895, 0.60, 0.95, 0.90])
    np.testing.assert_allclose(points["hi"] - points["accuracy"], [0.05] * 4 + [0.05, 0.05])


@pytest.mark.slow
def test_the_speed_accuracy_chart_draws_every_point_the_front_and_the_legend(tmp_path):
    fig = speed_accuracy(_table())
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    xs = sorted(
        (round(c.lines[0].get_xdata()[0], 6), round(c.lines[0].get_ydata()[0], 6))
        for c in ax.containers
    )
    assert xs == sorted(
        zip([5.1, 9.1, 7.1] * 2, [0.40, 0.90, 0.895, 0.60, 0.95, 0.90], strict=True)
    )
    # the front by hand: fastest (5.1 ms, delit order 0, 0.60), then 7.1 ms (0.90), 9.1 (0.95)
    step = next(ln for ln in ax.get_lines() if ln.get_drawstyle() == "steps-post")
    np.testing.assert_allclose(step.get_xdata()[:3], [5.1, 7.1, 9.1])
    np.testing.assert_allclose(step.get_ydata()[:3], [0.60, 0.90, 0.95])
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "beta-nn/cosine",
        "delit-nn/correlation",
    ]
    fewer = _table().assign(
        n_probes=lambda t: np.where(t["recognizer"] == "beta-nn/cosine", 30, 12)
    )
    legend = [t.get_text() for t in speed_accuracy(fewer).axes[0].get_legend().get_texts()]
    assert legend == ["beta-nn/cosine", "delit-nn/correlation (12 probes)"]
    paths = write_model_order(_table(), tmp_path)
    assert paths["speed_accuracy"].read_bytes()[:4] == b"\x89PNG"
    assert paths["speed_accuracy_svg"].stat().st_size > 1000


@pytest.mark.slow
def test_the_report_says_when_the_mesh_competes():
    """With every setting's faces on one mesh the mesh axis is among auto's, and the report
    says so; without the column (or with several scene meshes) it is not."""
    mesh = _table()[lambda t: t["setting"].str.startswith("order 0")].assign(
        axis="resolution",
        value=21,
        setting="order 2, beta 9, alpha 9, mesh 21",
        parameters=10,
        accuracy=0.99,
        ci_low=0.95,
        ci_high=1.0,
    )
    both = pd.concat([_table(), mesh], ignore_index=True)
    with tempfile.TemporaryDirectory() as tmp:
        md = write_model_order(both.assign(scene_mesh=41), tmp)["md"].read_text()
        assert (
            "among the settings of order, n_beta, n_alpha, resolution (every setting's "
            "faces rendered on the 41-column mesh" in md
        )
        assert "| beta-nn/cosine | order 2, beta 9, alpha 9, mesh 21 | 10 |" in md
        md = write_model_order(both, tmp)["md"].read_text()
        assert "among the settings of order, n_beta, n_alpha (the mesh axis renders" in md


@pytest.mark.slow
def test_a_sweep_of_the_image_alone_reports_that_there_is_nothing_to_choose(tmp_path):
    image = _table()[lambda t: t["axis"] == "n_beta"].assign(axis="image", value=[32, 32, 128, 128])
    md = write_model_order(image, tmp_path)["md"].read_text()
    assert "(the sweep has no setting of these axes: nothing to choose)" in md
    assert (tmp_path / "model_order_speed_accuracy.png").is_file()


def test_the_image_panel_plots_against_the_image_side():
    """The image axis keeps the model: its panel's x is the side in pixels, not the size."""
    image = _table()[lambda t: t["axis"] == "n_beta"].assign(axis="image", value=[32, 32, 128, 128])
    acc, time = model_order_figures(pd.concat([_table(), image], ignore_index=True))
    panel = acc.axes[2]
    assert panel.get_title() == "image" and panel.get_xlabel() == "image side (pixels)"
    bars = next(c for c in panel.containers if c.get_label() == "beta-nn/cosine")
    assert list(bars.lines[0].get_xdata()) == [32.0, 128.0]
    fit = next(ln for ln in time.axes[2].get_lines() if ln.get_label() == "fit: ms per image")
    assert list(fit.get_xdata()) == [32.0, 128.0]
