"""Diagnostics: checks against the synthetic truth (truth), scene statistics (stats), benchmarks
(bench) and figures."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "bench": ["bench_scene", "median_time"],
        "figures": [
            "fit_overview",
            "relight_figure",
            "save_figure",
            "scene_figure",
            "shadow_figure",
        ],
        "stats": [
            "REFERENCE_MEASURES",
            "anthropometry",
            "identity_spread",
            "image_spread",
            "pca_shares",
        ],
        "truth": [
            "PAPER_DELIGHT",
            "SHADOW_CASES",
            "delighting_variance",
            "fit_accuracy",
            "shadow_agreement",
            "shadow_report",
            "subject_lightings",
        ],
    },
)
