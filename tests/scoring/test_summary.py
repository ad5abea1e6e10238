"""results.json cells from per-probe rows (shbmm.scoring.summary), recomputed here."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd

from shbmm.scoring.intervals import bootstrap_ci, clustered_ci
from shbmm.scoring.metrics import mcnemar
from shbmm.scoring.summary import summarise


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
