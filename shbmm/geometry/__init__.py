"""Geometry: the real SH basis and its conventions (sh), lighting in other tools' SH conventions
(sh_convert), the scaled-orthographic camera and rotations (camera), the face mesh and its
landmark vertices (mesh), the z-buffer rasteriser (raster) and exact ray occlusion (occlusion)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "camera": ["Camera", "angles_from_rotation", "project", "rotation_matrix", "to_screen"],
        "mesh": [
            "CANONICAL_LANDMARKS",
            "FaceMesh",
            "face_mesh",
            "feature_x",
            "lateral_axis",
            "triangle_normals",
            "vertex_normals",
        ],
        "occlusion": ["cast_shadow", "occluded", "visible_vertices"],
        "raster": ["Raster", "interpolate", "rasterize"],
        "sh": [
            "BAND_OF_TERM",
            "CONVENTIONS",
            "N_TERMS",
            "TERM_NAMES",
            "SHConvention",
            "ambient_ell",
            "clamped_cosine",
            "directional_ell",
            "ell_to_radiance",
            "kernel_factors",
            "lambertian_kernel",
            "n_terms",
            "radiance_to_ell",
            "sh_basis",
            "sh_rotation",
        ],
        "sh_convert": ["convention_basis", "conversion_matrix", "convert_ell"],
    },
)
