"""Reports for people: Markdown tables and the table files written from a results document."""

import io
import re

import numpy as np
import pandas as pd
import pytest

from shbmm._util.io import read_png
from shbmm.reporting.report import (
    PAPER_TABLE1,
    cell_rows,
    cell_table,
    markdown_table,
    mcnemar_table,
    write_tables,
)
from shbmm.reporting.tables import LATEX_PACKAGES, latex_table


def _rows(md: str) -> list[list[str]]:
    """Cells of each line, split as GitHub-flavoured Markdown does: on '|' not escaped by '\\'."""
    return [
        [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip()[1:-1])]
        for line in md.splitlines()
    ]


def test_markdown_table_has_header_rule_and_one_line_per_row():
    df = pd.DataFrame(
        {"acc": [0.123456, 2.5], "n": [7, 12], "name": ["beta", "delit"]},
        index=pd.Index(["a", "b"], name="rec"),
    )
    rows = _rows(markdown_table(df))
    assert rows[0] == ["rec", "acc", "n", "name"]
    assert all(set(c) == {"-"} for c in rows[1]) and len(rows[1]) == 4
    assert rows[2] == ["a", "0.123", "7", "beta"]  # floats by floatfmt, ints as they are
    assert rows[3] == ["b", "2.500", "12", "delit"]
    assert len(rows) == 4


def test_markdown_table_options():
    df = pd.DataFrame({"x": np.array([0.25, 1.0], dtype=np.float32)})
    assert _rows(markdown_table(df, index=False, floatfmt="{:.1f}")) == [
        ["x"],
        ["---"],
        ["0.2"],
        ["1.0"],
    ]


def test_markdown_table_escapes_pipes():
    rows = _rows(markdown_table(pd.DataFrame({"x|y": ["a|b"]}), index=False))
    assert rows == [["x|y"], ["---"], ["a|b"]], rows


ACC = {  # recognizer -> (gallery pose, probe pose) -> (accuracy, lo, hi, n)
    "beta-nn/cosine": {
        ("frontal", "frontal"): (0.9375, 0.875, 1.0, 16),
        ("frontal", "side"): (0.8125, 0.6875, 0.9375, 16),
    },
    "raw-pixels/correlation": {("frontal", "frontal"): (0.5, 0.25, 0.75, 16)},
}


@pytest.fixture
def results():
    recs = {}
    for name, cells in ACC.items():
        recs[name] = {
            "cells": [
                {
                    "gallery": {"pose": g},
                    "probe": {"pose": p},
                    "accuracy": a,
                    "ci95": [lo, hi],
                    "n_probes": n,
                    "ms_per_probe": 0.1,
                }
                for (g, p), (a, lo, hi, n) in cells.items()
            ],
            "timing": {"fit_ms_per_image": 100.0, "match_ms_per_probe": 0.1},
        }
    recs["beta-nn/cosine"]["cells"][1]["mcnemar"] = {
        "reference": "beta-nn/euclidean",
        "b": 4,
        "c": 1,
        "p_value": 0.375,
        "method": "exact",
    }
    return {
        "schema_version": 1,
        "experiment": "hand<made>",
        "provenance": {
            "shbmm": "0.1.0",
            "git": "abc1234",
            "config_sha256": "0" * 64,
            "machine": "test machine",
            "experiment_file": "eval/x.toml",
        },
        "recognizers": recs,
        "skipped": [{"image": "pie_s000_frontal_f02", "reason": "no convergence"}],
    }


@pytest.fixture
def per_probe():
    rng = np.random.default_rng(1)
    rows = []
    for rec in ACC:
        for i in range(16):
            rank = int(rng.integers(1, 6))
            g, p = ("frontal", "frontal") if i < 8 or rec.startswith("raw") else ("frontal", "side")
            rows.append(
                {
                    "recognizer": rec,
                    "probe_illumination": f"f{i % 4:02d}",
                    "gallery_pose": g,
                    "probe_pose": p,
                    "subject": f"s{i % 4}",
                    "probe_kind": "single",
                    "rank": rank,
                    "correct": rank == 1,
                }
            )
    return pd.DataFrame(rows)


CELL = re.compile(r"^(\d+\.\d{2}) \[(\d+\.\d), (\d+\.\d)\](?: \((\d+(?:\.\d+)?)\)( [↑↓])?)?$")


def _parse(table: pd.DataFrame) -> dict:
    """recognizer -> column -> (ours, lo, hi, paper or None), all per cent."""
    out = {}
    for rec, row in table.iterrows():
        for col, txt in row.items():
            if txt == "–":
                continue
            m = CELL.match(txt)
            assert m, txt
            ours, lo, hi, ref, mark = m.groups()
            if ref is not None:  # the mark says where the paper lies against our interval
                want = " ↑" if float(ref) < float(lo) else " ↓" if float(ref) > float(hi) else None
                assert mark == want, txt
            out.setdefault(rec, {})[col] = (
                float(ours),
                float(lo),
                float(hi),
                None if ref is None else float(ref),
            )
    return out


def _expected(paper: bool) -> dict:
    out = {}
    for rec, cells in ACC.items():
        base = rec.split("/")[0]
        for (g, p), (a, lo, hi, _) in cells.items():
            ref = PAPER_TABLE1.get(base, {}).get((g, p)) if paper else None
            out.setdefault(rec, {})[f"{g} → {p}"] = (100 * a, 100 * lo, 100 * hi, ref)
    return out


def _close(got: dict, expected: dict):
    assert got.keys() == expected.keys()
    for rec in expected:
        assert got[rec].keys() == expected[rec].keys(), rec
        for col, (a, lo, hi, ref) in expected[rec].items():
            g = got[rec][col]
            assert g[0] == pytest.approx(a, abs=0.005), (rec, col)
            assert g[1:3] == pytest.approx((lo, hi), abs=0.05), (rec, col)
            assert g[3] == ref, (rec, col)


@pytest.mark.parametrize("paper", [False, True])
def test_cell_table_shows_accuracy_in_per_cent_with_the_paper(results, paper):
    table = cell_table(results, paper=PAPER_TABLE1 if paper else None)
    assert list(table.index) == list(ACC)
    _close(_parse(table), _expected(paper))
    assert table.loc["raw-pixels/correlation", "frontal → side"] == "–"  # no such cell


def test_mcnemar_table_lists_only_tested_cells(results):
    table = mcnemar_table(results)
    assert list(table.index) == ["beta-nn/cosine"]
    assert table.loc["beta-nn/cosine", "frontal → side"] == "0.375 (4/1)"
    del results["recognizers"]["beta-nn/cosine"]["cells"][1]["mcnemar"]
    assert mcnemar_table(results).empty


@pytest.mark.slow
def test_write_tables_writes_every_file_with_the_input_numbers(results, per_probe, tmp_path):
    paths = write_tables(results, per_probe, tmp_path / "out", stem="hand", paper=PAPER_TABLE1)
    names = {
        "hand.md",
        "hand.csv",
        "hand_cells.csv",
        "hand.tex",
        "cmc.png",
        "per_illumination.png",
        "cmc.svg",
        "per_illumination.svg",
        "speed_accuracy.png",
        "speed_accuracy.svg",
        "report.html",
    }  # no ROC / DET: no verification metrics
    assert {p.name for p in paths.values()} == names
    assert {p.name for p in (tmp_path / "out").iterdir()} == names  # no temporary files left
    csv = pd.read_csv(paths["csv"], index_col=0, keep_default_na=False)
    _close(_parse(csv), _expected(True))
    md = paths["md"].read_text()
    body = [ln for ln in md.splitlines() if ln.startswith("| beta-nn/cosine")]
    assert len(body) == 2  # the accuracy table and the McNemar table
    assert "93.75 [87.5, 100.0] (96.5)" in body[0] and "0.375 (4/1)" in body[1]
    tex = paths["tex"].read_text()
    assert r"\begin{tabular}{lcc}" in tex and r"frontal\\{}$\to$ side" in tex
    assert r"93.75\\{}[87.5, 100.0]\\{}(96.5)" in tex  # stacked: a third as wide
    html = paths["html"].read_text()
    assert "hand&lt;made&gt;" in html and "<made>" not in html  # names are escaped
    assert "Skipped images: 1" in html and "eval/x.toml" in html
    for name in ("cmc", "illumination"):
        img = read_png(paths[name])
        assert img.shape[0] > 200 and np.ptp(img) > 100, name


def test_latex_escapes_every_special_character():
    from shbmm.reporting.tables import latex_escape

    assert latex_escape("a_b & 5% $x$ #1 {y} ~ ^ \\ → –") == (
        r"a\_b \& 5\% \$x\$ \#1 \{y\} \textasciitilde{} \textasciicircum{} \textbackslash{} "
        r"$\to$ --"
    )


def test_report_html_headings_tables_and_marks(tiny_run):
    import html as html_lib
    from html.parser import HTMLParser

    class Outline(HTMLParser):
        def __init__(self):
            super().__init__()
            self.h2, self.tables, self.imgs, self.classes, self._in = [], 0, [], [], False

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            self._in = tag == "h2"
            self.tables += tag == "table"
            self.imgs += [a.get("src", "")] if tag == "img" else []
            self.classes += [a["class"]] if tag == "td" and "class" in a else []

        def handle_data(self, data):
            if self._in:
                self.h2.append(data)
                self._in = False

    page = (tiny_run[0] / "report.html").read_text()
    o = Outline()
    o.feed(page)
    assert o.h2 == [
        "Rank-1 identification accuracy",
        "Published: Zhang, Wang & Samaras 2005, Table 1: rank-1 accuracy (%) on CMU-PIE",
        "McNemar's paired test against Euclidean distance",
        "Verification from the saved scores",
        "Cumulative match characteristic",
        "Accuracy per probe light",
        "Speed against accuracy",
    ]
    assert o.tables == 4 and len(o.imgs) == 5
    assert all(s.startswith("data:image/png;base64,") for s in o.imgs)
    assert "(published) with ↑ beyond it, ↓ short of it" in html_lib.unescape(page)
    assert "brackets" not in page
    # every marked cell is marked by its numbers
    table = cell_table(tiny_run[1], paper="table1")
    marks = [
        ("beyond" if "↑" in v else "short")
        for v in table.to_numpy().ravel()
        if "↑" in v or "↓" in v
    ]
    assert o.classes == marks


def test_the_figure_worker_writes_the_bytes_of_the_figures_drawn_here(tiny_run, tmp_path, caplog):
    import logging

    from shbmm._util import figworker
    from shbmm._util.plotting import figure_png, figure_svg
    from shbmm.reporting import figures as rf

    results, per_probe = tiny_run[1], pd.read_csv(tiny_run[0] / "per_probe.csv")
    figworker.start_worker()
    assert figworker._WORKER.ready(60.0)  # warm: it takes its share (ROC and DET, from the back)
    one = write_tables(results, per_probe, tmp_path / "one", stem="t", paper="table1", workers=1)
    with caplog.at_level(logging.DEBUG, logger="shbmm._util.plotting"):
        two = write_tables(
            results, per_probe, tmp_path / "two", stem="t", paper="table1", workers=2
        )
    assert "in the worker" in caplog.text and ", here" in caplog.text
    names = sorted(p.name for p in (tmp_path / "one").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "two").iterdir())
    assert {"roc.png", "det.svg", "cmc.svg", "report.html"} <= set(names)
    for name in names:
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
    # and frozen ticks change nothing: the figures as their functions make them, drawn plainly
    for key, fig in {
        "cmc": rf.cmc_figure(results, per_probe),
        "roc": rf.roc_figure(results),
        "det": rf.det_figure(results),
        "illumination": rf.illumination_figure(results, per_probe),
    }.items():
        assert one[key].read_bytes() == figure_png(fig), key
        assert one[f"{key}_svg"].read_bytes() == figure_svg(fig), key
    assert two.keys() == one.keys()


def test_write_tables_refuses_a_bad_number_of_workers(results, per_probe, tmp_path):
    from shbmm._util.validation import ConfigError

    with pytest.raises(ConfigError, match=r"^workers: expected an integer >= 1 or None, got 0$"):
        write_tables(results, per_probe, tmp_path / "out", stem="hand", workers=0)
    assert not (tmp_path / "out").exists()  # checked before anything is written


@pytest.mark.slow
def test_a_worker_started_ahead_is_warm_for_the_report(results, per_probe, tmp_path, caplog):
    import logging

    from shbmm._util import figworker
    from shbmm.reporting.report import start_figure_worker

    figworker.stop_worker()
    start_figure_worker()  # returns at once
    worker = figworker._WORKER
    assert worker.alive() and worker.ready(60.0)
    with caplog.at_level(logging.DEBUG, logger="shbmm._util.plotting"):
        paths = write_tables(results, per_probe, tmp_path, stem="hand", workers=2)
    assert figworker._WORKER is worker and "in the worker" in caplog.text  # it was used
    assert paths["speed_svg"].read_bytes().startswith(b"<?xml")


def test_cell_rows_are_the_numbers_of_results_json(results):
    """Issue 28 §5: the display CSV's cells are strings; <name>_cells.csv holds the numbers."""
    results["recognizers"]["beta-nn/cosine"]["cells"][0]["ci95_wilson"] = [0.7, 0.99]
    rows = cell_rows(results, paper=PAPER_TABLE1)
    assert list(rows.columns) == [
        "recognizer",
        "gallery_pose",
        "probe_pose",
        "accuracy",
        "ci95_low",
        "ci95_high",
        "wilson_low",
        "wilson_high",
        "n_probes",
        "paper",
        "mark",
    ]
    back = pd.read_csv(io.StringIO(rows.to_csv(index=False)), keep_default_na=False, na_values=[""])
    assert len(back) == sum(len(c) for c in ACC.values())
    for r in back.itertuples():
        c = next(
            c
            for c in results["recognizers"][r.recognizer]["cells"]
            if (c["gallery"]["pose"], c["probe"]["pose"]) == (r.gallery_pose, r.probe_pose)
        )
        assert (r.accuracy, r.ci95_low, r.ci95_high) == (c["accuracy"], *c["ci95"])
        assert r.n_probes == c["n_probes"]
        if "ci95_wilson" in c:
            assert (r.wilson_low, r.wilson_high) == tuple(c["ci95_wilson"])
        else:
            assert np.isnan(r.wilson_low) and np.isnan(r.wilson_high)
    for col in ("accuracy", "ci95_low", "ci95_high", "wilson_low", "wilson_high", "paper"):
        assert back[col].dtype == float, col
    beta = back[back.recognizer == "beta-nn/cosine"].set_index("probe_pose")
    assert beta.loc["frontal", "paper"] == 0.965 and beta.loc["frontal", "mark"] == "inside"
    assert beta.loc["side", "paper"] == 0.9458 and beta.loc["side", "mark"] == "short"
    raw = back[back.recognizer == "raw-pixels/correlation"]
    assert raw["paper"].isna().all() and (raw["mark"].fillna("") == "").all()  # no paper: empty


def test_cell_rows_mark_as_the_display_table(results):
    table = _parse(cell_table(results, paper=PAPER_TABLE1))
    arrow = {"beyond": " ↑", "short": " ↓", "inside": ""}
    for r in cell_rows(results, paper=PAPER_TABLE1).itertuples():
        shown = cell_table(results, paper=PAPER_TABLE1).loc[
            r.recognizer, f"{r.gallery_pose} → {r.probe_pose}"
        ]
        assert shown.endswith(")" + arrow[r.mark]) if r.mark else "(" not in shown, shown
        assert table[r.recognizer][f"{r.gallery_pose} → {r.probe_pose}"][0] == pytest.approx(
            100 * r.accuracy, abs=0.005
        )


def test_write_tables_writes_a_latex_float_and_the_numeric_csv(
    results, per_probe, tmp_path, monkeypatch
):
    """Issue 28 §5: the .tex was a bare tabular with \\hline, no caption, 845 pt too wide."""
    import shbmm.reporting.report as report

    monkeypatch.setattr(report, "draw_figures", lambda figs, **kw: {})  # the tables only
    results["experiment"] = "hand_made"
    paths = write_tables(
        results,
        per_probe,
        tmp_path,
        stem="hand",
        paper=PAPER_TABLE1,
        description="Zhang et al. 2005 & 100% of #1",
        bootstrap=10,
        workers=1,
    )
    tex = paths["tex"].read_text()
    assert tex.startswith("% hand.tex: written by shbmm; regenerate with `shbmm run eval/x.toml`")
    assert r"% needs \usepackage{booktabs,graphicx}" in tex
    for bit in (r"\begin{table}", r"\toprule", r"\midrule", r"\bottomrule", r"\end{table}"):
        assert tex.count(bit) >= 1, bit
    assert r"\hline" not in tex and r"\resizebox{" in tex and r"\label{tab:hand}" in tex
    caption = re.search(r"\\caption\{(.*)\}\n", tex).group(1)
    assert caption.startswith(r"Zhang et al. 2005 \& 100\% of \#1: rank-1 accuracy (\%)")
    assert r"$\downarrow$" in caption and "↓" not in tex  # escaped with latex_escape
    back = pd.read_csv(paths["cells"])
    assert back["accuracy"].tolist() == [
        c["accuracy"] for r in results["recognizers"].values() for c in r["cells"]
    ]
    assert paths["cells"].name == "hand_cells.csv"
    display = pd.read_csv(paths["csv"], index_col=0, keep_default_na=False)  # as before
    _close(_parse(display), _expected(True))
    no_description = write_tables(
        results, per_probe, tmp_path / "b", stem="hand", bootstrap=10, workers=1
    )
    assert r"\caption{hand\_made: rank-1 accuracy" in no_description["tex"].read_text()


# LaTeX tables (shbmm.reporting.tables): a captioned, labelled booktabs float that fits
# the page, every cell escaped


def _tex_df(n: int = 2) -> pd.DataFrame:
    cols = {f"c_{i} → p{i}": ["1.0 [0.5, 2.0] (3) ↓", "–"] for i in range(n)}
    return pd.DataFrame(cols, index=["a_b & 5%", "z"]).rename_axis("recognizer")


def test_latex_table_is_a_captioned_labelled_booktabs_float():
    tex = latex_table(_tex_df(), caption="What #1 & 50% mean", label="tab:t1", comment="one\ntwo")
    lines = tex.splitlines()
    assert lines[:3] == ["% one", "% two", f"% needs {LATEX_PACKAGES} in the preamble"]
    assert LATEX_PACKAGES == r"\usepackage{booktabs,graphicx}"
    assert lines[3] == r"\begin{table}[htbp]" and lines[-1] == r"\end{table}"
    assert r"\caption{What \#1 \& 50\% mean}" in lines and r"\label{tab:t1}" in lines
    for rule in (r"\toprule", r"\midrule", r"\bottomrule"):
        assert lines.count(rule) == 1, rule
    assert r"\hline" not in tex
    assert r"\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{%" in lines
    assert r"\begin{tabular}{lcc}" in lines
    assert (
        r"a\_b \& 5\% & 1.0 [0.5, 2.0] (3) $\downarrow$ & 1.0 [0.5, 2.0] (3) $\downarrow$ \\"
        in lines
    )
    assert (
        r"z & -- & -- \\" in lines
        and "recognizer & c\\_0 $\\to$ p0 & c\\_1 $\\to$ p1 \\\\" in lines
    )
    assert tex.endswith("\\end{table}\n")


def test_latex_table_stacks_cells_and_splits_wide_tables():
    tex = latex_table(
        _tex_df(9), caption="c", label="tab:wide", lines=lambda t: t.split(" ", 1), max_columns=4
    )
    assert tex.count(r"\begin{table}") == 1 and tex.count(r"\caption{") == 1
    assert tex.count(r"\toprule") == 3 and tex.count(r"\resizebox{") == 3  # 9 = 3 + 3 + 3
    assert tex.count(r"\begin{tabular}{lccc}") == 3 and tex.count(r"\par\medskip") == 2
    # a line starting with '[' after '\\' would be the row skip's argument: '{}' between
    assert r"\begin{tabular}[t]{@{}c@{}}1.0\\{}[0.5, 2.0] (3) $\downarrow$\end{tabular}" in tex
    assert tex.count(r"\addlinespace") == 3  # between the two rows of each part
    assert tex.count("recognizer &") == 3  # each part repeats the index


@pytest.mark.parametrize("label", ["tab:a b", "tab:{x}", "", "tab:a\\b"])
def test_latex_table_refuses_a_label_latex_would_misread(label):
    with pytest.raises(ValueError, match="label"):
        latex_table(_tex_df(), caption="c", label=label)
