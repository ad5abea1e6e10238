"""results.json cells from per-probe rows (shbmm.scoring.summary), recomputed here."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd

from shbmm.scoring.intervals import bootstrap_ci, clustered_ci
from shbmm.scoring.metrics import mcnemar
from shbmm.scoring.summary import gallery_probes, summarise


def _rows(rng, name, p_right):
    n = 60
    return pd.DataFrame(
        {
            "recognizer": name,
            "split": "s",
            "group": "g",
            "gallery_pose": "frontal",
            "probe": [f"p{i}" for i in range(n)],
            "subject": np.arange(n) % 6,
            "probe_pose": np.where(np.arange(n) < 30, "frontal", "side"),
            "correct": rng.random(n) < p_right,
            "rank": 1,
            "ms_per_probe": 0.5,
        }
    )


def test_cells_are_accuracy_intervals_and_the_paired_test_recomputed():
    rng = np.random.default_rng(1)
    pp = pd.concat(
        [_rows(rng, "beta-nn/euclidean", 0.6), _rows(rng, "beta-nn/cosine", 0.8)], ignore_index=True
    )
    exp = SimpleNamespace(name="t", report={"bootstrap": 200, "seed": 4})
    protocol = SimpleNamespace(cells_rows=("pose",), cells_cols=("pose",))
    feats = SimpleNamespace(
        fit_seconds=np.ones(3),
        image_ids=["a", "b", "c"],
        reasons=[""] * 3,
        converged=np.array([True, False, True]),
        cached=np.zeros(3, bool),
        keys=[],
    )
    doc = summarise(exp, protocol, pp, feats)
    assert doc["skipped"] == [{"image": "b", "reason": ""}]
    for name, rec in doc["recognizers"].items():
        assert [c["probe"]["pose"] for c in rec["cells"]] == ["frontal", "side"]
        for cell in rec["cells"]:
            rows = pp[(pp["recognizer"] == name) & (pp["probe_pose"] == cell["probe"]["pose"])]
            assert cell["accuracy"] == rows["correct"].mean() and cell["n_probes"] == 30
            assert tuple(cell["ci95"]) == bootstrap_ci(rows, n_boot=200, seed=4)
            assert tuple(cell["ci95_wilson"]) == clustered_ci(rows["correct"], rows["subject"])[:2]
    cos = doc["recognizers"]["beta-nn/cosine"]["cells"][0]
    a = pp[(pp["recognizer"] == "beta-nn/euclidean") & (pp["probe_pose"] == "frontal")]
    b = pp[(pp["recognizer"] == "beta-nn/cosine") & (pp["probe_pose"] == "frontal")]
    t = mcnemar(a["correct"].to_numpy(), b["correct"].to_numpy())
    assert cos["mcnemar"]["reference"] == "beta-nn/euclidean"
    assert (cos["mcnemar"]["b"], cos["mcnemar"]["c"]) == (t["b"], t["c"])
    assert "mcnemar" not in doc["recognizers"]["beta-nn/euclidean"]["cells"][0]


def test_probes_that_are_their_splits_gallery_images_are_counted_and_warned(caplog):
    """``exclude_gallery = false``: a probe that is a gallery image of its split matches itself;
    the cells said nothing of it."""
    import logging

    rng = np.random.default_rng(2)
    pp = _rows(rng, "beta-nn/cosine", 0.5)
    gallery = pd.DataFrame({"image_id": ["p0", "p1", "p2", "p40", "x"]})  # p40: a side probe
    split = SimpleNamespace(name="s", gallery=gallery)
    own = gallery_probes(pp, [split])
    assert own.tolist() == [p in ("p0", "p1", "p2", "p40") for p in pp["probe"]]
    assert not gallery_probes(pp, [SimpleNamespace(name="other", gallery=gallery)]).any()
    exp = SimpleNamespace(name="t", report={"bootstrap": 20, "seed": 4})
    protocol = SimpleNamespace(cells_rows=("pose",), cells_cols=("pose",), source="t.toml")
    feats = SimpleNamespace(
        fit_seconds=np.ones(1), image_ids=["a"], reasons=[""], converged=np.array([True])
    )
    with caplog.at_level(logging.WARNING, logger="shbmm"):
        doc = summarise(exp, protocol, pp, feats, [split])
    frontal, side = doc["recognizers"]["beta-nn/cosine"]["cells"]
    assert (frontal["gallery_probes"], side["gallery_probes"]) == (3, 1)
    assert frontal["n_probes"] == side["n_probes"] == 30
    (record,) = caplog.records
    assert record.name.startswith("shbmm.") and record.levelno == logging.WARNING
    assert record.getMessage() == (
        "shbmm: t.toml: probes.exclude_gallery = false: 4 of 60 probe rows are their split's own "
        "gallery images, right at rank 1 by construction (results.json: the cells' gallery_probes)"
    )
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="shbmm"):
        plain = summarise(
            exp, protocol, pp, feats, [SimpleNamespace(name="s", gallery=gallery[4:])]
        )
    assert not caplog.records
    assert all("gallery_probes" not in c for c in plain["recognizers"]["beta-nn/cosine"]["cells"])
