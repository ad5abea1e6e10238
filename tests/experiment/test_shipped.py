"""Shipped experiments (issue 28 §1): runnable by name, listed, and carried by the wheel."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from shbmm.experiment.config import load_experiment
from shbmm.experiment.shipped import resolve_experiment, shipped_experiments, shipped_root

ROOT = Path(__file__).resolve().parents[2]


def test_a_checkout_ships_its_own_eval_folder_every_file_by_name():
    assert shipped_root() == ROOT
    found = {s.name: s for s in shipped_experiments()}
    files = sorted((ROOT / "eval").rglob("*.toml"))
    assert len(found) == len(files)
    assert found["quick"].path == ROOT / "eval" / "quick.toml"
    assert (
        found["quick"].description
        == tomllib.loads(files[0].parent.joinpath("quick.toml").read_text())["description"]
    )
    assert found["stability/noise"].kind == "sweep" and found["table1"].kind == "experiment"


def test_a_name_runs_the_shipped_file_and_a_path_is_still_a_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the checkout: "quick" is no file here
    assert load_experiment("quick").name == "quick"
    assert resolve_experiment("stability/noise") == ROOT / "eval" / "stability" / "noise.toml"
    (tmp_path / "quick").write_text("")  # a file of that name wins: it is what was typed
    assert resolve_experiment("quick") == Path("quick")
    assert resolve_experiment("missing.toml") == Path("missing.toml")  # its reader says so
    with pytest.raises(
        ValueError, match=r"^tabel1: experiment: no such file, and no shipped .*'table1'"
    ):
        resolve_experiment("tabel1")


def test_shbmm_list_names_every_shipped_file(capsys):
    from shbmm.cli import main

    assert main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line for line in out[:-1]}
    assert set(rows) == {s.name for s in shipped_experiments()}
    assert "4 synthetic subjects" in rows["quick"]


@pytest.mark.slow
def test_the_built_package_carries_eval_and_protocols_and_runs_by_name(tmp_path):
    """The wheel's build step (setup.py's build_py) copies eval/ and protocols/ into
    shbmm/shipped; an installed package then reads its copy, protocols resolved beside it."""
    lib = tmp_path / "lib"
    subprocess.run(
        [sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(lib)],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    shipped = lib / "shbmm" / "shipped"
    for name in ("eval", "protocols"):
        want = sorted(p.relative_to(ROOT / name) for p in (ROOT / name).rglob("*") if p.is_file())
        got = sorted(
            p.relative_to(shipped / name) for p in (shipped / name).rglob("*") if p.is_file()
        )
        assert got == want
    code = (
        "from shbmm.experiment.shipped import shipped_root; "
        "from shbmm.experiment.config import load_experiment; "
        "e = load_experiment('quick'); print(shipped_root()); print(e.protocol.path)"
    )
    run = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env={"PYTHONPATH": str(lib), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    root, protocol = run.stdout.split()
    assert Path(root) == shipped
    assert Path(protocol).resolve() == (shipped / "protocols" / "quick.toml").resolve()
