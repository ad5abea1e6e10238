"""Small file helpers: atomic writes, 8-bit PNG images."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

__all__ = ["atomic_write", "read_png", "write_png"]


def atomic_write(path: str | os.PathLike, write: Callable[[object], None] | bytes | str) -> Path:
    """Write a file so that readers see either the old file or the whole new one.

    Parameters
    ----------
    path : path-like
        Destination; its folder is created.
    write : bytes, str or callable
        The content, or a function that writes it to a binary file object.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make shared reports unreadable
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(write):
                write(fh)
            else:
                fh.write(write.encode() if isinstance(write, str) else write)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an (H, W) or (H, W, 3) image on the 0-255 scale as an 8-bit PNG (rounded, clipped)."""
    img = np.clip(np.round(np.asarray(image, dtype=float)), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of shape {img.shape}")
    return atomic_write(path, buf.tobytes())


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as float32 grey levels (H, W); ValueError naming an unreadable file."""
    data = np.fromfile(str(path), dtype=np.uint8) if Path(path).is_file() else None
    img = None if data is None or data.size == 0 else cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: not a readable image file")
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        return (img / 257.0).astype(np.float32)
    return img.astype(np.float32)
