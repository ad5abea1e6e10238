"""``shbmm bench compare``: two checkouts' runs of one experiment, side by side
(shbmm.diagnostics.compare)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import tiny_experiment, tiny_protocol

from shbmm.diagnostics.compare import compare_runs, run_order, same_cells

ROOT = Path(__file__).resolve().parents[2]

#: The tiny scene (conftest) in the frontal pose under three flashes, no combined lights.
PROTOCOL = tiny_protocol(
    name="cmp", poses=["frontal"], illuminations=["f01", "f05", "f08"], multilight=None
)

EXPERIMENT = tiny_experiment(
    name="cmp",
    protocol="proto/cmp.toml",
    recognizers=["beta-nn/cosine", "raw-pixels/correlation"],
    paper=None,
    bootstrap=50,
)


def _files(tmp_path):
    (tmp_path / "proto").mkdir()
    (tmp_path / "proto" / "cmp.toml").write_text(PROTOCOL)
    exp = tmp_path / "exp.toml"
    exp.write_text(EXPERIMENT)
    return exp


@pytest.mark.slow
def test_a_rerun_after_an_edit_on_both_sides_gives_the_same_cells(tmp_path):
    """The same code on both sides (a checkout folder as ``against``): the edited experiment
    (its protocol path relative to the original) runs on each, from a filled cache."""
    exp = _files(tmp_path)
    res = compare_runs(
        exp, str(ROOT), repeats=1, edit=("beta-nn/cosine", "beta-nn/euclidean"), root=ROOT
    )
    assert res["cells"] == (2, 2)  # two recognizers, one frontal -> frontal cell each
    for side in ("against", "this"):
        assert len(res[side]["wall_s"]) == 1 and res[side]["median_s"] > 0
        assert res[side]["median_peak_mb"] > 50  # a Python process with numpy
    assert res["ratio"] == pytest.approx(res["against"]["median_s"] / res["this"]["median_s"])
    assert "beta-nn/euclidean" in res["mode"]
    assert res["this"]["first_s"] > 0 and res["against"]["first_peak_mb"] > 50
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp.toml", "proto"]  # nothing left


def test_same_cells_counts_equal_accuracy_and_probes():
    cell = {
        "gallery": {"pose": "frontal"},
        "probe": {"pose": "side"},
        "accuracy": 0.5,
        "n_probes": 4,
    }
    a = {"recognizers": {"x": {"cells": [cell]}, "only-a": {"cells": [cell]}}}
    b = {"recognizers": {"x": {"cells": [{**cell, "accuracy": 0.75}]}}}
    assert same_cells(a, a) == (2, 2) and same_cells(a, b) == (0, 1)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"against": "no-such-revision-xyz"}, "against: git rev-parse"),
        (
            {"against": ".", "edit": ("not in the file", "x")},
            "edit: 'not in the file' does not occur",
        ),
        ({"against": ".", "edit": ("beta-nn", "x"), "cold": True}, "edit: a rerun after an edit"),
        ({"against": ".", "repeats": 0}, "repeats: "),
    ],
)
def test_bad_arguments_are_one_clear_line(kwargs, message, tmp_path):
    exp = _files(tmp_path)
    with pytest.raises(ValueError, match=message.replace("(", r"\(")) as info:
        compare_runs(exp, root=ROOT, **kwargs)
    assert "\n" not in str(info.value)


def test_the_cli_refuses_a_bad_edit_in_one_line(tmp_path, capsys):
    from shbmm.cli import main

    exp = _files(tmp_path)
    assert main(["bench", "compare", str(exp), "--against", ".", "--edit", "novalue"]) != 0
    assert "--edit: expected 'OLD=NEW'" in capsys.readouterr().err


def test_rounds_alternate_which_side_runs_first():
    assert run_order(1) == [(0, "against"), (0, "this")]
    order = run_order(4)
    assert [k for _, k in order] == ["against", "this", "this", "against"] * 2
    assert [r for r, _ in order] == [0, 0, 1, 1, 2, 2, 3, 3]
    firsts = [k for i, (_, k) in enumerate(order) if i % 2 == 0]
    assert firsts.count("against") == firsts.count("this") == 2
