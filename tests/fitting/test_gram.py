"""The Gram matrix of a batch's sampled basis from the whole basis's (shbmm.fitting.gram)."""

import numpy as np
import pytest

from shbmm.fitting.gram import sample_gram, whole_gram


def test_sample_gram_is_the_gram_of_the_sampled_rows(default_model):
    """The whole basis's Gram minus the unsampled rows' equals the product over the samples to
    float32 rounding; none (the solver's own product) when the unsampled rows are the more."""
    m, n = default_model, default_model.n_vertices
    idx = np.sort(np.random.default_rng(3).choice(n, int(0.8 * n), replace=False))
    t = m.n_terms
    rows = m.shb_basis.reshape(n, t, -1)[idx, :, :20].reshape(len(idx), -1).astype(float)
    gram = sample_gram(m, idx, t, 20)  # a slice of the basis: the whole Gram's sub-block
    assert gram.shape == (t * 20, t * 20) and gram.dtype == np.float64
    np.testing.assert_allclose(gram, rows.T @ rows, rtol=0, atol=1e-5 * np.abs(rows.T @ rows).max())
    assert sample_gram(m, idx[: n // 2], t, 20) is None
    assert whole_gram(m) is whole_gram(m)  # made once per model


@pytest.mark.slow
def test_whole_gram_goes_with_its_model():
    """The per-process cache holds a model's Gram only while the model lives."""
    import gc

    from shbmm.fitting import gram
    from shbmm.model import build_model

    model = build_model(4, resolution=21, order=1)
    g = whole_gram(model)
    flat = model.shb_basis.reshape(model.n_vertices, -1).astype(float)
    np.testing.assert_allclose(g, flat.T @ flat, rtol=1e-12, atol=1e-12)
    key = id(model)
    assert key in gram._WHOLE
    del model
    gc.collect()
    assert key not in gram._WHOLE
