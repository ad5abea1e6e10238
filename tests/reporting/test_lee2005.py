"""The Yale-B table in the layout of Lee, Ho & Kriegman 2005 (Table 2), recomputed from the
run's per-probe rows."""

from __future__ import annotations

import pandas as pd
import pytest

from shbmm._util.validation import ConfigError
from shbmm.reporting.lee2005 import LEE_GROUPS, LEE_ROWS, lee_error_table
from shbmm.reporting.report import LEE2005_TABLE2


def test_the_published_total_pools_the_subsets_by_their_probes():
    """Lee et al.'s total is over the 450 probes of subsets 1-4 (7 + 12, 12, 14 lights × 10)."""
    for method, (s12, s3, s4, total) in LEE2005_TABLE2.items():
        assert (190 * s12 + 120 * s3 + 140 * s4) / 450 == pytest.approx(total, abs=0.1), method


def test_the_written_table_is_the_error_rate_of_per_probe_csv(tiny_yale_run):
    folder = tiny_yale_run[0]
    per_probe = pd.read_csv(folder / "per_probe.csv")
    table = pd.read_csv(folder / "tinyyale_lee2005.csv", index_col="recognizer")
    assert list(table.index) == list(dict.fromkeys(per_probe["recognizer"]))
    for name, g in per_probe.groupby("recognizer"):
        for group, subsets in LEE_GROUPS.items():
            sel = g[g["probe_subset"].isin(subsets)]
            assert table.loc[name, f"{group} probes"] == len(sel)
            expect = 100.0 * (1 - sel["correct"].mean())
            assert table.loc[name, f"{group} error %"] == pytest.approx(expect)
        method = LEE_ROWS.get(name.partition("/")[0])
        pub = table.loc[name, [f"{g} published %" for g in LEE_GROUPS]].to_numpy(float)
        if method is None:
            assert pd.isna(pub).all()
        else:
            assert pub.tolist() == pytest.approx(list(LEE2005_TABLE2[method]))
    md = (folder / "tinyyale_lee2005.md").read_text()
    assert "| raw-pixels/correlation |" in md and "(73.6)" in md
    assert "Error rate (%) by subset" in (folder / "report.html").read_text()


def test_ties_count_as_errors_and_subset_5_is_left_out():
    rows = pd.DataFrame(
        {
            "recognizer": ["a/cosine"] * 6,
            "probe_subset": [1, 2, 3, 4, 4, 5],
            "correct": [True, False, True, True, False, False],
        }
    )
    t = lee_error_table(rows)
    assert t.loc["a/cosine", "subsets 1 & 2 error %"] == 50.0
    assert t.loc["a/cosine", "subset 3 error %"] == 0.0
    assert t.loc["a/cosine", "subset 4 error %"] == 50.0
    assert t.loc["a/cosine", "total error %"] == 40.0
    assert t.loc["a/cosine", "total probes"] == 5


def test_rows_without_subsets_are_refused():
    rows = pd.DataFrame({"recognizer": ["a/cosine"], "correct": [True]})
    with pytest.raises(ConfigError, match=r"^per_probe: no column 'probe_subset'"):
        lee_error_table(rows)
