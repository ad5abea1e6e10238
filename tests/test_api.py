"""The notebook API: DataFrames back, the output folder optional, the caller's matplotlib
left alone, and the README's example runs as written (on the tiny experiment)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import write_tiny

from shbmm.reporting.frames import cells_frame, load_run
from shbmm.studies.runs import run

README = Path(__file__).resolve().parents[1] / "README.md"


def test_run_without_an_output_folder_returns_frames_and_keeps_nothing(
    tiny_run, tmp_path, monkeypatch
):
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    r = run(write_tiny(tmp_path / "exp"), cache=tiny_run[2])
    assert r.path is None and list((tmp_path / "tmp").iterdir()) == []  # removed again
    res = tiny_run[1]
    assert r.results["recognizers"].keys() == res["recognizers"].keys()
    # the same numbers as the run that wrote its folder
    mine = r.cells.set_index(["recognizer", "gallery_pose", "probe_pose"])
    theirs = cells_frame(res).set_index(["recognizer", "gallery_pose", "probe_pose"])
    assert mine[["accuracy", "eer", "n_probes"]].equals(theirs[["accuracy", "eer", "n_probes"]])
    assert isinstance(r.per_probe, pd.DataFrame) and len(r.per_probe) == sum(
        c["n_probes"] for rec in res["recognizers"].values() for c in rec["cells"]
    )
    # the per-probe accuracy of each cell is the cell's
    acc = r.per_probe.groupby(["recognizer", "gallery_pose", "probe_pose"])["correct"].mean()
    assert np.allclose(acc.reindex(mine.index).to_numpy(), mine["accuracy"].to_numpy())
    assert set(r.scores.columns) >= {"probe", "gallery", "genuine", "score"}


def test_cells_frame_columns_and_load_run(tiny_run):
    r = load_run(tiny_run[0])
    assert r.path == tiny_run[0]
    cols = {
        "recognizer",
        "gallery_pose",
        "probe_pose",
        "accuracy",
        "ci95_low",
        "ci95_high",
        "eer",
        "tar_at_far_0.1",
        "tar_at_far_0.01",
        "tar_at_far_0.001",
        "mcnemar_p",
    }
    assert cols <= set(r.cells.columns)
    doc = json.loads((tiny_run[0] / "results.json").read_text())
    assert len(r.cells) == sum(len(rec["cells"]) for rec in doc["recognizers"].values())
    cos = r.cells[r.cells["recognizer"] == "beta-nn/cosine"]
    assert cos["mcnemar_p"].notna().all()  # beta-nn/euclidean ran too
    assert r.cells.loc[r.cells["recognizer"] == "beta-nn/euclidean", "mcnemar_p"].isna().all()


def test_load_run_of_a_folder_without_a_run_is_one_line(tmp_path):
    with pytest.raises(ValueError, match=r": results\.json: not found \(not a finished"):
        load_run(tmp_path)


def test_the_callers_matplotlib_backend_and_pyplot_are_left_alone(tiny_run, tmp_path):
    exp = write_tiny(tmp_path)
    code = f"""
import sys, matplotlib
matplotlib.use("svg")
from shbmm.studies import run
r = run({str(exp)!r}, out={str(tmp_path / "out")!r}, cache={str(tiny_run[2])!r})
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
assert "matplotlib.pyplot" not in sys.modules
print(len(r.cells))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) == len(cells_frame(tiny_run[1]))
    assert (tmp_path / "out" / "scores.npz").is_file()


def _readme_example() -> str:
    text = README.read_text()
    m = re.search(r"<!-- notebook example -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no notebook example"
    return m.group(1)


def test_the_readme_notebook_example_runs(tiny_run, tmp_path, monkeypatch):
    """The README's code block, run as written but on the tiny experiment (the quick one
    would take a minute of fits): every line of it executes and what it shows is there."""
    code = _readme_example()
    assert '"eval/quick.toml"' in code
    exp = write_tiny(tmp_path)
    monkeypatch.setenv("SHBMM_CACHE", str(tiny_run[2]))
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(compile(code.replace('"eval/quick.toml"', repr(str(exp))), "README.md", "exec"), scope)
    r = scope["r"]
    assert r.path is None and not r.cells.empty and not r.scores.empty
