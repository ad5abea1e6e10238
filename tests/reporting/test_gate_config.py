"""The gate refuses another configuration under the same name (exit 7) unless allowed."""

import json
import shutil
from pathlib import Path

import pytest

from shbmm.cli import main
from shbmm.reporting.gate import EXIT, GateError, check_results

BASELINE = Path(__file__).resolve().parents[2] / "eval" / "baselines" / "quick.json"


def _results(tmp_path, **provenance):
    """The quick baseline as a results.json, its provenance changed."""
    doc = json.loads(BASELINE.read_text())
    doc.pop("per_probe", None)
    doc["provenance"] |= provenance
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.json").write_text(json.dumps(doc))
    return out / "results.json"


@pytest.mark.parametrize("key", ["config_sha256", "model_sha256"])
def test_another_configuration_under_the_same_name_is_refused(tmp_path, capsys, key):
    results = _results(tmp_path, **{key: "0" * 64})
    with pytest.raises(GateError, match=f"provenance.{key}"):
        check_results(results, BASELINE)
    assert main(["check", str(results), "--baseline", str(BASELINE)]) == EXIT["config_changed"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"provenance.{key}" in err[0] and "--allow-config-change" in err[0]
    assert main(["check", str(results), "--baseline", str(BASELINE), "--allow-config-change"]) == 0
    out = capsys.readouterr().out
    assert f"CONFIG CHANGED (--allow-config-change): provenance.{key}" in out


def test_the_same_configuration_passes_and_says_nothing_changed(tmp_path, capsys):
    results = _results(tmp_path)
    ok, table = check_results(results, BASELINE)
    assert ok and table.attrs["config_changed"] == []
    shutil.copy(BASELINE, tmp_path / "b.json")
    assert main(["check", str(results), "--baseline", str(tmp_path / "b.json")]) == 0
    assert "CONFIG CHANGED" not in capsys.readouterr().out
