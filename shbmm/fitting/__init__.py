"""Fitting images (paper Sec. 3-4.1): pose and shape from landmarks (pose), the checks that
refuse landmarks and poses no face gives (plausibility), the sampled vertices (sampling), the
beta/ell alternation of one image (solver) and of a batch sharing its samples (batch) with
its Gram matrix (gram), the settings (settings), the fit of an image or a batch (fit), de- and
re-lighting (lighting, Eq. 9-14), cast shadows (shadows), the fitted eyes and mouth (anchors)
fits given part of the truth (oracle) and the scikit-learn transformer from images to β
(estimator)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "anchors",
        "batch",
        "estimator",
        "fit",
        "gram",
        "lighting",
        "oracle",
        "plausibility",
        "pose",
        "sampling",
        "settings",
        "shadows",
        "solver",
    ],
)
