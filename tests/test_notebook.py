"""examples/notebook.ipynb executed (issue 28 §2): every code cell, in order, in one namespace,
as a kernel would; a cell that raises fails the test. No Jupyter needed."""

import json
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "notebook.ipynb"


@pytest.mark.slow
def test_the_example_notebook_runs_top_to_bottom(tmp_path, monkeypatch):
    monkeypatch.setenv("SHBMM_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    nb = json.loads(NOTEBOOK.read_text())
    assert nb["nbformat"] == 4
    namespace: dict = {}
    ran = 0
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] != "code":
            continue
        source = "".join(cell["source"])
        exec(compile(source, f"{NOTEBOOK.name}[{i}]", "exec"), namespace)
        ran += 1
    assert ran == 4 and namespace["accuracy"] >= 0.75
