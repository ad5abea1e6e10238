"""Data sets as image tables: synthetic rigs (synthetic), multi-light sums (multilight), landmark
files (landmarks), image files as linear grey levels (images)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__, ["images", "landmarks", "multilight", "synthetic"]
)
