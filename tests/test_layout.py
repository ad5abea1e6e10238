"""The package's shape: imports only go down the pipeline's layers, modules stay small, every
public name is documented in a subpackage's ``__all__``, and the package never picks a
matplotlib backend."""

import ast
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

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
    "evaluation",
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


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        name = ".".join(rel.parts)
        yield path, name.removesuffix(".__init__")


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


def test_importing_shbmm_leaves_the_matplotlib_backend_alone():
    code = (
        "import matplotlib; matplotlib.use('svg'); "
        "import shbmm.diagnostics.figures, shbmm.reporting.report, shbmm.cli; "
        "import matplotlib as m; print(m.get_backend())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "svg"


#: Modules whose tests live in the test file of the module they were split from.
TESTED_WITH = {
    "sh_convert": "sh",
    "occlusion": "raster",
    "solver": "fit",
    "sampling": "fit",
    "settings": "fit",
    "features": "recognize",
    "neighbors": "recognize",
    "synthetic": "data",
    "splitting": "protocol",
    "raster_core": "raster",
    "fitcache": "runner",
    "plausibility": "pose",
    "featuretable": "runner",
    "anchors": "runner",
}


@pytest.mark.parametrize(
    ("path", "name"),
    [(p, n) for p, n in _modules() if not p.name.startswith("__")],
    ids=[n for p, n in _modules() if not p.name.startswith("__")],
)
def test_every_module_has_a_test_file(path, name):
    stem = "cli" if name.startswith("shbmm.cli.") else path.stem.lstrip("_")
    test = Path(__file__).parent / f"test_{TESTED_WITH.get(stem, stem)}.py"
    assert test.is_file(), f"{name}: no {test.name}"
