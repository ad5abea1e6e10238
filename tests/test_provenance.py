"""Provenance: cache folder rule, machine line, git revision."""

import re
import subprocess
from pathlib import Path

import pytest

from shbmm._util import provenance
from shbmm._util.provenance import cache_root, git_revision, machine


@pytest.fixture
def home(tmp_path, monkeypatch):
    h = tmp_path / "home"
    h.mkdir()
    monkeypatch.setenv("HOME", str(h))
    return h


def test_cache_root_argument_wins(tmp_path, home, monkeypatch):
    monkeypatch.setenv("SHBMM_CACHE", str(tmp_path / "env"))
    assert cache_root(tmp_path / "arg") == tmp_path / "arg"
    assert cache_root(str(tmp_path / "arg")) == tmp_path / "arg"
    assert isinstance(cache_root(str(tmp_path / "arg")), Path)


def test_cache_root_environment_before_home(tmp_path, home, monkeypatch):
    monkeypatch.setenv("SHBMM_CACHE", str(tmp_path / "env"))
    assert cache_root() == cache_root(None) == tmp_path / "env"


@pytest.mark.parametrize("env", [None, ""])
def test_cache_root_falls_back_to_the_home_cache(home, monkeypatch, env):
    if env is None:
        monkeypatch.delenv("SHBMM_CACHE", raising=False)
    else:
        monkeypatch.setenv("SHBMM_CACHE", env)  # set but empty counts as unset
    assert cache_root() == home / ".cache" / "shbmm"


def test_machine_names_cores_python_and_numpy(monkeypatch):
    import platform

    import numpy as np

    monkeypatch.setattr(provenance.os, "cpu_count", lambda: 7)
    line = machine()
    assert "\n" not in line
    assert "7 cores" in line
    assert f"Python {platform.python_version()}" in line and f"numpy {np.__version__}" in line


def test_git_revision_is_the_checkouts_short_hash():
    rev = git_revision()
    assert isinstance(rev, str) and rev
    here = Path(provenance.__file__).resolve().parent
    out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"],
                         capture_output=True, text=True)  # fmt: skip
    if out.returncode != 0:  # an installed copy outside any checkout
        assert rev == "unknown"
    else:
        assert re.fullmatch(r"[0-9a-f]{4,40}", rev) and out.stdout.startswith(rev)


@pytest.mark.parametrize(
    "failure",
    [OSError("no git"), subprocess.TimeoutExpired("git", 5)],
    ids=["git-missing", "git-hangs"],
)
def test_git_revision_is_unknown_when_git_fails(monkeypatch, failure):
    def run(*args, **kwargs):
        raise failure

    monkeypatch.setattr(provenance.subprocess, "run", run)
    assert git_revision() == "unknown"


def test_git_revision_is_unknown_outside_a_checkout(monkeypatch):
    def run(*args, **kwargs):
        return subprocess.CompletedProcess(args, 128, stdout="", stderr="fatal: not a git repo")

    monkeypatch.setattr(provenance.subprocess, "run", run)
    assert git_revision() == "unknown"
