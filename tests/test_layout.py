"""The package's shape: imports only go down the layers, no import circles, no module takes
another module's ``_private`` names, every public name is documented in a subpackage's
``__all__``, and the package never picks a matplotlib backend."""

from __future__ import annotations

import ast
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from shbmm._util.exports import module_all

ROOT = Path(__file__).resolve().parents[1] / "shbmm"

#: The layers, lowest first. A module may import from its own layer and those before it.
LAYERS = [
    "_util",
    "geometry",
    "scene",
    "model",
    "data",
    "fitting",
    "recognize",
    "experiment",
    "scoring",
    "pipeline",
    "reporting",
    "studies",
    "diagnostics",
    "cli",
]
#: Above this a module is probably more than one concept: an advisory warning, not a failure.
ADVISORY_LINES = 800


def _layer(module: str) -> int:
    """Layer index of a dotted module name inside shbmm (``shbmm.fitting.fit`` -> fitting)."""
    parts = module.split(".")
    assert parts[0] == "shbmm"
    if len(parts) == 1:  # the package itself: only __version__ is taken from it
        return -1
    if parts[1] == "__main__":  # `python -m shbmm` is the command
        return LAYERS.index("cli")
    return LAYERS.index(parts[1])


def _name_of(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    return ".".join(rel.parts).removesuffix(".__init__")


def _modules(root: Path = ROOT):
    for path in sorted(root.rglob("*.py")):
        yield path, _name_of(path, root)


def _file_of(module: str, root: Path = ROOT) -> Path | None:
    base = root.parent.joinpath(*module.split("."))
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _imports(path: Path):
    """Every ``shbmm`` module a file imports, at any depth (lazy imports count too)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("shbmm"):
            if node.module == "shbmm":  # from shbmm import X: X is a subpackage or __version__
                for a in node.names:
                    yield "shbmm" if a.name == "__version__" else f"shbmm.{a.name}"
            else:
                yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("shbmm"))


def _edges(path: Path, root: Path = ROOT) -> set[str]:
    """The modules a file depends on, a package's lazily re-exported name resolved to the
    module that defines it (``from shbmm.recognize import RECOGNIZERS`` -> its presets
    module), so that a circle through a package's face is seen."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("shbmm")}
        if not (isinstance(node, ast.ImportFrom) and node.module):
            continue
        if not node.module.startswith("shbmm"):
            continue
        file = _file_of(node.module, root)
        if file is None or file.name != "__init__.py":
            out.add(node.module)
            continue
        for a in node.names:  # from a package: a submodule, or a name one of them exports
            sub = f"{node.module}.{a.name}"
            if _file_of(sub, root) is not None:
                out.add(sub)
                continue
            owner = [
                _name_of(p, root)
                for p in sorted(file.parent.glob("*.py"))
                if p.name != "__init__.py" and a.name in _all_of(p)
            ]
            out |= set(owner) or {node.module}
    return out


def _all_of(path: Path) -> list[str]:
    try:
        return module_all(path)
    except ValueError:
        return []


def import_circles(root: Path = ROOT) -> list[list[str]]:
    """The strongly connected components of more than one module of the import graph
    (Tarjan's algorithm), each sorted."""
    graph = {name: _edges(path, root) for path, name in _modules(root)}
    for deps in graph.values():
        deps &= graph.keys()
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_imports(path: Path, root: Path = ROOT) -> list[str]:
    """Another module's ``_private`` names a file takes: ``from m import _x``, or ``m._x``
    through a name bound to a shbmm module. A package's private module (``_raster_core``) may
    be imported by its own package; its names must be public."""
    own = _name_of(path, root)
    tree = ast.parse(path.read_text())
    bound, found = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("shbmm"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                if _file_of(sub, root) is not None:  # a module
                    bound.add(a.asname or a.name)
                    if _private(a.name) and not (own + ".").startswith(node.module + "."):
                        found.append(f"from {node.module} import {a.name}")
                elif _private(a.name) and node.module != own:
                    found.append(f"from {node.module} import {a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("shbmm"):
                    bound.add(a.asname or a.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            base = node.value
            if isinstance(base, ast.Name) and base.id in bound:
                found.append(f"{base.id}.{node.attr}")
    return found


def test_layers_list_every_subpackage():
    tops = {p.stem if p.is_file() else p.name for p in ROOT.iterdir() if p.name != "__pycache__"}
    tops -= {"__init__", "__main__"}
    assert tops == set(LAYERS), "a new top-level module or subpackage needs a place in LAYERS"


@pytest.mark.parametrize(("path", "name"), list(_modules()), ids=[n for _, n in _modules()])
def test_no_import_from_a_higher_layer(path, name):
    if name == "shbmm":
        return
    own = _layer(name)
    upward = [m for m in _imports(path) if _layer(m) > own]
    assert not upward, f"{name} (layer {LAYERS[own]}) imports from higher layers: {upward}"


def test_the_check_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from shbmm.pipeline.runner import compute_features\n")
    assert [m for m in _imports(bad) if _layer(m) > LAYERS.index("fitting")]


def test_no_import_circles():
    assert import_circles() == []


@pytest.mark.parametrize(("path", "name"), list(_modules()), ids=[n for _, n in _modules()])
def test_no_module_takes_another_modules_private_names(path, name):
    assert private_imports(path) == [], f"{name} takes private names"


def _plant(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "shbmm"
    for rel, text in files.items():
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return root


def test_the_checks_see_a_planted_circle_and_private_import(tmp_path):
    root = _plant(
        tmp_path,
        {
            "__init__.py": "",
            "a/__init__.py": "",
            "a/one.py": "from shbmm.a.two import g\n__all__ = ['f']\ndef f(): return g\n",
            "a/two.py": "__all__ = ['g']\ndef g():\n    from shbmm.a import f\n    return f\n",
            "a/three.py": "from shbmm.a.one import _hidden\nimport shbmm.a.two as t\nt._x\n",
            "b/__init__.py": "",
            "b/_core.py": "def y(): pass\n",
            "b/four.py": "from shbmm.b import _core\nfrom shbmm.b._core import y\n",
        },
    )
    # a circle through a package's lazy face (from shbmm.a import f: one.py's name)
    assert import_circles(root) == [["shbmm.a.one", "shbmm.a.two"]]
    found = private_imports(root / "a" / "three.py", root)
    assert found == ["from shbmm.a.one import _hidden", "t._x"]
    assert private_imports(root / "b" / "four.py", root) == []  # its package's private module


@pytest.mark.filterwarnings("default")
def test_large_modules_are_reported():
    """Modules are shaped by concept, not by a line budget: a long one is pointed out only."""
    for path, name in _modules():
        n = len(path.read_text().splitlines())
        if n > ADVISORY_LINES:
            warnings.warn(f"{name}: {n} lines; is it one concept?", stacklevel=1)


def test_only_a_handful_of_top_level_modules():
    top = sorted(p.name for p in ROOT.glob("*.py"))
    assert top == ["__init__.py", "__main__.py", "model.py"]


@pytest.mark.slow
def test_importing_shbmm_leaves_the_matplotlib_backend_alone():
    code = (
        "import matplotlib; matplotlib.use('svg'); "
        "import shbmm.diagnostics.figures, shbmm.reporting.report, shbmm.cli; "
        "import matplotlib as m; print(m.get_backend())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "svg"


# --- the tests mirror the package: tests/<pkg>/test_<mod>.py for shbmm/<pkg>/<mod>.py ----------
TESTS = Path(__file__).resolve().parent

#: Modules tested in another module's file (named here), not in a file of their own.
TESTED_WITH = {
    "shbmm._util.exports": "tests/test_exports.py",
    "shbmm.fitting.plausibility": "tests/fitting/test_pose.py",
    "shbmm.fitting.sampling": "tests/fitting/test_fit.py",
    "shbmm.fitting.settings": "tests/fitting/test_fit.py",
    "shbmm.fitting.solver": "tests/fitting/test_batch.py",
    "shbmm.geometry._raster_core": "tests/geometry/test_raster.py",
    "shbmm.geometry.occlusion": "tests/geometry/test_raster.py",
    "shbmm.geometry.sh_convert": "tests/geometry/test_sh.py",
    "shbmm.pipeline.entries": "tests/pipeline/test_runner.py",
    "shbmm.pipeline.featuretable": "tests/pipeline/test_runner.py",
    "shbmm.pipeline.fitcache": "tests/pipeline/test_runner.py",
    "shbmm.pipeline.items": "tests/pipeline/test_runner.py",
    "shbmm.pipeline.models": "tests/pipeline/test_runner.py",
    "shbmm.pipeline.synthetic": "tests/pipeline/test_runner.py",
    "shbmm.recognize.neighbors": "tests/recognize/test_features.py",
    "shbmm.reporting.tables": "tests/reporting/test_report.py",
}
#: Modules no test exercises at all (none today): each one is a gap to close, not a home.
UNTESTED: set[str] = set()


def _test_file_of(module: str) -> str:
    """The test file a module's tests belong in: ``shbmm.pkg.mod`` -> tests/pkg/test_mod.py
    (``_mod`` -> test_mod.py), ``shbmm.model`` -> tests/test_model.py, and the command's private
    modules ``shbmm.cli._x`` -> tests/cli/test_cli.py."""
    parts = module.split(".")[1:]
    if parts[0] == "cli" and len(parts) == 2:
        return "tests/cli/test_cli.py"
    return "/".join(["tests", *parts[:-1], "test_" + parts[-1].lstrip("_") + ".py"])


def _mirrored_modules(root: Path = ROOT) -> list[str]:
    return [
        name for path, name in _modules(root) if path.name not in ("__init__.py", "__main__.py")
    ]


def test_every_module_has_its_test_file():
    missing = []
    for module in _mirrored_modules():
        if module in UNTESTED:
            continue
        want = TESTED_WITH.get(module, _test_file_of(module))
        if not (TESTS.parent / want).is_file():
            how = "its TESTED_WITH file" if module in TESTED_WITH else "no"
            missing.append(f"{module}: {how} {want}")
    assert missing == [], "modules without their test file (or a TESTED_WITH/UNTESTED entry)"


def test_the_mirror_lists_name_real_modules_only_once():
    modules = set(_mirrored_modules())
    listed = set(TESTED_WITH) | UNTESTED
    assert listed <= modules, f"not modules of shbmm: {sorted(listed - modules)}"
    assert not set(TESTED_WITH) & UNTESTED
    own = [m for m in TESTED_WITH if (TESTS.parent / _test_file_of(m)).is_file()]
    assert own == [], f"tested in a file of their own now; drop from TESTED_WITH: {own}"


def test_every_test_file_sits_in_a_folder_of_the_package():
    folders = {p.name for p in ROOT.iterdir() if p.is_dir() and p.name != "__pycache__"}
    stray = [
        str(p.relative_to(TESTS))
        for p in TESTS.rglob("test_*.py")
        if p.parent != TESTS and p.parent.name not in folders
    ]
    assert stray == [], "a test folder must mirror a subpackage of shbmm"
