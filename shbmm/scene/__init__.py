"""The synthetic scene: face identities (faces), the PIE-like and Yale-B-like rigs (rigs), the
renderer and sensor (render)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "faces": ["EXEMPLAR", "GROUPS", "MEASURES", "SUBJECT", "Face", "make_face", "measure_face"],
        "render": [
            "Geometry",
            "RenderOptions",
            "Rendering",
            "apply_gamma",
            "prepare",
            "render_rig",
            "rig_camera",
            "shade",
            "undo_gamma",
        ],
        "rigs": ["RIGS", "Illumination", "Rig", "get_rig", "light_direction"],
    },
)
