"""The identity AUC by one sort of the same-identity distances equals ranking all pairs."""

import numpy as np
import pytest
from scipy.stats import rankdata

from shbmm.recognize.features import pairwise_distances
from shbmm.recognize.learned import identity_auc


def _by_ranks(x, y, metric):
    """The Mann-Whitney U of all pairs' distances, by ranking every pair (the definition)."""
    dist = pairwise_distances(x, x, metric=metric)
    iu = np.triu_indices(len(x), 1)
    same = (y[:, None] == y[None, :])[iu]
    d = np.nan_to_num(dist[iu], nan=np.nanmax(dist[iu]) if np.isfinite(dist[iu]).any() else 0)
    ranks = rankdata(d)
    n_same, n_diff = int(same.sum()), int((~same).sum())
    return float((ranks[~same].sum() - n_diff * (n_diff + 1) / 2) / (n_same * n_diff))


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
def test_identity_auc_equals_the_ranks_of_every_pair_bit_for_bit(seed, metric):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(6, 120))
    y = rng.integers(0, max(2, m // 4), m)
    x = rng.normal(size=(m, 4)) + 0.7 * rng.normal(size=(y.max() + 1, 4))[y]
    if seed % 3 == 0:  # ties, and a zero vector (no cosine distance: a tie with the largest)
        x = np.round(x)
        x[0] = 0
    assert identity_auc(x, y, metric=metric) == _by_ranks(x, y, metric)


def test_identity_auc_of_separated_and_reversed_identities():
    x = np.array([[0.0], [0.1], [10.0], [10.1]])
    assert identity_auc(x, [0, 0, 1, 1], metric="euclidean") == 1.0
    # same: 10, 10; different: 0.1, 10.1, 9.9, 0.1: one of four above each same distance
    assert identity_auc(x, [0, 1, 0, 1], metric="euclidean") == 0.25
