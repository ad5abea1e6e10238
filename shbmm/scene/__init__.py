"""The synthetic scene: face identities (faces), the PIE-like and Yale-B-like rigs (rigs), the
renderer and sensor (render)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, ["faces", "render", "rigs"])
