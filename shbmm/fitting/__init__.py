"""Fitting one image (paper Sec. 3-4.1): pose and shape from landmarks (pose), the beta/ell
estimation (fit), de- and re-lighting (lighting, Eq. 9-14), cast shadows (shadows), and the
checks that refuse landmarks and poses no face gives (plausibility)."""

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
        "plausibility": [
            "COINCIDENT_PX",
            "MAX_COORDINATE",
            "MAX_FACE_SHARE",
            "MAX_OUTSIDE_SHARE",
            "MAX_PILE_SHARE",
            "MAX_PITCH",
            "MAX_ROLL",
            "MAX_YAW",
            "MIN_ASPECT",
            "MIN_FACE_PX",
            "MIN_SPREAD_PX",
            "fit_problem",
            "landmark_problem",
            "outside_problem",
            "pose_problem",
            "scale_problem",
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
