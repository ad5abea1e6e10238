"""diagnostics.stats.pca_shares on samples whose variance shares are known in closed form."""

import numpy as np
import pytest

from shbmm.diagnostics.stats import pca_shares


def _samples(sd, m, d, seed):
    """``m`` samples in ``d`` dimensions whose sample SDs along orthonormal directions are
    exactly ``sd`` (any order), around a non-zero mean."""
    rng = np.random.default_rng(seed)
    r = len(sd)
    # columns orthonormal and orthogonal to the ones vector: zero-mean sample scores
    q, _ = np.linalg.qr(np.hstack([np.ones((m, 1)), rng.standard_normal((m, r))]))
    scores = q[:, 1:] * np.sqrt(m - 1) * np.asarray(sd)
    directions, _ = np.linalg.qr(rng.standard_normal((d, r)))
    return 5.0 + rng.standard_normal(d) + scores @ directions.T


SHAPE_SD = [1.0, 4.0, 0.5, 2.0, 3.0, 0.25]  # unsorted on purpose
SHB_SD = [10.0, 1.0, 1.0, 1.0, 1.0, 1.0]


def _share(sd, k):
    v = np.sort(np.asarray(sd) ** 2)[::-1]
    return v[:k].sum() / v.sum()


@pytest.mark.parametrize("k", [1, 2, 3, 6])
def test_shares_are_the_top_k_variance_fractions(k):
    shapes = _samples(SHAPE_SD, m=12, d=30, seed=0)
    shbs = _samples(SHB_SD, m=12, d=45, seed=1)
    got = pca_shares(shapes, shbs, k=k)
    assert set(got) == {"shape_top_k", "shb_top_k", "shb_first"}
    assert got["shape_top_k"] == pytest.approx(_share(SHAPE_SD, k), rel=1e-9)
    assert got["shb_top_k"] == pytest.approx(_share(SHB_SD, k), rel=1e-9)
    assert got["shb_first"] == pytest.approx(100 / 105, rel=1e-9)


def test_closed_form_examples():
    shapes = _samples([3.0, 4.0], m=5, d=8, seed=2)  # variances 16 and 9 of 25
    shbs = _samples([1.0, 1.0, 1.0, 1.0], m=5, d=8, seed=3)  # isotropic: 1/4 each
    got = pca_shares(shapes, shbs, k=1)
    assert got["shape_top_k"] == pytest.approx(16 / 25)
    assert got["shb_top_k"] == got["shb_first"] == pytest.approx(1 / 4)


def test_the_default_keeps_ten_components():
    sd = np.arange(15, 0, -1.0)
    x = _samples(sd, m=20, d=40, seed=4)
    assert pca_shares(x, x)["shape_top_k"] == pytest.approx(_share(sd, 10))
    assert pca_shares(x, x, k=25)["shb_top_k"] == pytest.approx(1.0)  # k beyond the rank


def test_shares_do_not_depend_on_units_or_the_mean():
    x = _samples(SHAPE_SD, m=10, d=20, seed=5)
    a = pca_shares(x, x, k=2)
    b = pca_shares(1000 * x - 7, 0.001 * x + 3, k=2)
    assert b == pytest.approx(a, rel=1e-9)
