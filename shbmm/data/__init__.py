"""Data sets as image tables: synthetic rigs (synthetic), multi-light sums (multilight), landmark
files (landmarks), image files as linear grey levels (images)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "images": ["read_image"],
        "landmarks": ["read_landmarks"],
        "multilight": ["combine", "draw_combinations"],
        "synthetic": [
            "landmark_columns",
            "render_subject",
            "subject_name",
            "synthetic_table",
            "write_synthetic",
        ],
    },
)
