"""Diagnostics: checks against the synthetic truth (truth), scene statistics (stats), benchmarks
(bench) and figures."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "bench": [
            "bench_fit",
            "bench_pose",
            "bench_raster",
            "bench_scene",
            "gemm_rate",
            "grid_mesh",
            "median_time",
            "solve_flops",
        ],
        "figures": [
            "fit_overview",
            "relight_figure",
            "scene_figure",
            "shadow_figure",
            "shadow_overlay",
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
            "fit_accuracy_table",
            "shadow_agreement",
            "shadow_report",
            "shadow_summary",
            "subject_lightings",
        ],
    },
)
