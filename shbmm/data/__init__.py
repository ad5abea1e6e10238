"""Data sets as image tables: synthetic rigs (synthetic), multi-light sums (multilight), landmark
files (landmarks), image files as linear grey levels (images); data sets on disk (folders,
manifest, disk), iBUG 68-point landmarks (ibug) and dlib's detector of them (detect), Basel Face
Model import (bfm)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "bfm",
        "detect",
        "disk",
        "folders",
        "ibug",
        "images",
        "landmarks",
        "manifest",
        "multilight",
        "synthetic",
    ],
)
