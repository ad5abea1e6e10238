"""Fitting images (paper Sec. 3-4.1): pose and shape from landmarks (pose), the checks that
refuse landmarks and poses no face gives (plausibility), the sampled vertices (sampling), the
beta/ell alternation of one image (solver) and of a batch sharing its samples (batch), the
settings (settings), the fit of an image or a batch (fit), de- and re-lighting (lighting,
Eq. 9-14) and cast shadows (shadows)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "batch": ["estimate_beta_ell_batch"],
        "fit": ["Fit", "fit_image", "fit_images", "lighting_error"],
        "lighting": [
            "Frame",
            "cast_error",
            "delight",
            "frame_of_fit",
            "frontal_frame",
            "relight",
            "vertex_terms",
            "vertex_terms_batch",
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
