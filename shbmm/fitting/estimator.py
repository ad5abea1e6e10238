"""A scikit-learn transformer from images (with their landmarks) to SHB parameters β, so that a
pipeline can start from pixels: ``make_pipeline(ImageToBeta(model), NearestNeighborRecognizer())``.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin

from shbmm._util.validation import fail
from shbmm.fitting.fit import fit_images
from shbmm.model import SHBMM, load_model

__all__ = ["ImageToBeta"]


class ImageToBeta(TransformerMixin, BaseEstimator):
    """β of each image by the SHBMM fit (Sec. 3 of the paper), whitened by the model's σ_b.

    Parameters
    ----------
    model : SHBMM or path-like
        The model, or its file (:func:`shbmm.model.load_model`).
    settings : FitSettings, optional
    whiten : bool, default=True
        Divide β by ``model.shb_sigma`` (unit prior variance per component), as the
        ``beta-nn`` recognizer does.

    Notes
    -----
    ``X`` is a sequence of ``(image, landmarks)`` pairs: an (H, W) image on the 0-255 linear
    scale and its (L, 2) landmarks in the model's landmark order. Consecutive pairs with equal
    landmarks and image size (one face in one pose under several lights) are fitted as one
    batch, as the harness does. A fit that cannot pose the face gives a row of NaN, which
    :class:`~shbmm.recognize.NearestNeighborRecognizer` refuses for that probe.

    Attributes
    ----------
    model_ : SHBMM
        The loaded model.
    n_features_out_ : int
        The number of β components.
    """

    def __init__(self, model, *, settings=None, whiten=True):
        self.model = model
        self.settings = settings
        self.whiten = whiten

    def fit(self, X=None, y=None):
        """Load the model (nothing is learned: the model is built beforehand)."""
        self.model_ = self.model if isinstance(self.model, SHBMM) else load_model(self.model)
        k = self.model_.shb_basis.shape[1]
        n = getattr(self.settings, "n_beta", None)
        self.n_features_out_ = k if n is None else int(n)
        return self

    def transform(self, X) -> np.ndarray:
        """(n, k) β of the n ``(image, landmarks)`` pairs (NaN rows where a fit failed)."""
        if not hasattr(self, "model_"):
            self.fit()
        pairs = [self._pair(i, p) for i, p in enumerate(X)]
        out = np.full((len(pairs), self.n_features_out_), np.nan)
        start = 0
        while start < len(pairs):
            img, lm = pairs[start]
            end = start + 1
            while (
                end < len(pairs)
                and pairs[end][0].shape == img.shape
                and np.array_equal(pairs[end][1], lm, equal_nan=True)
            ):
                end += 1
            fits = fit_images(
                [p[0] for p in pairs[start:end]], lm, self.model_, settings=self.settings
            )
            for row, f in enumerate(fits, start):
                if f.posed and np.isfinite(f.beta).all():
                    beta = np.asarray(f.beta, float)
                    sd = np.asarray(self.model_.shb_sigma[: len(beta)], float)
                    out[row, : len(beta)] = beta / sd if self.whiten else beta
            start = end
        return out

    @staticmethod
    def _pair(i: int, pair) -> tuple[np.ndarray, np.ndarray]:
        try:
            img, lm = pair
        except (TypeError, ValueError):
            fail(None, f"X[{i}]", "expected an (image, landmarks) pair")
        img, lm = np.asarray(img, float), np.asarray(lm, float)
        if img.ndim != 2 or lm.ndim != 2 or lm.shape[1] != 2:
            fail(
                None,
                f"X[{i}]",
                f"expected an (H, W) image and (L, 2) landmarks, got {img.shape} and {lm.shape}",
            )
        return img, lm
