"""The declared lower bounds are the versions .ci/min_versions tests (issue 26 §10)."""

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bounds() -> dict:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    out = {}
    for d in deps:
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)>=([0-9.]+)", d.split(";")[0].strip())
        assert m, f"{d!r}: a dependency is declared as name>=lower bound"
        out[m[1].lower()] = m[2]
    return out


def _pins() -> dict:
    lines = (ROOT / ".ci" / "min-versions.txt").read_text().splitlines()
    pairs = [ln.split("==") for ln in lines if ln.strip() and not ln.startswith("#")]
    return {n.strip().lower(): v.strip() for n, v in pairs}


def test_every_dependency_is_pinned_at_its_lower_bound():
    bounds, pins = _bounds(), _pins()
    assert set(pins) == set(bounds)
    for name, bound in bounds.items():
        release = pins[name].split(".")
        want = bound.split(".")
        # the bound's own release: 1.26 -> 1.26.0, 4.8 -> 4.8.0.74 (the first 4.8 wheel)
        assert release[: len(want)] == want, (name, bound, pins[name])
        assert all(p == "0" for p in release[len(want) : 3]), (name, bound, pins[name])
