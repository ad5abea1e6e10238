"""Rotations and the scaled-orthographic camera of the paper's Eq. 4.

Conventions (stated once here; tested in ``tests/geometry/test_camera.py``)
---------------------------------------------------------------------------
Model frame
    x to the face's left as seen by the camera (image right), y up, z out of the face toward a
    frontal camera. Units are millimetres.
Camera frame
    The model frame after the head rotation ``R``: ``X_cam = R @ X_model``. Light directions and
    the normals used for shading live in this frame, so a light stays fixed when the head turns.
Rotation angles (degrees)
    ``yaw`` about y, **positive yaw turns the face to the camera's left** (the nose moves toward
    image left, −x); ``pitch`` about x, positive pitch tilts the face up (the nose moves toward
    +y); ``roll`` about z, positive roll turns x toward y (counter-clockwise on screen).
    ``R = R_roll @ R_pitch @ R_yaw``: yaw is applied first.
Image
    u right, v down, origin at the centre of the top-left pixel. Scaled orthographic projection
    (Eq. 4): ``u = f * X_cam + t_u``, ``v = -f * Y_cam + t_v``; screen depth ``z = f * Z_cam``,
    larger is nearer the viewer.

References
----------
.. [1] L. Zhang, S. Wang, D. Samaras, "Face Synthesis and Recognition from a Single Image under
   Arbitrary Unknown Lighting using a Spherical Harmonic Basis Morphable Model", CVPR 2005.
.. [2] V. Blanz, T. Vetter, "Face recognition based on fitting a 3D morphable model",
   IEEE TPAMI 25(9), 2003. doi:10.1109/TPAMI.2003.1227983
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Camera", "angles_from_rotation", "project", "rotation_matrix", "to_screen"]


def rotation_matrix(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Rotation of the model into the camera frame.

    Parameters
    ----------
    yaw, pitch, roll : float
        Angles in degrees, signs as in the module docstring.

    Returns
    -------
    R : (3, 3) ndarray
        Proper rotation with ``X_cam = R @ X_model``.
    """
    a, b, c = np.deg2rad([yaw, pitch, roll])
    ry = np.array([[np.cos(a), 0.0, -np.sin(a)], [0.0, 1.0, 0.0], [np.sin(a), 0.0, np.cos(a)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(b), np.sin(b)], [0.0, -np.sin(b), np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0.0], [np.sin(c), np.cos(c), 0.0], [0.0, 0.0, 1.0]])
    return rz @ rx @ ry


def angles_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_matrix`: ``(yaw, pitch, roll)`` in degrees.

    Parameters
    ----------
    R : (3, 3) array_like
        Proper rotation matrix.
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"R: expected shape (3, 3), got {R.shape}")
    # R = Rz Rx Ry.  Third row of Rx Ry is (sin a cos b, -sin b, cos a cos b); Rz leaves it.
    pitch = np.arcsin(np.clip(-R[2, 1], -1.0, 1.0))
    yaw = np.arctan2(R[2, 0], R[2, 2])
    # First two rows of column 1 of Rx Ry are (0, cos b): Rz turns them by roll.
    roll = np.arctan2(-R[0, 1], R[1, 1])
    return float(np.rad2deg(yaw)), float(np.rad2deg(pitch)), float(np.rad2deg(roll))


def to_screen(
    points: np.ndarray,
    *,
    scale: float,
    rotation: np.ndarray,
    t2d: np.ndarray | tuple[float, float],
    t3d: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Scaled-orthographic projection with depth (Eq. 4 of [1]_).

    Parameters
    ----------
    points : (n, 3) array_like
        Points in the model frame (mm).
    scale : float
        Pixels per millimetre, ``f`` of Eq. 4.
    rotation : (3, 3) array_like
        ``R`` of Eq. 4, model to camera frame.
    t2d : (2,) array_like
        Image position (u, v) of the model origin, in pixels.
    t3d : (3,) array_like, optional
        Model-frame translation applied before rotation.

    Returns
    -------
    screen : (n, 3) ndarray
        Columns (u, v, z): pixel coordinates and depth in pixels (larger is nearer).
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (n, 3), got {p.shape}")
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale: expected a positive number, got {scale}")
    cam = (p + np.asarray(t3d, dtype=float)) @ np.asarray(rotation, dtype=float).T
    t = np.asarray(t2d, dtype=float)
    return np.column_stack([scale * cam[:, 0] + t[0], -scale * cam[:, 1] + t[1], scale * cam[:, 2]])


def project(points: np.ndarray, **kwargs) -> np.ndarray:
    """Image coordinates ``(n, 2)`` of model points; keywords as in :func:`to_screen`."""
    return to_screen(points, **kwargs)[:, :2]


@dataclass(frozen=True)
class Camera:
    """A scaled-orthographic camera looking at a head.

    Parameters
    ----------
    yaw, pitch, roll : float
        Head rotation relative to the camera, degrees (module conventions).
    scale : float
        Pixels per millimetre.
    shape : (int, int)
        Image (height, width) in pixels.
    center : (float, float) or None
        Image position (u, v) of the model origin; default the image centre, shifted so the
        default face (origin at the subnasale) sits in the middle.
    """

    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    scale: float = 0.58
    shape: tuple[int, int] = (128, 128)
    center: tuple[float, float] | None = None

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) model-to-camera rotation."""
        return rotation_matrix(self.yaw, self.pitch, self.roll)

    @property
    def t2d(self) -> np.ndarray:
        """(2,) image position of the model origin."""
        if self.center is not None:
            return np.asarray(self.center, dtype=float)
        h, w = self.shape
        # The face spans y in [-86, 123] mm around the subnasale origin: centre y = 18.5 mm.
        return np.array([(w - 1) / 2.0, (h - 1) / 2.0 + 18.5 * self.scale])

    def screen(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) screen coordinates (u, v, z) of model points."""
        return to_screen(points, scale=self.scale, rotation=self.rotation, t2d=self.t2d)

    def to_camera(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate model-frame vectors (n, 3) into the camera frame."""
        return np.asarray(vectors, dtype=float) @ self.rotation.T
