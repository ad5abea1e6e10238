"""Data sets on disk end to end (Must-show of issue 13): a CroppedYale folder, a CMU-PIE-style
folder and a manifest, laid out from synthetic renders, run through their adapters; each table
equals (or, for other landmarks, matches) the synthetic run of the same images, and the corrupt
file is listed as skipped. Small model, 3 subjects, 128 x 128 images."""

import json
import shutil
from pathlib import Path

import _disksets as D
import numpy as np
import pandas as pd
import pytest

from shbmm.experiment.config import load_experiment
from shbmm.studies.runs import run_experiment

EXPERIMENT = """name = "{name}"
protocol = "{protocol}"
recognizers = ["beta-nn/cosine", "delit-nn/correlation", "raw-pixels/correlation"]
[model]
exemplars = 12
resolution = 41
[report]
bootstrap = 100
paper = "none"
[run]
workers = 1
"""
YALE = "illuminations = [{}]".format(", ".join(f'"{x}"' for x in D.YALE_LIGHTS))
PIE = "illuminations = [{}]".format(", ".join(f'"{x}"' for x in D.PIE_LIGHTS))


def _run(folder: Path, name: str, protocol: str, cache: Path):
    (folder / f"{name}.toml").write_text(protocol)
    (folder / f"{name}-exp.toml").write_text(EXPERIMENT.format(name=name, protocol=f"{name}.toml"))
    exp = load_experiment(folder / f"{name}-exp.toml")
    res = run_experiment(exp, folder / f"out-{name}", cache=cache)
    return res, pd.read_csv(folder / f"out-{name}" / "per_probe.csv")


def _cells(res):
    return {
        k: [(c["gallery"], c["probe"], c["accuracy"], c["n_probes"]) for c in v["cells"]]
        for k, v in res["recognizers"].items()
    }


@pytest.fixture(scope="module")
def yale(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("yale")
    D.cropped_yale(tmp / "CroppedYale")
    tail = f'[images]\n{YALE}\n[gallery]\nillumination = "A+000E+00"\n[cells]\ncols = ["subset"]\n'
    disk = _run(
        tmp,
        "yale",
        'name = "yale"\ndataset = "yaleb-folder"\n[data]\npath = '
        '"CroppedYale"\nlandmarks = "CroppedYale/landmarks.csv"\n' + tail,
        tmp / "cache",
    )
    synth = _run(
        tmp,
        "synth",
        'name = "synth"\ndataset = "synthetic-yaleb"\n[subjects]\ncount = 3\n' + tail,
        tmp / "cache",
    )
    return tmp, disk, synth


def test_cropped_yale_folder_gives_the_subsets_table_with_the_corrupt_file_skipped(yale):
    tmp, (res, per), (_, sper) = yale
    skipped = [s for s in res["skipped"] if s.get("stage") == "read"]
    assert [s["image"] for s in skipped] == ["yaleB02/yaleB02_P00A-050E+00.pgm"]
    assert "not a readable image file" in skipped[0]["reason"]
    assert res["provenance"]["data"]["files_skipped"] == 1
    beta = res["recognizers"]["beta-nn/cosine"]["cells"]
    cells = {c["probe"]["subset"]: c["n_probes"] for c in beta}
    assert cells == {1: 6, 2: 6, 3: 5, 4: 6, 5: 6}  # 2 lights a subset, gallery's own left out
    # the same images as the synthetic rig's: every probe's match and distance are the same
    ids = per["subject"].str[-2:].astype(int) - 1
    per = per.assign(key=ids.astype(str) + per["probe_illumination"] + per["recognizer"])
    sper = sper.assign(
        key=sper["subject"].str[1:].astype(int).astype(str)
        + sper["probe_illumination"]
        + sper["recognizer"]
    )
    both = per.merge(sper, on="key", suffixes=("", "_s"))
    assert len(both) == len(per) == len(sper) - 3  # the corrupt probe, in 3 recognizers
    assert (both["correct"] == both["correct_s"]).all()
    assert np.allclose(both["distance"], both["distance_s"], atol=1e-5)
    validator = pytest.importorskip("jsonschema").Draft202012Validator
    from shbmm.experiment.schema import results_schema

    doc = json.loads((tmp / "out-yale" / "results.json").read_text())
    assert not list(validator(results_schema()).iter_errors(doc))


@pytest.mark.slow
def test_disk_fits_are_keyed_by_file_bytes(yale):
    tmp, (res, _), _ = yale
    moved = tmp / "moved"
    shutil.copytree(tmp / "CroppedYale", moved)
    img = moved / "yaleB01" / "yaleB01_P00A+000E+20.pgm"
    raw = bytearray(img.read_bytes())
    raw[-1] = (raw[-1] + 3) % 256  # one pixel changed: only this image is fitted again
    img.write_bytes(bytes(raw))
    protocol = (tmp / "yale.toml").read_text().replace("CroppedYale", "moved")
    again, _ = _run(tmp, "yale", protocol, tmp / "cache")
    n = again["provenance"]["images"]
    assert n == res["provenance"]["images"] and again["provenance"]["fits_cached"] == n - 1


@pytest.mark.slow
def test_pie_style_folder_with_68_point_pts_files(tmp_path):
    D.pie_folder(tmp_path / "pie")
    res, per = _run(
        tmp_path,
        "pie",
        f"""name = "pie"
dataset = "pie-folder"
[data]
path = "pie"
landmarks = "pts"
poses = {{ 27 = "frontal", 05 = "side" }}
[images]
{PIE}
[multilight]
per_subject_pose = 1
lights = [2, 3]
[gallery]
illumination = "f08"
""",
        tmp_path / "cache",
    )
    assert [(s["image"], s["stage"]) for s in res["skipped"] if "stage" in s] == [
        ("04002_05_08.png", "read"),
        ("04002/side/f08", "gallery"),
    ]
    cells = {
        (c["gallery"]["pose"], c["probe"]["pose"]): c
        for c in res["recognizers"]["beta-nn/cosine"]["cells"]
    }
    assert set(cells) == {(g, p) for g in ("frontal", "side") for p in ("frontal", "side")}
    # 3 subjects x (5 images + 1 multi-light) per pose, the gallery's own left out; subject
    # 04002's side gallery image was the corrupt file: it is left out of the side-gallery split
    assert cells["frontal", "frontal"]["n_probes"] == 3 * 5
    assert cells["frontal", "side"]["n_probes"] == 3 * 6 - 1
    assert cells["side", "frontal"]["n_probes"] == 2 * 6
    assert cells["side", "side"]["n_probes"] == 2 * 5
    assert not [s for s in res["skipped"] if "stage" not in s]  # every 68-point fit converged
    delit = res["recognizers"]["delit-nn/correlation"]["cells"]
    assert all(c["accuracy"] >= 0.8 for c in delit)  # 3 subjects: chance is 1/3
    assert set(per["probe_kind"]) == {"single", "ambient", "multi"}


@pytest.mark.slow
def test_manifest_with_landmark_columns_gives_the_synthetic_runs_numbers(tmp_path):
    D.manifest(tmp_path / "set")
    cols = '[gallery]\nillumination = "f08"\n'
    res, per = _run(
        tmp_path,
        "man",
        'name = "man"\ndataset = "manifest"\n[data]\npath = '
        f'"set/manifest.csv"\n[images]\n{PIE}\n' + cols,
        tmp_path / "cache",
    )
    assert [s["image"] for s in res["skipped"] if "stage" in s] == ["img/s001_side_f11.png"]
    sres, sper = _run(
        tmp_path,
        "syn",
        'name = "syn"\ndataset = "synthetic-pie"\n[subjects]\n'
        f'count = 3\n[images]\nposes = ["frontal", "side"]\n{PIE}\n' + cols,
        tmp_path / "cache",
    )
    a = _cells(res)["delit-nn/correlation"]
    b = _cells(sres)["delit-nn/correlation"]
    assert [x[:2] for x in a] == [x[:2] for x in b]
    per = per.assign(
        key=per["subject"].str[-1]
        + per["probe_pose"]
        + per["probe_illumination"]
        + per["recognizer"]
        + per["gallery_pose"]
    )
    sper = sper.assign(
        key=sper["subject"].str[-1]
        + sper["probe_pose"]
        + sper["probe_illumination"]
        + sper["recognizer"]
        + sper["gallery_pose"]
    )
    both = per.merge(sper, on="key", suffixes=("", "_s"))
    # the missing probe: under 2 gallery poses for beta-nn and raw pixels, 1 for de-lit NN
    assert len(both) == len(per) and len(sper) - len(per) == 2 + 2 + 1
    assert (both["correct"] == both["correct_s"]).all()
    assert np.allclose(both["distance"], both["distance_s"], atol=1e-5)
