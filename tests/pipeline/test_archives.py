"""The shipped experiments for real archives (eval/croppedyale.toml, eval/pie_folder.toml) end
to end on folders laid out as the archives are (their names, formats, a .bad or truncated file,
clutter, no landmarks) from synthetic renders: landmarks detected by dlib, pooled per subject
and pose, every file accounted for. The small model stands in for the experiments' own."""

import dataclasses
import json
from pathlib import Path

import _disksets as D
import pandas as pd
import pytest

from shbmm.experiment.config import load_experiment
from shbmm.studies.runs import run_experiment

pytestmark = pytest.mark.slow
pytest.importorskip("dlib")

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"n_exemplars": 12, "resolution": 41}


def _small(exp):
    """The shipped experiment with the tests' small model, a short bootstrap, one worker."""
    return dataclasses.replace(
        exp, model=exp.model | SMALL, report=exp.report | {"bootstrap": 50}, workers=1
    )


@pytest.fixture(scope="module")
def yale(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("archive")
    folder = D.cropped_yale_archive(tmp / "CroppedYale")
    exp = _small(load_experiment(ROOT / "eval" / "croppedyale.toml", data=folder))
    res = run_experiment(exp, tmp / "out", cache=tmp / "cache")
    return tmp, exp, res


def test_croppedyale_runs_on_the_archive_with_detected_landmarks(yale):
    tmp, exp, res = yale
    assert exp.protocol.data.landmarks == "detect" and exp.protocol.data.pooling == "subject-pose"
    lm = res["provenance"]["data"]["landmarks"]
    # 3 subjects x 11 flashes read (the .bad one and the ambient images are not): the detector
    # finds the front-lit faces, and the side-lit ones take their pose's median
    assert lm["detected"] + lm["not_found"] == 3 * 11 - 1
    assert lm["detected"] >= 3 and lm["pooled"] == lm["not_found"] and lm["outliers"] == 0
    skipped = {s["image"]: s["reason"] for s in res["skipped"] if s.get("stage") == "read"}
    bad = "yaleB01/yaleB01_P00A+005E+10.pgm.bad"
    assert skipped == {bad: "read: marked bad (.bad) in this copy"}
    per = pd.read_csv(tmp / "out" / "per_probe.csv")
    assert len(per) == len(exp.recognizers) * (3 * 11 - 1 - 3)  # less the 3 gallery images
    beta = {c["probe"]["subset"]: c for c in res["recognizers"]["beta-nn/cosine"]["cells"]}
    assert set(beta) == {1, 2, 3, 4, 5} and beta[1]["accuracy"] == 1.0
    lee = (tmp / "out" / "croppedyale_lee2005.md").read_text()
    assert "Published (Lee, Ho & Kriegman 2005, Table 2" in lee  # the published table beside


def test_the_bob_export_names_each_image_file_under_the_data_folder(yale):
    """Issue 28 §7: Bob's protocol files had image ids only; now a ``path`` column relative
    to the run's data folder (its ``original_directory``), so Bob can read the same images."""
    from shbmm.reporting.bob import export_bob

    tmp, exp, _ = yale
    info = export_bob(tmp / "out", tmp / "bob")
    root = info["original_directory"]
    assert root == exp.protocol.data.path
    for folder in info["protocols"].values():
        for name in ("for_enrolling.csv", "for_probing.csv"):
            rows = pd.read_csv(folder / "dev" / name)
            assert len(rows) and all((root / p).is_file() for p in rows["path"])
            stems = rows["path"].map(lambda p: Path(p).name.split(".")[0])
            assert (stems == rows["key"]).all()  # the row's own image


def test_a_rerun_detects_nothing_again(yale, monkeypatch):
    tmp, exp, res = yale
    from shbmm.data import detect

    def refuse(self, image):
        raise AssertionError("detected again")

    monkeypatch.setattr(detect.Detector, "detect", refuse)
    again = run_experiment(exp, tmp / "again", cache=tmp / "cache")
    assert again["provenance"]["data"]["landmarks"] == res["provenance"]["data"]["landmarks"]

    def numbers(doc):  # the cells' numbers, timings aside
        return {
            k: [(c["accuracy"], c["n_probes"], c["verification"]) for c in v["cells"]]
            for k, v in doc["recognizers"].items()
        }

    assert numbers(again) == numbers(res)


def test_pie_folder_runs_on_the_archive_with_detected_landmarks(tmp_path):
    folder = D.pie_archive(tmp_path / "PIE", subjects=(0, 1, 2))
    exp = _small(load_experiment(ROOT / "eval" / "pie_folder.toml", data=folder))
    res = run_experiment(exp, tmp_path / "out", cache=tmp_path / "cache")
    lm = res["provenance"]["data"]["landmarks"]
    assert lm["detected"] + lm["not_found"] == 3 * 3 * 5 - 1  # the truncated file is not read
    skipped = [s for s in res["skipped"] if s.get("stage") == "read"]
    assert [s["image"] for s in skipped if s["reason"].startswith("read:")] == ["04001_27_08.jpg"]
    cells = res["recognizers"]["beta-nn/cosine"]["cells"]
    assert {(c["gallery"]["pose"], c["probe"]["pose"]) for c in cells} <= {
        (g, p) for g in ("frontal", "side", "profile") for p in ("frontal", "side", "profile")
    }
    frontal = next(c for c in cells if c["gallery"]["pose"] == c["probe"]["pose"] == "frontal")
    assert frontal["accuracy"] > 0.5
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    assert doc["provenance"]["data"]["kind"] == "pie-folder"
