"""Confidence intervals (shbmm.scoring.intervals); their conventions are tested through
shbmm.scoring.metrics, which re-exports them (tests/scoring/test_metrics.py)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from shbmm.scoring.intervals import bootstrap_ci, bootstrap_cis


def test_bootstrap_cis_are_each_cells_bootstrap_ci_bit_for_bit():
    rng = np.random.default_rng(4)
    cells = []
    for s, p in [(30, 400), (30, 120), (10, 60), (7, 7), (30, 30)]:
        subj = rng.integers(0, s, p)
        subj[:s] = np.arange(s)  # every subject present: S = s
        cells.append(pd.DataFrame({"subject": subj, "correct": rng.random(p) < 0.8}))
    got = bootstrap_cis(
        [(c["correct"].to_numpy(), c["subject"].to_numpy()) for c in cells], n_boot=500, seed=3
    )
    want = [bootstrap_ci(c, n_boot=500, seed=3) for c in cells]
    assert got.tolist() == [list(w) for w in want]  # exact: the same draws, integer sums
    assert len({tuple(g) for g in got}) > 1


def test_bootstrap_cis_validates_like_bootstrap_ci():
    with pytest.raises(ValueError, match=r"^n_boot: "):
        bootstrap_cis([([1, 0], [0, 1])], n_boot=0)
    with pytest.raises(ValueError, match=r"^level: "):
        bootstrap_cis([([1, 0], [0, 1])], level=1.0)
