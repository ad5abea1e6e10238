"""Scoring per-probe rows and similarity scores.

Rank-1, CMC and McNemar (metrics), subject-bootstrap and clustered intervals (intervals),
verification (verification), the scores kept with a run (scores), time per stage of each
recognizer (timing) and the results.json document (summary).
"""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "metrics",
        "intervals",
        "verification",
        "scores",
        "timing",
        "summary",
    ],
)
