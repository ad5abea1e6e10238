"""Export to bob.bio.base: rank-1 rates recomputed from the score files alone, by bob.measure's
rule (a probe is right when no negative score is >= its best positive), equal results.json."""

import csv
import json
import re
from collections import defaultdict

import numpy as np
import pytest

from shbmm.cli import main
from shbmm.reporting.bob import cell_name, export_bob


def _rank1_four_column(path) -> tuple[int, int]:
    """(right, probes) from a four-column file: claimed_id real_id test_label score."""
    pos, neg = defaultdict(list), defaultdict(list)
    for line in path.read_text().splitlines():
        claimed, real, label, score = line.split(" ")
        (pos if claimed == real else neg)[label].append(float(score))
    labels = set(pos) | set(neg)
    right = sum(1 for k in labels if k in pos and not np.any(np.array(neg[k]) >= max(pos[k])))
    return right, len(labels)


def _rank1_csv(path) -> tuple[int, int]:
    """The same from bob's CSV score format, by the columns bob.bio.base's loader reads."""
    pos, neg = defaultdict(list), defaultdict(list)
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            same = row["bio_ref_subject_id"] == row["probe_subject_id"]
            (pos if same else neg)[row["probe_key"]].append(float(row["score"]))
    labels = set(pos) | set(neg)
    right = sum(1 for k in labels if k in pos and not any(s >= max(pos[k]) for s in neg[k]))
    return right, len(labels)


@pytest.fixture(scope="module")
def exported(tiny_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("bob")
    return out, export_bob(tiny_run[0], out), tiny_run[1]


def test_rank1_from_the_score_files_alone_equals_results_json(exported):
    out, info, res = exported
    n = 0
    for name, rec in res["recognizers"].items():
        for cell in rec["cells"]:
            stem = out / "scores" / name / cell_name(cell["gallery"], cell["probe"])
            for count in (
                _rank1_four_column(stem.with_suffix(".txt")),
                _rank1_csv(stem.with_suffix(".csv")),
            ):
                right, probes = count
                assert probes == cell["n_probes"]
                assert right / probes == cell["accuracy"], (name, cell["gallery"], cell["probe"])
            n += 1
    assert n == len(info["scores"]) == 4 + 4 + 2 + 4  # 2 x 2 poses; delit-nn: diagonal only


def test_protocol_files_are_bobs_csv_database_layout(exported):
    out, _, _ = exported
    dev = out / "tiny" / "frontal-to-side" / "dev"
    with open(dev / "for_enrolling.csv", newline="") as fh:
        enrol = list(csv.DictReader(fh))
    with open(dev / "for_probing.csv", newline="") as fh:
        probe = list(csv.DictReader(fh))
    assert list(enrol[0])[:3] == ["key", "subject_id", "template_id"]
    assert {"pose", "illumination", "kind"} <= set(enrol[0])
    assert {r["pose"] for r in enrol} == {"frontal"} and {r["pose"] for r in probe} == {"side"}
    assert len(enrol) == 3 and all(r["key"] == r["template_id"] for r in enrol + probe)
    with open(out / "scores" / "beta-nn" / "cosine" / "frontal-to-side.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:4] == [
        "probe_template_id",
        "probe_subject_id",
        "bio_ref_template_id",
        "bio_ref_subject_id",
    ]
    assert list(rows[0])[-1] == "score" and "probe_pose" in rows[0] and "bio_ref_pose" in rows[0]
    assert {r["probe_key"] for r in rows} == {r["key"] for r in probe}
    assert {r["bio_ref_template_id"] for r in rows} == {r["key"] for r in enrol}
    assert len(rows) == len(enrol) * len(probe)


def test_a_rotating_gallery_gets_one_file_per_choice_and_pools_to_the_cell(tiny_each_run, tmp_path):
    run, res = tiny_each_run
    info = export_bob(run, tmp_path)
    cell = res["recognizers"]["beta-nn/cosine"]["cells"][0]
    base = cell_name(cell["gallery"], cell["probe"])
    files = sorted((tmp_path / "scores" / "beta-nn" / "cosine").glob(f"{base}@*.txt"))
    assert [f.stem.split("@")[1] for f in files] == ["f05", "f08", "f11"]  # f01 is ambient only
    right, probes = np.sum([_rank1_four_column(f) for f in files], axis=0)
    assert probes == cell["n_probes"] and right / probes == pytest.approx(cell["accuracy"])
    assert (tmp_path / "tiny" / f"{base}@f05" / "dev" / "for_probing.csv").is_file()
    assert len(info["protocols"]) == 4 * 3  # 4 cells x 3 gallery flashes


def test_the_command_writes_the_export(tiny_run, tmp_path, capsys):
    assert main(["export", "bob", str(tiny_run[0]), "--out", str(tmp_path / "b")]) == 0
    assert "score files" in capsys.readouterr().out
    assert (tmp_path / "b" / "scores" / "raw-pixels" / "correlation" / "side-to-side.txt").is_file()


def test_a_folder_that_is_not_a_run_is_one_line(tmp_path, capsys):
    assert main(["export", "bob", str(tmp_path), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"shbmm export: error: {tmp_path}: results.json: not found (RUN must be a "
        "finished `shbmm run` output folder)"
    )


def test_a_run_without_scores_is_one_line(tiny_run, tmp_path, capsys):
    (tmp_path / "results.json").write_text((tiny_run[0] / "results.json").read_text())
    assert main(["export", "bob", str(tmp_path), "--out", str(tmp_path / "b")]) == 2
    assert "scores.npz: not found (the run was written before" in capsys.readouterr().err
    (tmp_path / "results.json").write_text(json.dumps([1]))
    with pytest.raises(ValueError, match=r"results\.json: recognizers: missing"):
        export_bob(tmp_path, tmp_path / "b")


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("image_id,pose\nx,frontal\n", "<file>: expected the columns image_id, subject and"),
        ("", "<file>: not a readable CSV (EmptyDataError"),
    ],
)
def test_a_bad_world_file_is_one_line(content, problem, tiny_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run[0], run)
    (run / "world.csv").write_text(content)
    with pytest.raises(ValueError, match=rf"^{re.escape(str(run / 'world.csv'))}: ") as info:
        export_bob(run, tmp_path / "b")
    assert problem in str(info.value) and "\n" not in str(info.value)


def _mixed(tmp_path, results_of, scores_of, *, checksum=True):
    """A run folder of one run's results.json beside another's scores.npz (``checksum``
    False: results.json as written before it recorded the scores' checksum)."""
    import shutil

    run = tmp_path / "mixed"
    run.mkdir()
    doc = json.loads((results_of / "results.json").read_text())
    if not checksum:
        del doc["scores"]["sha256"]
    (run / "results.json").write_text(json.dumps(doc))
    shutil.copy(scores_of / "scores.npz", run / "scores.npz")
    return run


def test_results_json_records_the_checksum_of_its_scores(tiny_run):
    from shbmm.scoring.scores import scores_checksum

    assert tiny_run[1]["scores"]["sha256"] == scores_checksum(tiny_run[0])
    assert len(tiny_run[1]["scores"]["sha256"]) == 64


@pytest.mark.parametrize("checksum", [True, False], ids=["checksum", "before checksums"])
def test_scores_of_another_run_are_refused_before_anything_is_written(
    tiny_run, tiny_each_run, tmp_path, capsys, checksum
):
    """results.json of run A beside scores.npz of run B (one experiment name, one set of
    recognizers, the gallery rotated in B) exported B's scores under A's cells; an
    all-mismatched folder said it wrote 0 files into a folder it never created."""
    run = _mixed(tmp_path, tiny_run[0], tiny_each_run[0], checksum=checksum)
    out = tmp_path / "b"
    assert main(["export", "bob", str(run), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"shbmm export: error: {run / 'scores.npz'}: ")
    assert "the two files are of different runs" in err
    assert ("sha256: its checksum" in err) == checksum
    assert checksum or "probes, rank-1" in err  # told apart by the cells' numbers
    assert not out.exists()


def test_a_world_file_of_another_run_is_refused(tiny_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run[0], run)
    (run / "world.csv").write_text(
        "image_id,subject,pose,illumination,kind,subset\nw,s9,frontal,f08,single,1\n"
    )
    with pytest.raises(ValueError) as info:
        export_bob(run, tmp_path / "b")
    assert str(info.value) == (
        f"{run / 'world.csv'}: <file>: lists 1 world images; {run / 'results.json'} records "
        "no world set"
    )
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize(
    ("cells", "problem"),
    [(False, "empty: the run has no result to export"), (True, "no cell: the run has no result")],
    ids=["no recognizers", "no cells"],
)
def test_an_export_with_nothing_to_write_is_an_error_not_zero_files(
    tiny_run, tmp_path, capsys, cells, problem
):
    run = _mixed(tmp_path, tiny_run[0], tiny_run[0])
    doc = json.loads((run / "results.json").read_text())
    recs = {k: {**v, "cells": []} for k, v in doc["recognizers"].items()} if cells else {}
    (run / "results.json").write_text(json.dumps({**doc, "recognizers": recs}))
    assert main(["export", "bob", str(run), "--out", str(tmp_path / "b")]) == 2
    captured = capsys.readouterr()
    assert f"results.json: recognizers: {problem}" in captured.err
    assert "wrote" not in captured.out and not (tmp_path / "b").exists()


def test_two_score_files_of_one_name_are_refused(tiny_run, tmp_path, monkeypatch):
    """Cell names are made file-name safe; two that came out equal overwrote one file."""
    import shbmm.reporting.bob as bob

    monkeypatch.setattr(bob, "cell_name", lambda gallery, probe: "same")
    with pytest.raises(ValueError, match=r"would both be written as same$"):
        export_bob(tiny_run[0], tmp_path / "b")
    assert not (tmp_path / "b").exists()
