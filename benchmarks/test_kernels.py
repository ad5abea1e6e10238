"""pytest-benchmark cases for the hot kernels of a Table-1 run, at the paper's sizes.

Run with ``python -m pytest benchmarks --benchmark-enable --benchmark-only`` (the project's
pytest options disable benchmarks by default; medians, with the machine, in pytest-benchmark's
table; ``--benchmark-json FILE`` keeps them). These are benchmarks, not tests:
no case fails on a slow machine. CI runs each once (``--benchmark-disable``) so they keep working.
"""

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from shbmm.data.synthetic import render_subject
from shbmm.fitting.fit import fit_images
from shbmm.model import cached_model
from shbmm.scene.rigs import get_rig

pytestmark = pytest.mark.benchmark(min_rounds=3, warmup=False)


@pytest.fixture(scope="module")
def model():
    return cached_model()


@pytest.fixture(scope="module")
def item():
    """One work item of Table 1: subject 0, side pose, its 22 single-light renders."""
    rig = get_rig("pie")
    renders = render_subject(0, rig, "side", list(rig.illuminations))
    return rig, [r.image for r in renders], renders[0].landmarks


@pytest.fixture(autouse=True)
def one_thread():
    with threadpool_limits(1):  # as in every runner worker
        yield


def test_render_one_item(benchmark):
    """Raster once, shade 22 lights with exact cast shadows (``render_subject``)."""
    rig = get_rig("pie")
    out = benchmark(render_subject, 0, rig, "side", list(rig.illuminations))
    assert len(out) == 22


def test_cast_shadow_one_light(benchmark):
    """The exact ray test of one light over the pixels of a face."""
    from shbmm.geometry.occlusion import cast_shadow
    from shbmm.scene.faces import make_face
    from shbmm.scene.render import prepare, rig_camera

    rig = get_rig("pie")
    face = make_face(0)
    geom = prepare(face, rig_camera(rig, "side"))
    light = rig.lights("side", "f05")[0][0]
    mask = benchmark(
        cast_shadow, geom.points, geom.normals, geom.vertices_cam, face.mesh.triangles, light
    )
    assert mask.shape == (len(geom.points), 1)


def test_fit_item_batch(benchmark, model, item):
    """Pose, sampling and the β/ℓ solve of 22 images sharing one pose (``fit_images``)."""
    _, images, landmarks = item
    fits = benchmark(fit_images, images, landmarks, model)
    assert len(fits) == 22


def test_nan_aware_correlation_table1_size(benchmark):
    """De-lit NN distances at Table 1's size: 3600 probes × 90 gallery × 12,769 vertices,
    float32, about a fifth NaN."""
    from shbmm.recognize.features import pairwise_distances

    rng = np.random.default_rng(0)
    x = rng.standard_normal((3600, 12769), dtype=np.float32)
    x[rng.random(x.shape) < 0.2] = np.nan
    d = benchmark(pairwise_distances, x, x[:90], metric="correlation")
    assert d.shape == (3600, 90)


def _entry(tmp_path):
    """A fit-cache entry of Table 1's layout (format 5, ~195 KB)."""
    from shbmm._util.store import save_checked_arrays

    rng, n = np.random.default_rng(0), 12769
    arrays = {
        "beta": rng.random(99, np.float32),
        "alpha": rng.random(99, np.float32),
        "ell": rng.random(9),
        "delit": rng.random(n, np.float32),
        "image": rng.random((128, 128), np.float32),
        "samples": rng.random(n, np.float32),
        "inliers": rng.random(n) < 0.9,
        "anchors": rng.random((3, 2), np.float32),
        "converged": np.bool_(True),
        "reason": np.array(""),
        "seconds": np.float64(0.02),
        "meta": np.array("{}"),
    }
    return save_checked_arrays(tmp_path / "e.arrays", arrays), arrays


@pytest.mark.parametrize("skip", [(), ("samples", "inliers")], ids=["all", "table1"])
def test_read_cache_entry(benchmark, tmp_path, skip):
    """One fit-cache entry, checksums verified: every array, or what Table 1's recognizers
    read (no vertex samples or inlier flags)."""
    from shbmm._util.store import load_checked_arrays

    path, arrays = _entry(tmp_path)
    out = benchmark(load_checked_arrays, path, skip)
    assert set(out) == set(arrays) - set(skip)
