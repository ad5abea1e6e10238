"""Fitting one image (paper Sec. 3-4.1): pose and shape from landmarks (pose), the beta/ell
estimation (fit), de- and re-lighting (lighting, Eq. 9-14), cast shadows (shadows)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "fit": ["Fit", "fit_image", "lighting_error"],
        "lighting": [
            "Frame",
            "cast_error",
            "delight",
            "frame_of_fit",
            "frontal_frame",
            "relight",
            "vertex_terms",
        ],
        "pose": ["MIN_LANDMARKS", "PoseShape", "fit_pose_shape", "rotation_error"],
        "sampling": [
            "Sampling",
            "bilinear_sample",
            "check_sampling",
            "pose_failed",
            "prepare_sampling",
        ],
        "settings": ["FitSettings"],
        "shadows": [
            "CastShadows",
            "Light",
            "cast_shadow_mask",
            "classify_shadows",
            "light_from_ell",
        ],
        "solver": ["estimate_beta_ell", "gauge_vector"],
    },
)
