"""The Gram matrix ``BᵀB`` of the SH basis at a batch's sampled vertices, from the whole basis's.

A batch fit (:func:`shbmm.fitting.batch.estimate_beta_ell_batch`) needs ``G = Bᵀ B`` over the
vertices its images sample: one SYRK of ``v × (T k)²`` (~11,000 × 891² for a frontal view of the
default model). The Gram of the whole basis (every vertex, float64) is made once per model in
a process; a batch's is that minus the product over the vertices it does not sample, when they
are fewer than the sampled ones (a frontal view samples 11,221 of 14,351 vertices, a side view
~10,400; a profile, ~7,600, takes the direct product).
"""

from __future__ import annotations

import weakref
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from shbmm.model import SHBMM

__all__ = ["sample_gram", "whole_gram"]

#: The whole-basis Gram of each model alive in this process, by ``id`` (a model's arrays make
#: it unhashable); an entry goes with its model.
_WHOLE: dict[int, np.ndarray] = {}


def whole_gram(model: SHBMM) -> np.ndarray:
    """(T kb, T kb) float64 ``BᵀB`` of ``model.shb_basis`` over every vertex, rows ``(v, T kb)``
    in 1024-row float64 blocks; made once per model and process."""
    key = id(model)
    if key not in _WHOLE:
        flat = model.shb_basis.reshape(model.n_vertices, -1)
        out = np.zeros((flat.shape[1],) * 2)
        for a in range(0, len(flat), 1024):
            out += (blk := flat[a : a + 1024].astype(float)).T @ blk
        _WHOLE[key] = out
        weakref.finalize(model, _WHOLE.pop, key, None)
    return _WHOLE[key]


def sample_gram(model: SHBMM, idx: np.ndarray, t: int, kb: int) -> np.ndarray | None:
    """(t kb, t kb) float64 ``BᵀB`` of the basis's first ``t`` SH terms and ``kb`` components
    at the sampled vertices ``idx`` (sorted) as :func:`whole_gram` minus the unsampled rows'
    product, or None when those rows are not fewer (the solver then takes the product over
    ``idx`` itself)."""
    rest = np.setdiff1d(np.arange(model.n_vertices), idx, assume_unique=True)
    if len(rest) >= len(idx):
        return None
    kt, kf = model.n_terms, model.shb_basis.shape[1]
    full = whole_gram(model).reshape(kt, kf, kt, kf)[:t, :kb, :t, :kb].reshape(t * kb, -1)
    rows = model.shb_basis.reshape(model.n_vertices, kt, kf)[rest, :t, :kb]
    rows = rows.reshape(len(rest), t * kb)  # a gathered copy: contiguous
    return full - (rows.T @ rows).astype(float)  # one SYRK in the model's dtype, as before
