"""Named recognizer presets: a feature kind and a default metric each (Sec. 4.2 of [1]_ and the
baselines beside it).

A preset (:data:`RECOGNIZERS`) names a feature kind (its builder in
:mod:`shbmm.recognize.features`) and a default metric. A recognizer in results is named
``"<preset>/<metric>"``, e.g. ``"beta-nn/cosine"`` (:func:`recognizer_name`).

=====================  ==============  ============  ===========================================
name                   features        metric        what
=====================  ==============  ============  ===========================================
``beta-nn``            ``beta``        cosine        SHB parameters β, whitened (Sec. 4.2 of [1]_)
``delit-nn``           ``delit``       correlation   de-lit image per model vertex (Eq. 9 of
                                                     [1]_), probes of the gallery's pose only
``delit-nn-any-pose``  ``delit``       correlation   the same across poses, on the vertices seen
                                                     in both images
``beta-alpha-nn``      ``beta_alpha``  cosine        β and shape α, whitened
``raw-pixels``         ``raw``         correlation   input pixels (baseline)
``beta-wccn-nn``       ``beta``        cosine        β whitened by the world set's
                                                     within-identity covariance (learned)
``beta-lda-nn``        ``beta``        cosine        β in the world set's Fisher discriminants
                                                     (learned)
``delit-weighted-nn``  ``delit``       correlation   de-lit NN, per-vertex weights learned on
                                                     the world set, same pose (learned)
``delit-wccn-nn``      ``delit``       cosine        de-lit image in the world set's subspace,
                                                     WCCN-whitened, same pose (learned)
``harmonic-nn``        ``harmonic``    residual      distance to the span of the gallery face's
                                                     nine harmonic images, on the probe's inlier
                                                     samples (:mod:`~shbmm.recognize.harmonic`)
``harmonic-nn-all``    ``harmonic_     residual      the same on all the probe's samples (cast
                       all``                         shadows and highlights included)
``crop-pixels``        ``crop``        correlation   pixels of the aligned crop (2-D baseline)
``histeq-pixels``      ``histeq``      correlation   histogram-equalised crop (2-D baseline)
``tan-triggs-nn``      ``tan_triggs``  correlation   Tan-Triggs-normalised crop (2-D baseline)
``sqi-nn``             ``sqi``         correlation   self-quotient image of the crop (2-D)
``lbp-chi2``           ``lbp``         chi2          u2 LBP histograms, Ahonen et al. (2-D)
``lbph``               ``lbph``        chi2          cv2.face LBPH histograms (2-D)
``eigenfaces``         ``crop``        euclidean     cv2.face Eigenfaces trained on the gallery
``eigenfaces-no3``     ``crop``        euclidean     the same without the first 3 components
``fisherfaces``        ``crop``        euclidean     cv2.face Fisherfaces trained on the world
                                                     set (learned)
``dlib-resnet``        ``dlib_         euclidean     dlib's 128-D ResNet face descriptor on its
                       resnet``                      own 5-point chip (deep baseline,
                                                     :mod:`~shbmm.recognize.deep`)
=====================  ==============  ============  ===========================================

The 2-D baselines (:mod:`shbmm.recognize.baselines`) see similarity-aligned crops, the deep
baseline (:mod:`shbmm.recognize.deep`) dlib's own chip placed by the same anchors; the
Eigenfaces presets (``gallery_learn``) learn their subspace on each split's gallery, as Lee et
al. 2005 (Table 2) did.

The learned presets (``learn`` set) are fitted on a protocol's ``[world]`` identities only
(:mod:`shbmm.recognize.learned`); ``unlearned`` names the paper's preset they build on.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from shbmm._util.validation import check_choice, check_str, fail
from shbmm.recognize.features import METRICS
from shbmm.recognize.neighbors import NearestNeighborRecognizer

__all__ = [
    "CROP_KINDS",
    "DEEP_KINDS",
    "RECOGNIZERS",
    "RecognizerSpec",
    "make_recognizer",
    "recognizer_name",
]

#: The feature kinds of the 2-D baselines: an aligned crop and its normalisation or descriptor
#: (:mod:`shbmm.recognize.baselines` builds them).
CROP_KINDS = ("crop", "histeq", "tan_triggs", "sqi", "lbp", "lbph")
#: The feature kinds of the deep baselines: a pretrained descriptor on its own alignment, from
#: the image and its anchors (:mod:`shbmm.recognize.deep` builds them).
DEEP_KINDS = ("dlib_resnet",)


@dataclass(frozen=True)
class RecognizerSpec:
    """A named recognizer preset.

    Attributes
    ----------
    features : {'beta', 'delit', 'beta_alpha', 'raw', 'harmonic', 'harmonic_all'} or a kind of
        ``CROP_KINDS``
        Feature kind; built by :func:`~shbmm.recognize.features.beta_features`,
        ``delit_features``, ``beta_alpha_features``, ``raw_pixel_features`` of that module, or
        :func:`~shbmm.recognize.baselines.baseline_features`, or a kind of ``DEEP_KINDS``
        (:func:`~shbmm.recognize.deep.deep_features`); the harmonic kinds are the
        gallery's β and the probes' (inlier / all) vertex samples (:mod:`shbmm.recognize.harmonic`).
    metric : str
        Default metric (one of :data:`~shbmm.recognize.features.METRICS`).
    description : str
    same_pose : bool
        Compare a gallery only with probes of its own pose (the paper's de-lit NN); False
        compares across poses.
    learn : str or None
        A learner of :data:`shbmm.recognize.learned.LEARNERS`, fitted on a world set (with
        ``same_pose``, on the world images of the gallery's pose); None for the paper's.
    unlearned : str or None
        The preset this one learns on top of: with its default metric, the McNemar reference;
        its published numbers are the paper column.
    metrics : tuple of str or None
        The metrics the preset takes; None: any of :data:`~shbmm.recognize.features.METRICS`.
    gallery_learn : str or None
        A learner of :data:`shbmm.recognize.learned.LEARNERS` fitted on each split's gallery
        (no world set), e.g. Eigenfaces; None for the others.
    """

    features: str
    metric: str
    description: str = ""
    same_pose: bool = False
    learn: str | None = None
    unlearned: str | None = None
    metrics: tuple[str, ...] | None = None
    gallery_learn: str | None = None

    @property
    def whitened(self) -> bool:
        """Whether the features are already divided by their PCA SDs (β, α), so that
        ``metric='mahalanobis'`` is Euclidean on them (``scale`` of ones)."""
        return self.features in ("beta", "beta_alpha")

    @property
    def needs_fit(self) -> bool:
        """Whether the features come from the image's SHBMM fit, so that the fit's time counts
        in a probe's: not for the raw image and the 2-D baselines' crops. Their anchors come
        from the landmark pose fit (:mod:`shbmm.fitting.anchors`), which is not counted: a 2-D
        system aligns on its eye landmarks directly, at no cost worth counting, and shbmm fits
        the pose only so that a hidden eye still has a position."""
        return self.features != "raw" and self.features not in (*CROP_KINDS, *DEEP_KINDS)


RECOGNIZERS = MappingProxyType(
    {
        "beta-nn": RecognizerSpec(
            "beta", "cosine", "nearest neighbour on whitened SHB parameters β"
        ),
        "delit-nn": RecognizerSpec(
            "delit",
            "correlation",
            "nearest neighbour on de-lit vertices, same pose",
            same_pose=True,
        ),
        "delit-nn-any-pose": RecognizerSpec(
            "delit", "correlation", "de-lit NN across poses, on the vertices seen in both images"
        ),
        "beta-alpha-nn": RecognizerSpec(
            "beta_alpha", "cosine", "nearest neighbour on whitened β, α"
        ),
        "raw-pixels": RecognizerSpec("raw", "correlation", "nearest neighbour on raw pixels"),
        "beta-wccn-nn": RecognizerSpec(
            "beta",
            "cosine",
            "β whitened by the within-identity covariance of a world set (WCCN)",
            learn="wccn",
            unlearned="beta-nn",
        ),
        "beta-lda-nn": RecognizerSpec(
            "beta",
            "cosine",
            "β in the Fisher discriminants of a world set (LDA)",
            learn="lda",
            unlearned="beta-nn",
        ),
        "delit-weighted-nn": RecognizerSpec(
            "delit",
            "correlation",
            "de-lit NN, per-vertex weights from a world set, same pose",
            same_pose=True,
            learn="vertex-weights",
            unlearned="delit-nn",
        ),
        "delit-wccn-nn": RecognizerSpec(
            "delit",
            "cosine",
            "de-lit image in a world set's principal "
            "subspace, whitened by its within-identity covariance, same "
            "pose",
            same_pose=True,
            learn="delit-wccn",
            unlearned="delit-nn",
        ),
        "harmonic-nn": RecognizerSpec(
            "harmonic",
            "residual",
            "distance to the span of the gallery "
            "face's nine harmonic images, on the probe's inlier samples",
            metrics=("residual",),
        ),
        "harmonic-nn-all": RecognizerSpec(
            "harmonic_all",
            "residual",
            "harmonic subspace on all the probe's samples, cast shadows and highlights included",
            metrics=("residual",),
        ),
        "crop-pixels": RecognizerSpec(
            "crop", "correlation", "nearest neighbour on the pixels of the similarity-aligned crop"
        ),
        "histeq-pixels": RecognizerSpec(
            "histeq", "correlation", "histogram-equalised aligned crop"
        ),
        "tan-triggs-nn": RecognizerSpec("tan_triggs", "correlation", "Tan-Triggs-normalised crop"),
        "sqi-nn": RecognizerSpec(
            "sqi", "correlation", "multi-scale self-quotient image of the crop"
        ),
        "lbp-chi2": RecognizerSpec("lbp", "chi2", "u2 LBP histograms of the crop (Ahonen et al.)"),
        "lbph": RecognizerSpec("lbph", "chi2", "cv2.face LBPH histograms of the crop"),
        "eigenfaces": RecognizerSpec(
            "crop",
            "euclidean",
            "cv2.face Eigenfaces of the crop, trained on the gallery",
            gallery_learn="cv2-eigen",
        ),
        "eigenfaces-no3": RecognizerSpec(
            "crop",
            "euclidean",
            "Eigenfaces without the first 3 components",
            gallery_learn="cv2-eigen-no3",
        ),
        "fisherfaces": RecognizerSpec(
            "crop",
            "euclidean",
            "cv2.face Fisherfaces of the crop, trained on a world set",
            learn="cv2-fisher",
        ),
        "dlib-resnet": RecognizerSpec(
            "dlib_resnet",
            "euclidean",
            "dlib's ResNet face descriptor (128-D) on its 5-point aligned chip",
        ),
    }
)
"""Presets by name: :class:`RecognizerSpec` (feature kind, default metric, same pose only)."""


def _split(name, metric):
    check_str(None, "name", name, what="a recognizer name")
    base, _, suffix = name.partition("/")
    if base not in RECOGNIZERS:
        fail(None, "name", f"unknown recognizer {name!r}", sorted(RECOGNIZERS))
    if suffix and metric is not None and suffix != metric:
        fail(None, "metric", f"recognizer {name!r} names metric {suffix!r} but metric={metric!r}")
    metric = metric or suffix or RECOGNIZERS[base].metric
    return base, check_choice(None, "metric", metric, RECOGNIZERS[base].metrics or METRICS)


def recognizer_name(name, metric=None):
    """Name of a preset in results, ``"<preset>/<metric>"``.

    Parameters
    ----------
    name : str
        A key of :data:`RECOGNIZERS`, optionally already with ``/<metric>``.
    metric : str, optional
        Defaults to the preset's.

    Returns
    -------
    str

    Examples
    --------
    >>> recognizer_name("beta-nn")
    'beta-nn/cosine'
    """
    return "/".join(_split(name, metric))


def make_recognizer(name, metric=None, **params):
    """A :class:`NearestNeighborRecognizer` for a preset (a learned preset: a
    :class:`~shbmm.recognize.learned.WorldRecognizer`, to ``learn`` on a world set first).

    Parameters
    ----------
    name : str
        A key of :data:`RECOGNIZERS`, or ``"<preset>/<metric>"``.
    metric : str, optional
        Overrides the preset's default metric.
    **params
        Other :class:`NearestNeighborRecognizer` parameters (``scale``, ``weights``,
        ``min_overlap``); for a harmonic preset those of
        :class:`~shbmm.recognize.harmonic.HarmonicSubspaceRecognizer` (``mean_shb``, ...).

    Returns
    -------
    NearestNeighborRecognizer
        Unfitted. Build its features with the builder of ``RECOGNIZERS[name].features``.

    Examples
    --------
    >>> make_recognizer("delit-nn", min_overlap=50)
    NearestNeighborRecognizer(metric='correlation', min_overlap=50)
    """
    base, metric = _split(name, metric)
    if RECOGNIZERS[base].features in ("harmonic", "harmonic_all"):
        from shbmm.recognize.harmonic import HarmonicSubspaceRecognizer

        return HarmonicSubspaceRecognizer(**params)
    learn = RECOGNIZERS[base].learn or RECOGNIZERS[base].gallery_learn
    if learn is not None:
        from shbmm.recognize.learned import WorldRecognizer, make_learner

        return WorldRecognizer(make_learner(learn), metric=metric, **params)
    return NearestNeighborRecognizer(metric=metric, **params)
