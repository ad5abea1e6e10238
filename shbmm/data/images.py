"""Image files on disk as the fit wants them: grey, float, linear intensities on the 0-255 scale."""

from __future__ import annotations

import os

import numpy as np

from shbmm._util.io import read_png
from shbmm.scene.render import undo_gamma

__all__ = ["read_image"]


def read_image(path: str | os.PathLike, *, gamma: float | None = None) -> np.ndarray:
    """Read an image file as linear grey levels.

    Parameters
    ----------
    path : path-like
        Any format OpenCV reads (PNG, JPEG, TIFF, PGM ...); colour is converted to grey and
        16-bit values are scaled to 0-255.
    gamma : float, optional
        The display gamma the camera applied; undone (:func:`shbmm.scene.render.undo_gamma`),
        since fits and multi-light sums need linear intensities. None for a linear camera.

    Returns
    -------
    (H, W) ndarray
        float32 when no gamma is undone, else float64.

    Raises
    ------
    ValueError
        Naming the file when it is missing or not an image.
    """
    img = read_png(path)
    return undo_gamma(img, gamma) if gamma else img
