"""Shared fixtures: small, cached synthetic objects so the suite stays fast."""

from __future__ import annotations

import numpy as np
import pytest

from shbmm.scene.faces import make_face


@pytest.fixture(scope="session")
def face():
    """Subject 0 at the default resolution."""
    return make_face(0)


@pytest.fixture(scope="session")
def small_model():
    """A float64 model of 12 exemplars on a coarse mesh (exact enough for 1e-8 checks)."""
    from shbmm.model import build_model

    return build_model(12, resolution=41, dtype=np.float64)


@pytest.fixture(scope="session")
def population():
    """Subjects 0..59."""
    return [make_face(s) for s in range(60)]


@pytest.fixture(scope="session")
def default_model(tmp_path_factory):
    """The default SHBMM (100 exemplars, resolution 113), built once per test session."""
    from shbmm.model import cached_model

    return cached_model(cache=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def pie():
    from shbmm.scene.rigs import get_rig

    return get_rig("pie")
