"""Face recognizers: NaN-aware nearest neighbour on beta, de-lit images and baselines (paper Sec.
4.2)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "features": [
            "METRICS",
            "beta_alpha_features",
            "beta_features",
            "delit_features",
            "pairwise_distances",
            "raw_pixel_features",
        ],
        "neighbors": [
            "RECOGNIZERS",
            "NearestNeighborRecognizer",
            "RecognizerSpec",
            "make_recognizer",
            "recognizer_name",
        ],
    },
)
