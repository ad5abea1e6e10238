"""OpenCV's ``cv2.face`` recognizers as learners and full gallery × probe distance matrices.

OpenCV's ``predict`` returns one nearest label per probe. Here the models are trained by
``cv2.face`` and their own state gives every distance at once:

- :class:`Eigenfaces` (Turk & Pentland [1]_) and :class:`Fisherfaces` (Belhumeur et al. [2]_):
  ``getMean`` and ``getEigenVectors`` define the projection ``(x − mean) W``; OpenCV's
  ``predict`` is the Euclidean nearest neighbour of a probe's projection among
  ``getProjections``, so :func:`subspace_distances` (all probes × all training images, one
  matrix product) reproduces ``predict_collect``. As learners (``fit`` / ``transform``) they
  plug into :class:`~shbmm.recognize.learned.WorldRecognizer` with ``metric='euclidean'``.
- LBPH (Ahonen et al. [3]_ as OpenCV implements it: extended LBP with ``neighbors`` samples at
  ``radius``, all ``2^neighbors`` codes, a ``grid_x × grid_y`` grid, each cell's histogram
  normalised): :func:`lbph_histograms` are the model's ``getHistograms`` and
  :func:`lbph_distances` its χ² (``HISTCMP_CHISQR_ALT``, ``2 Σ (a − b)² / (a + b)``).

Conventions
-----------
- Images are rows ``(m, side²)`` of square crops (as :mod:`shbmm.recognize.baselines` makes
  them) or stacks ``(m, H, W)``; rows with NaN (failed fits) are not trained on and project to
  NaN.
- :class:`Fisherfaces` trains on at most ``per_identity`` images of each identity (evenly
  spaced through that identity's rows): OpenCV keeps ``N − C`` principal components before its
  LDA and solves that LDA with a non-symmetric eigen-solver, whose time grows as ``(N − C)³``,
  which the cap keeps small.

References
----------
.. [1] M. Turk, A. Pentland, "Eigenfaces for recognition", J. Cognitive Neuroscience 3(1), 1991.
   :doi:`10.1162/jocn.1991.3.1.71`
.. [2] P. N. Belhumeur, J. P. Hespanha, D. J. Kriegman, "Eigenfaces vs. Fisherfaces:
   recognition using class specific linear projection", IEEE TPAMI 19(7), 1997.
   :doi:`10.1109/34.598228`
.. [3] T. Ahonen, A. Hadid, M. Pietikäinen, "Face Description with Local Binary Patterns:
   Application to Face Recognition", IEEE TPAMI 28(12), 2006. :doi:`10.1109/TPAMI.2006.244`
"""

from __future__ import annotations

import math

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.metrics.pairwise import additive_chi2_kernel
from sklearn.utils.validation import check_is_fitted

from shbmm._util.validation import check_int, fail

__all__ = [
    "Eigenfaces",
    "EigenfacesWithoutFirst3",
    "Fisherfaces",
    "lbph_distances",
    "lbph_histograms",
    "subspace_distances",
]


def _images(X, name: str = "X") -> np.ndarray:
    """(m, H, W) float64 of rows of square images or a stack."""
    x = np.asarray(X, dtype=np.float64)
    if x.ndim == 2:
        side = math.isqrt(x.shape[1])
        if side * side != x.shape[1] or not x.size:
            fail(None, name, f"expected rows of square images, got shape {x.shape}")
        x = x.reshape(len(x), side, side)
    if x.ndim != 3 or not x.size:
        fail(None, name, f"expected (m, side²) rows or (m, H, W) images, got shape {x.shape}")
    if np.isinf(x).any():
        fail(None, name, "contains ±inf")
    return x


def _labels(y, m: int) -> np.ndarray:
    y = np.asarray(y)
    if y.shape != (m,):
        fail(None, "y", f"expected {m} labels (one per image), got shape {y.shape}")
    return np.unique(y, return_inverse=True)[1].astype(np.int32)


class _Subspace(TransformerMixin, BaseEstimator):
    """Shared training and projection of :class:`Eigenfaces` and :class:`Fisherfaces`."""

    def _create(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def _train_rows(self, labels: np.ndarray) -> np.ndarray:
        return np.arange(len(labels))

    def fit(self, X, y):
        """Train the cv2.face model on images ``X`` of identities ``y``.

        Parameters
        ----------
        X : (m, side²) or (m, H, W) array_like
        y : (m,) array_like

        Returns
        -------
        self
        """
        x = _images(X)
        ok = ~np.isnan(x).any(axis=(1, 2))
        labels = _labels(y, len(x))[ok]
        x = x[ok]
        rows = self._train_rows(labels)
        if len(np.unique(labels[rows])) < 2 or len(rows) < 2:
            fail(
                None,
                "y",
                f"expected at least 2 identities to train on, got {len(np.unique(labels[rows]))}",
            )
        self.model_ = self._create()
        self.model_.train(list(x[rows]), labels[rows])
        self.mean_ = np.asarray(self.model_.getMean(), np.float64).ravel()
        self.eigenvectors_ = np.asarray(self.model_.getEigenVectors(), np.float64)
        self.n_train_ = len(rows)
        self.shape_ = x.shape[1:]
        return self

    @property
    def components_(self) -> np.ndarray:
        """(d, k) projection used by :meth:`transform`."""
        return self.eigenvectors_

    def transform(self, X):
        """(m, k) projections ``(x − mean_) @ components_`` (NaN rows stay NaN)."""
        check_is_fitted(self)
        x = _images(X)
        if x.shape[1:] != self.shape_:
            fail(None, "X", f"expected images of shape {self.shape_}, got {x.shape[1:]}")
        return (x.reshape(len(x), -1) - self.mean_) @ self.components_


class Eigenfaces(_Subspace):
    """``cv2.face.EigenFaceRecognizer`` as a learner (PCA of the training images [1]_).

    Parameters
    ----------
    num_components : int, default=0
        Components OpenCV keeps (0: all, one per training image).
    skip : int, default=0
        Leading components left out of :meth:`transform` (3: "eigenfaces without the first
        three", which mostly hold lighting; Belhumeur et al. [2]_).

    Attributes
    ----------
    model_ : cv2.face.EigenFaceRecognizer
    mean_ : (d,) ndarray
    eigenvectors_ : (d, k) ndarray
        OpenCV's, largest eigenvalue first.
    components_ : (d, k − skip) ndarray
    n_train_ : int
    """

    def __init__(self, *, num_components=0, skip=0):
        self.num_components = num_components
        self.skip = skip

    def _create(self):
        import cv2

        check_int(None, "num_components", self.num_components, low=0)
        check_int(None, "skip", self.skip, low=0)
        return cv2.face.EigenFaceRecognizer_create(self.num_components)

    @property
    def components_(self) -> np.ndarray:
        """(d, k − skip) projection."""
        if self.skip >= self.eigenvectors_.shape[1]:
            fail(
                None, "skip", f"{self.skip} leaves none of {self.eigenvectors_.shape[1]} components"
            )
        return self.eigenvectors_[:, self.skip :]


class EigenfacesWithoutFirst3(Eigenfaces):
    """:class:`Eigenfaces` with ``skip=3`` by default (the learner ``'cv2-eigen-no3'``)."""

    def __init__(self, *, num_components=0, skip=3):
        super().__init__(num_components=num_components, skip=skip)


class Fisherfaces(_Subspace):
    """``cv2.face.FisherFaceRecognizer`` as a learner (PCA to N − C, then LDA [2]_).

    Parameters
    ----------
    num_components : int, default=0
        Discriminants OpenCV keeps (0: C − 1).
    per_identity : int, default=4
        Most images of each identity trained on (module Conventions).

    Attributes
    ----------
    model_ : cv2.face.FisherFaceRecognizer
    mean_ : (d,) ndarray
    eigenvectors_ : (d, k) ndarray
        The product of OpenCV's PCA and LDA bases.
    n_train_ : int
    """

    def __init__(self, *, num_components=0, per_identity=4):
        self.num_components = num_components
        self.per_identity = per_identity

    def _create(self):
        import cv2

        check_int(None, "num_components", self.num_components, low=0)
        return cv2.face.FisherFaceRecognizer_create(self.num_components)

    def _train_rows(self, labels: np.ndarray) -> np.ndarray:
        k = check_int(None, "per_identity", self.per_identity, low=2)
        rows = []
        for c in np.unique(labels):  # one pick per identity
            mine = np.flatnonzero(labels == c)
            rows.append(mine[np.unique(np.rint(np.linspace(0, len(mine) - 1, k)).astype(int))])
        return np.sort(np.concatenate(rows))


def subspace_distances(learner: _Subspace, X) -> np.ndarray:
    """Distances of every probe to every training image as the cv2 model's ``predict`` has them.

    Parameters
    ----------
    learner : Eigenfaces or Fisherfaces
        Fitted (with ``skip=0``: the model's own projection).
    X : (p, side²) or (p, H, W) array_like

    Returns
    -------
    (p, n_train) ndarray
        ``‖(x − mean) W − getProjections()[j]‖₂``, columns in training order.
    """
    check_is_fitted(learner)
    q = learner.transform(X)
    g = np.vstack(learner.model_.getProjections()).astype(np.float64)[:, -q.shape[1] :]
    d2 = (q**2).sum(1)[:, None] + (g**2).sum(1)[None, :] - 2 * q @ g.T
    return np.sqrt(np.maximum(d2, 0))


def lbph_histograms(
    images, *, radius: int = 1, neighbors: int = 8, grid_x: int = 8, grid_y: int = 8
) -> np.ndarray:
    """``getHistograms`` of a ``cv2.face.LBPHFaceRecognizer`` trained on these images.

    Parameters
    ----------
    images : (m, side²) or (m, H, W) array_like
        Rows with NaN give NaN histograms.
    radius, neighbors, grid_x, grid_y : int
        OpenCV's defaults (REFERENCE.md).

    Returns
    -------
    (m, grid_x · grid_y · 2^neighbors) float32 ndarray
    """
    import cv2

    x = _images(images, "images")
    for k, v, lo in (
        ("radius", radius, 1),
        ("neighbors", neighbors, 1),
        ("grid_x", grid_x, 1),
        ("grid_y", grid_y, 1),
    ):
        check_int(None, k, v, low=lo)
    ok = ~np.isnan(x).any(axis=(1, 2))
    out = np.full((len(x), grid_x * grid_y * 2**neighbors), np.nan, np.float32)
    if ok.any():
        model = cv2.face.LBPHFaceRecognizer_create(radius, neighbors, grid_x, grid_y)
        model.train(list(x[ok].astype(np.float32)), np.arange(int(ok.sum()), dtype=np.int32))
        out[ok] = np.vstack(model.getHistograms())
    return out


def lbph_distances(probes, gallery) -> np.ndarray:
    """OpenCV LBPH's χ² (``HISTCMP_CHISQR_ALT``) of every probe to every gallery histogram.

    Parameters
    ----------
    probes : (p, d) array_like
    gallery : (g, d) array_like
        Non-negative histograms (:func:`lbph_histograms`).

    Returns
    -------
    (p, g) ndarray
        ``2 Σ (a − b)² / (a + b)`` over the bins where ``a + b > 0``; twice
        :func:`~shbmm.recognize.features.pairwise_distances` ``metric='chi2'``.
    """
    p, g = np.asarray(probes, np.float64), np.asarray(gallery, np.float64)
    return -2 * additive_chi2_kernel(p, g)
