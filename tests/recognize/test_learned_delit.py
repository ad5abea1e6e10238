"""De-lit learners: per-vertex weights against a per-vertex computation, de-lit WCCN on a toy."""

import numpy as np
import pytest

from shbmm.recognize.learned import WorldRecognizer
from shbmm.recognize.learned_delit import DelitWCCN, VertexWeights, vertex_weights


def test_vertex_weights_match_a_per_vertex_computation_with_missing_values():
    rng = np.random.default_rng(5)
    y = np.repeat([0, 1, 2, 3], 5)
    x = rng.normal(size=(20, 6)) + np.repeat(rng.normal(size=(4, 6)), 5, 0) * [0, 1, 2, 3, 0, 1]
    x[rng.random(x.shape) < 0.2] = np.nan
    x[y != 0, 5] = np.nan  # only identity 0 sees vertex 5: no between-identity variance
    w, between, within = vertex_weights(x, y)
    z = (x - np.nanmean(x, 1, keepdims=True)) / np.nanstd(x, 1, keepdims=True)
    want_b, want_w = [], []
    for v in range(5):
        groups = [z[y == c, v][~np.isnan(z[y == c, v])] for c in range(4)]
        groups = [g for g in groups if g.size]
        ss = sum(((g - g.mean()) ** 2).sum() for g in groups)
        want_w.append(ss / (sum(g.size for g in groups) - len(groups)))
        want_b.append(np.var([g.mean() for g in groups], ddof=1))
    np.testing.assert_allclose(within[:5], want_w, rtol=1e-5)
    np.testing.assert_allclose(between[:5], want_b, rtol=1e-5)
    ratio = np.array(want_b) / np.array(want_w)
    np.testing.assert_allclose(w[:5], ratio / ratio.mean(), rtol=1e-5)
    assert w[5] == 0 and np.isnan(between[5])
    inv, _, _ = vertex_weights(x, y, kind="inverse-within")
    np.testing.assert_allclose(
        inv[:5], (1 / np.array(want_w)) / (1 / np.array(want_w)).mean(), rtol=1e-5
    )


def _delit_world(rng, n_id, per, n=60, light=8.0):
    """De-lit-like rows: identity texture + a smooth lighting residue shared by everyone (a
    few broad patterns over all vertices) + noise; vertices 50-54 unseen (as one pose hides)."""
    ident = rng.normal(size=(n_id, n))
    smooth = np.stack([np.cos(np.linspace(0, k * np.pi, n)) for k in (1, 2, 3)])
    x = 10 + np.repeat(ident, per, 0) + light * rng.normal(size=(n_id * per, 3)) @ smooth
    x += 0.2 * rng.normal(size=x.shape)
    x[:, 50:55] = np.nan
    return x.astype(np.float32), np.repeat(np.arange(n_id), per)


@pytest.mark.slow
def test_delit_wccn_removes_lighting_spread_over_many_vertices():
    rng = np.random.default_rng(9)
    xw, yw = _delit_world(rng, 30, 8)
    xt, yt = _delit_world(rng, 12, 5)
    gal = np.arange(len(xt)) % 5 == 0
    learned = WorldRecognizer(DelitWCCN(n_components=40)).learn(xw, yw)
    acc = (learned.fit(xt[gal], yt[gal]).predict(xt[~gal]) == yt[~gal]).mean()
    weighted = WorldRecognizer(VertexWeights(), metric="correlation").learn(xw, yw)
    acc_w = (weighted.fit(xt[gal], yt[gal]).predict(xt[~gal]) == yt[~gal]).mean()
    # per-vertex weights cannot remove a residue that every vertex shares; the subspace can
    assert acc > 0.95 and acc > acc_w + 0.2
    est = learned.learner_
    assert est.basis_.shape == (est.vertices_.sum(), 40)
    np.testing.assert_allclose(est.basis_.T @ est.basis_, np.eye(40), atol=1e-4)
    again = DelitWCCN(n_components=40).fit(xw, yw)
    np.testing.assert_array_equal(again.basis_, est.basis_)  # seeded: a pure function


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda x, y: vertex_weights(x, y, kind="max"), "kind: unknown"),
        (lambda x, y: vertex_weights(np.full_like(x, np.nan), y), "X: no vertex seen"),
        (lambda x, y: DelitWCCN(min_seen=0).fit(x, y), "min_seen: expected a number"),
        (lambda x, y: DelitWCCN(n_components=0).fit(x, y), "n_components: expected an integer"),
        (lambda x, y: DelitWCCN().fit(np.full_like(x, np.nan), y), "fewer than 2 vertices"),
        (lambda x, y: DelitWCCN(shrinkage=0).fit(x, y).transform(x[:, :3]), "X: expected (m, 60)"),
    ],
)
def test_bad_input_is_one_clear_line(call, message):
    x, y = _delit_world(np.random.default_rng(10), 6, 4)
    with pytest.raises(ValueError) as info:
        call(x, y)
    assert message in str(info.value) and "\n" not in str(info.value)
