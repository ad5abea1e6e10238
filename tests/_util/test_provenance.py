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
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)  # the home fallback, wherever run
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


@pytest.mark.slow
def test_git_revision_is_the_checkouts_short_hash():
    rev = git_revision()
    assert isinstance(rev, str) and rev
    here = Path(provenance.__file__).resolve().parent
    out = subprocess.run(
        ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True
    )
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


@pytest.mark.slow
def test_the_statement_walk_finds_every_import_ast_walk_finds():
    import ast

    from shbmm._util.provenance import PACKAGE_ROOT, _statements, _tree

    def kinds(nodes):
        return sorted(ast.dump(n) for n in nodes if isinstance(n, ast.Import | ast.ImportFrom))

    files = sorted(PACKAGE_ROOT.rglob("*.py"))
    assert len(files) > 50
    for path in files:  # the package's own files, lazy imports in functions included
        tree = ast.parse(path.read_text(encoding="utf-8"))
        assert kinds(_statements(_tree(path))) == kinds(ast.walk(tree)), path


def test_source_files_follow_imports_nested_in_any_block(tmp_path):
    from shbmm._util.provenance import source_files

    root = tmp_path / "shbmm"
    (root / "sub").mkdir(parents=True)
    for name in ("__init__", "sub/__init__", *(f"sub/m{i}" for i in range(7))):
        (root / f"{name}.py").write_text("", encoding="utf-8")
    (root / "top.py").write_text(
        "def f():\n    import shbmm.sub.m0\n"
        "class C:\n    def g(self):\n        if x:\n            pass\n"
        "        else:\n            from shbmm.sub import m1\n"
        "try:\n    pass\nexcept ImportError:\n    import shbmm.sub.m2\n"
        "finally:\n    from shbmm.sub.m3 import y\n"
        "with a:\n    for i in b:\n        pass\n    else:\n        import shbmm.sub.m4\n"
        "match v:\n    case 1:\n        import shbmm.sub.m5\n"
        "while w:\n    async def h():\n        import shbmm.sub.m6\n",
        encoding="utf-8",
    )
    names = {p.name for p in source_files("shbmm.top", root=root)}
    assert {f"m{i}.py" for i in range(7)} <= names


def test_cache_root_honours_xdg_cache_home(tmp_path, home, monkeypatch):
    monkeypatch.delenv("SHBMM_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "shbmm"
    monkeypatch.setenv("SHBMM_CACHE", str(tmp_path / "env"))  # ours before the XDG one
    assert cache_root() == tmp_path / "env"
    assert cache_root(tmp_path / "arg") == tmp_path / "arg"


@pytest.mark.parametrize("xdg", ["", "relative/cache"])
def test_cache_root_ignores_an_empty_or_relative_xdg_cache_home(home, monkeypatch, xdg):
    monkeypatch.delenv("SHBMM_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", xdg)  # the XDG spec: such a value is to be ignored
    assert cache_root() == home / ".cache" / "shbmm"
