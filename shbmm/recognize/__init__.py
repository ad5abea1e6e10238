"""Face recognizers: NaN-aware nearest neighbour on β, de-lit images and baselines (Sec. 4.2)."""

from shbmm.recognize.features import (
    METRICS,
    beta_alpha_features,
    beta_features,
    delit_features,
    pairwise_distances,
    raw_pixel_features,
)
from shbmm.recognize.neighbors import (
    RECOGNIZERS,
    NearestNeighborRecognizer,
    RecognizerSpec,
    make_recognizer,
    recognizer_name,
)

__all__ = [
    "METRICS",
    "RECOGNIZERS",
    "NearestNeighborRecognizer",
    "RecognizerSpec",
    "beta_alpha_features",
    "beta_features",
    "delit_features",
    "make_recognizer",
    "pairwise_distances",
    "raw_pixel_features",
    "recognizer_name",
]
