"""Every subpackage re-exports its modules' public API lazily (README, Architecture)."""

import importlib
import json
import pkgutil
import subprocess
import sys

import pytest

import shbmm

SUBPACKAGES = sorted(m.name for m in pkgutil.iter_modules(shbmm.__path__) if m.ispkg)
#: The library's subpackages (``cli`` is the command: its parts are private modules).
PUBLIC = [name for name in SUBPACKAGES if not name.startswith("_") and name != "cli"]

#: Modules whose ``__all__`` their package does not list yet. ``evaluation/__init__.py`` belongs to
#: the engineers reorganising evaluation; remove the entry once it maps "schema" to its names.
NOT_YET_REEXPORTED: set[str] = set()


def test_the_layout_has_its_subpackages():
    expected = {
        "data",
        "diagnostics",
        "experiment",
        "fitting",
        "geometry",
        "pipeline",
        "recognize",
        "reporting",
        "scene",
        "scoring",
        "studies",
    }
    assert expected <= set(PUBLIC)
    assert "_util" in SUBPACKAGES


@pytest.mark.parametrize("name", PUBLIC)
def test_every_exported_name_resolves_and_is_listed_by_dir(name):
    pkg = importlib.import_module(f"shbmm.{name}")
    names = pkg.__all__
    assert names and len(set(names)) == len(names) and list(names) == sorted(names)
    listed = dir(pkg)
    for attr in names:
        assert attr in listed, attr
        value = getattr(pkg, attr)
        assert value is not None, attr
        assert getattr(pkg, attr) is value  # cached: the same object every time


@pytest.mark.parametrize("name", PUBLIC)
def test_exported_names_are_the_modules_own_public_names(name):
    pkg = importlib.import_module(f"shbmm.{name}")
    owners = {}
    submodules = {m.name for m in pkgutil.iter_modules(pkg.__path__)}
    for mod in pkgutil.iter_modules(pkg.__path__):
        if mod.name.startswith("_"):
            continue
        full = f"{pkg.__name__}.{mod.name}"
        module = importlib.import_module(full)
        assert hasattr(module, "__all__"), f"{full} has no __all__"
        for attr in module.__all__:
            assert hasattr(module, attr), f"{full}.__all__ names missing {attr!r}"
            if attr in submodules:  # e.g. scene.render.render: the package name is the module
                continue
            if full not in NOT_YET_REEXPORTED:
                owners.setdefault(attr, []).append(full)
    assert {a: m for a, m in owners.items() if len(m) > 1} == {}  # one home per name
    assert set(pkg.__all__) == set(owners), (
        f"exported but no module's __all__: {sorted(set(pkg.__all__) - set(owners))}; "
        f"in a module's __all__ but not exported: {sorted(set(owners) - set(pkg.__all__))}"
    )


#: In a fresh interpreter: import every module of every subpackage first (as ``from
#: shbmm.scene.render import RenderOptions`` does), then ask each package for its exported names.
_SHADOWED = """
import importlib, json, pkgutil
out = {}
for name in NAMES:
    pkg = importlib.import_module("shbmm." + name)
    mods = [importlib.import_module(pkg.__name__ + "." + m.name)
            for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_")]
    wrong = []
    for attr in pkg.__all__:
        home = [m for m in mods if attr in getattr(m, "__all__", ())]
        if home and getattr(pkg, attr) is not getattr(home[0], attr):
            wrong.append(f"{attr} is {getattr(pkg, attr)!r}")
    out[name] = wrong
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def shadowed():
    code = f"NAMES = {PUBLIC!r}\n" + _SHADOWED
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize("name", PUBLIC)
def test_exported_names_are_the_objects_their_modules_define(name, shadowed):
    assert shadowed[name] == []


@pytest.mark.parametrize("name", PUBLIC)
def test_unknown_attributes_raise_attribute_error(name):
    pkg = importlib.import_module(f"shbmm.{name}")
    with pytest.raises(AttributeError, match=rf"shbmm\.{name}.*no_such_thing"):
        pkg.no_such_thing  # noqa: B018
    assert not hasattr(pkg, "no_such_thing")
    with pytest.raises(ImportError):
        exec(f"from shbmm.{name} import no_such_thing", {})


@pytest.mark.slow
def test_importing_a_subpackage_imports_none_of_its_modules():
    """Lazy: ``import shbmm.geometry`` alone loads no module of any subpackage (but _util's)."""
    code = (
        "import sys, importlib\n"
        f"for name in {PUBLIC!r}:\n"
        "    importlib.import_module('shbmm.' + name)\n"
        "print(sorted(m for m in sys.modules if m.startswith('shbmm.') and m.count('.') > 1\n"
        "             and not m.startswith('shbmm._util.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_an_export_named_like_a_submodule_is_not_reexported():
    import shbmm.scene
    import shbmm.scene.render

    assert "render" in shbmm.scene.render.__all__ and "render" not in shbmm.scene.__all__
    assert shbmm.scene.render is sys.modules["shbmm.scene.render"]  # the module, not hidden


def test_exports_are_read_from_each_modules_all(tmp_path):
    from shbmm._util.exports import module_all

    (tmp_path / "m.py").write_text('"""doc"""\n__all__ = ["b", "a"]\n')
    assert module_all(tmp_path / "m.py") == ["b", "a"]
    (tmp_path / "n.py").write_text("__all__ = names()\n")
    with pytest.raises(ValueError, match=r"n\.py: __all__: expected a literal list of names"):
        module_all(tmp_path / "n.py")
